"""Sensor models and their mounts on robot links.

Frame convention of every sensor frame ``S``: **+z is the sensing direction**
(camera optical axis, ToF / IR beam, outward normal of a tactile pad).  Cameras
follow OpenCV: x right, y down in the image.  All lengths in metres.

A :class:`Mount` fixes a sensor to a link: ``L_T_S`` (link → sensor),
``B_T_S(q)`` through forward kinematics (B = the robot's root link) and
``W_T_S(q, W_T_B)``.  A mount with ``robot=None`` is fixed in the world
(``link="world"``, ``L_T_S = W_T_S``), e.g. a head camera.

Where a paper gives a number it is cited; where it does not, the value is a
documented nominal one (``source`` says which).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from manipgraph import se3
from manipgraph import validate as V
from manipgraph.errors import ModelError
from manipgraph.robots.model import RobotModel
from manipgraph.units import mm


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole intrinsics in pixels; image ``width × height`` pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    source: str = ""

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class GelSightPad:
    """Vision-based tactile pad: sensing area ``width × height`` (m), ``pixel_pitch`` (m/pixel) of
    the depth image, deepest measurable indentation ``max_depth`` (m).  Surface in the S x–y plane."""

    width: float
    height: float
    pixel_pitch: float
    max_depth: float
    source: str = ""

    def __post_init__(self):
        _check_sizes(self, "width", "height", "pixel_pitch", "max_depth")

    @property
    def image_shape(self) -> tuple[int, int]:
        """(rows, columns) of the depth image."""
        return round(self.height / self.pixel_pitch), round(self.width / self.pixel_pitch)


@dataclass(frozen=True)
class RangeSensor:
    """Single-beam range sensor along +z: valid ``min_range``–``max_range`` (m), range noise σ (m)."""

    kind: str  # "tof" or "ir"
    min_range: float
    max_range: float
    sigma_range: float
    source: str = ""


@dataclass(frozen=True)
class ContactSensor:
    """Tactile contact sensor reporting one contact point on a ``width × length`` pad (m), normal +z."""

    width: float
    length: float
    source: str = ""

    def __post_init__(self):
        _check_sizes(self, "width", "length")


Sensor = PinholeCamera | GelSightPad | RangeSensor | ContactSensor


def _check_sizes(sensor, *names: str) -> None:
    """Each named field of ``sensor`` a positive length in metres, plausible for a sensor pad."""
    for name in names:
        V.number(getattr(sensor, name), f"{type(sensor).__name__}.{name}", error=ModelError,
                 quantity=V.SENSOR_SIZE, positive=True)


@dataclass(frozen=True, eq=False)
class Mount:
    """A named sensor fixed to ``link`` of ``robot`` at ``L_T_S``."""

    name: str
    sensor: Sensor
    robot: RobotModel | None
    link: str
    L_T_S: gtsam.Pose3

    def __post_init__(self):
        V.pose(self.L_T_S, f"mount '{self.name}': L_T_S", error=ModelError,
               quantity=V.SCENE_LENGTH if self.robot is None else V.LOCAL_LENGTH)
        if self.robot is None:
            if self.link != "world":
                raise ModelError(f"mount '{self.name}': without a robot the link must be 'world', got '{self.link}'")
        elif self.link not in self.robot.links:
            raise ModelError(f"mount '{self.name}': link '{self.link}' is not in robot '{self.robot.name}'; "
                             f"its links are {list(self.robot.links)}")

    def B_T_S(self, q: ArrayLike | None = None) -> gtsam.Pose3:
        """Sensor pose in the robot's root frame (the world frame for a world mount)."""
        if self.robot is None:
            return self.L_T_S
        return self.robot.fk(q, self.link).compose(self.L_T_S)

    def W_T_S(self, q: ArrayLike | None = None, W_T_B: gtsam.Pose3 | None = None) -> gtsam.Pose3:
        """Sensor pose in the world, with the robot's root at ``W_T_B`` (identity when omitted)."""
        B_T_S = self.B_T_S(q)
        return B_T_S if W_T_B is None else W_T_B.compose(B_T_S)

    def G_T_S(self, q: ArrayLike, *, tool_link: str | None = None, tcp: gtsam.Pose3 | None = None) -> gtsam.Pose3:
        """The sensor's pose in the gripper frame G at joints ``q``: what a contact or tactile factor takes as
        ``mount=``.  G is ``tool_link`` (default the robot's tool link) times ``tcp`` (``L_T_G``, the same
        tool-centre point the kinematic factors take), so a pad on a finger moves with the gripper's opening."""
        if self.robot is None:
            raise ModelError(f"mount '{self.name}' is fixed in the world: it has no pose in a gripper frame")
        B_T_G = self.robot.fk(q, tool_link)
        if tcp is not None:
            B_T_G = B_T_G.compose(V.pose(tcp, f"mount '{self.name}': tcp", error=ModelError, quantity=V.LOCAL_LENGTH))
        return B_T_G.between(self.B_T_S(q))

    def jacobian(self, q: ArrayLike) -> tuple[gtsam.Pose3, np.ndarray]:
        """``(B_T_S, J)``, J (6, n) the body Jacobian of the sensor frame wrt the robot's joints."""
        if self.robot is None:
            raise ModelError(f"mount '{self.name}' is fixed in the world: it has no joint Jacobian")
        return self.robot.jacobian(q, self.link, self.L_T_S)


def frame_looking_along(origin: ArrayLike, z_axis: ArrayLike, x_hint: ArrayLike) -> gtsam.Pose3:
    """``L_T_S`` with origin ``origin``, +z along ``z_axis`` and +x as close as possible to ``x_hint``."""
    z = np.asarray(z_axis, dtype=float)
    z = z / np.linalg.norm(z)
    x = np.asarray(x_hint, dtype=float) - np.dot(x_hint, z) * z
    if np.linalg.norm(x) < 1e-9:
        raise ModelError(f"frame_looking_along: x_hint {x_hint} is parallel to z_axis {z_axis}")
    x = x / np.linalg.norm(x)
    return se3.pose(np.column_stack([x, np.cross(z, x), z]), origin)


# --------------------------------------------------------------------------- sensor models
# Seed 004 (pre-touch thesis), ch. 2: VL6180x time-of-flight modules, millimetre accuracy at
# 1–10 cm (light targets out to 25.5 cm, not used as the valid range).
VL6180X_TOF = RangeSensor("tof", min_range=mm(10.0), max_range=mm(100.0), sigma_range=mm(1.0),
                          source="the pre-touch Rubik's cube thesis, ch. 2: VL6180x, mm accuracy at 1-10 cm")
# Seed 001 (RGB-D/proximity thesis): IR reflectance sensors in the Baxter fingers, calibrated as
# y = a·bˣ + c over a few cm (Fig. 3.4); range 0.5–5 cm and σ = 2 mm are nominal values.
FINGER_IR = RangeSensor("ir", min_range=mm(5.0), max_range=mm(50.0), sigma_range=mm(2.0),
                        source="the RGB-D/proximity thesis, sec. 3: IR proximity (y = a*b^x + c); "
                               "range and sigma nominal")
# Seed 004: the PR2 head Kinect; standard Kinect v1 depth/RGB intrinsics (640 × 480, f = 525 px).
KINECT_V1 = PinholeCamera(525.0, 525.0, 319.5, 239.5, 640, 480,
                          source="the pre-touch Rubik's cube thesis, head Kinect; nominal Kinect v1")
# Seed 000: ELP-SUSB1080P01-LC1100 palm cameras (1920 × 1080).  The paper gives no intrinsics:
# a nominal 90° horizontal field of view (f = 960 px) is assumed.
ELP_PALM_CAMERA = PinholeCamera(960.0, 960.0, 959.5, 539.5, 1920, 1080,
                                source="the in-hand RGB+GelSight paper, ELP-SUSB1080P01-LC1100; 90 deg HFOV nominal")
# Seed 000: GelSight (Yuan et al.) fingertip pads.  A 320 × 240 depth image at 0.058 mm pitch
# (18.6 × 13.9 mm) and 1.5 mm maximal depth are nominal (the paper normalises depth by the maximum).
GELSIGHT_PITCH = mm(0.058)
GELSIGHT = GelSightPad(width=320 * GELSIGHT_PITCH, height=240 * GELSIGHT_PITCH, pixel_pitch=GELSIGHT_PITCH,
                       max_depth=mm(1.5), source="the in-hand RGB+GelSight paper, GelSight; area, pitch, depth nominal")
# Seed 002 (SilRef): one tactile sensor per phalanx and one on the palm, one contact point each.
PHALANX_CONTACT = ContactSensor(width=mm(15.0), length=mm(20.0), source="SilRef: 13-sensor hand; pad size nominal")
PALM_CONTACT = ContactSensor(width=mm(30.0), length=mm(30.0), source="SilRef: palm sensor; pad size nominal")
