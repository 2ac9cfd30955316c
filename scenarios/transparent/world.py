"""One trial's world: a transparent object in the hand (TBot) or on a table (KeyPose), one camera image,
the hand's contacts or the table plane, and SilRef's nine noisy starts (§IV-A2).

Frames.  ``W`` is the true hand frame ``G`` in a TBot scene (the palm face is z = 0, fingers along +z)
and the table frame in a KeyPose scene (table top z = 0).  The camera ``W_T_C`` is known exactly (the
paper's calibrated static cameras / arm camera); what the methods do not know is where the object is.
In a TBot scene the hand's pose as the arm's kinematics report it is off by a per-scene bias
``W_T_G_reported = E`` (``E`` drawn from ``tactile.bias_*``, now and then with a gross error of
``tactile.gross_*`` on top), and every contact is read in the hand frame
with its own noise.  Each trial is one image — SilRef evaluates every image of its datasets on its own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import gtsam
import numpy as np

from manipgraph import objects, se3
from manipgraph.errors import MeasurementError
from manipgraph.frontends.silhouette import mask_to_rays
from manipgraph.geometry import OrientedBox
from manipgraph.objects import ObjectModel
from manipgraph.records import ContactPoints, Plane, SilhouetteMask, SilhouetteRays
from manipgraph.robots.hands import four_finger_contacts, four_finger_hand
from manipgraph.scenarios import harness
from manipgraph.scenarios.transparent.config import TransparentConfig
from manipgraph.sim import transparent as sim
from manipgraph.sim.raycast import Raycaster

Streams = Callable[[str], np.random.Generator]
PARALLEL_HEIGHTS = (0.25, 0.45)  # jaw contacts at these fractions of the object's height above its bottom
_PLACEMENT_TRIES = 50


@cache
def hand():
    """The four-finger hand and its 13 contact pads (built once per process)."""
    h = four_finger_hand()
    return h, four_finger_contacts(h)


@dataclass(frozen=True)
class CameraView:
    """One calibrated camera's image: its pose, what it renders, the detector's mask and the mask's rays."""

    W_T_C: gtsam.Pose3
    view: sim.View
    detection: SilhouetteMask | None  # None: the detector missed the object
    rays: SilhouetteRays | None

    def __post_init__(self):
        if self.detection is None:
            return
        if not isinstance(self.detection, SilhouetteMask):
            raise MeasurementError(f"detection must be a manipgraph.records.SilhouetteMask (validated), "
                                   f"got {type(self.detection).__name__}")
        shape = self.view.visible.mask.shape
        if self.detection.mask.shape != shape:
            raise MeasurementError(f"detection: mask of shape {self.detection.mask.shape} for a camera image of "
                                   f"shape {shape} (height, width); detect on the camera's own image")


@dataclass(frozen=True)
class Scene:
    """What one trial simulates: truth, the cameras' images, the geometric cue and the starts.

    ``views[0]`` is the image SilRef and ICP refine on (the paper scores every image on its own); the
    factor graph fuses every view of the same instant (TBot: the two static cameras; KeyPose: the arm
    camera's views).
    """

    object_name: str
    W_T_O: gtsam.Pose3  # truth
    views: tuple[CameraView, ...]
    contacts: ContactPoints | None  # measured contacts in the hand frame G (TBot)
    W_T_G_reported: gtsam.Pose3 | None  # the hand as the kinematics report it (TBot)
    plane_W: Plane | None  # the table (KeyPose)
    starts: tuple[gtsam.Pose3, ...]
    start_labels: tuple[tuple[float, float], ...]  # (rotation rad, translation fraction) per start
    hand_boxes_G: tuple[OrientedBox, ...] = ()  # TBot: the palm and phalanges at the measured joints, hand frame

    def __post_init__(self):
        if not self.views or not all(isinstance(v, CameraView) for v in self.views):
            raise MeasurementError("views: a scene needs at least one CameraView")
        if self.contacts is not None and not isinstance(self.contacts, ContactPoints):
            raise MeasurementError(f"contacts must be a manipgraph.records.ContactPoints (validated: finite, "
                                   f"(N, 3) metres), got {type(self.contacts).__name__}")
        tactile = self.contacts is not None
        if tactile != (self.W_T_G_reported is not None) or tactile == (self.plane_W is not None):
            raise MeasurementError("a scene has contacts with the reported hand pose (tbot) or a table plane (keypose)")

    @property
    def W_T_C(self) -> gtsam.Pose3:
        return self.views[0].W_T_C

    @property
    def view(self) -> sim.View:
        return self.views[0].view

    @property
    def detection(self) -> SilhouetteMask | None:
        return self.views[0].detection

    @property
    def rays(self) -> SilhouetteRays | None:
        return self.views[0].rays

    @property
    def model(self) -> ObjectModel:
        return objects.get(self.object_name)

    @property
    def size(self) -> float:
        return float(self.model.extent.max())


def build(config: TransparentConfig, rng: Streams) -> Scene:
    """The scene of one trial; ``rng(name)`` gives the trial's independent stream for each purpose."""
    draw = rng("scene")
    name = config.object_set[int(draw.integers(len(config.object_set)))]
    model = objects.get(name)
    if config.scene == "tbot":
        W_T_O, contacts, occluders = _in_hand(config, model, name, draw)
    else:
        W_T_O, contacts, occluders = _on_table(model, draw), None, []
    cam = config.camera
    K = np.array([[cam.focal, 0.0, (cam.width - 1) / 2.0], [0.0, cam.focal, (cam.height - 1) / 2.0],
                  [0.0, 0.0, 1.0]])
    boxes = [Raycaster(box) for box, _ in occluders]
    views = []
    azimuth = draw.uniform(-np.pi, np.pi)
    for k in range(cam.views):
        if k:
            azimuth += draw.uniform(cam.view_separation_min, cam.view_separation_max) * draw.choice([-1.0, 1.0])
        for _ in range(_PLACEMENT_TRIES):  # a viewpoint from which the hand hides the whole object is drawn again
            W_T_C = _camera(config, model, W_T_O, azimuth, draw)
            C_T_W = W_T_C.inverse()
            try:
                view = sim.render_view(harness.raycaster(model), C_T_W.compose(W_T_O), K, (cam.height, cam.width),
                                       occluders=[(r, C_T_W.compose(T)) for r, (_, T) in zip(boxes, occluders)],
                                       background_C=_background_C(config, W_T_C, W_T_O),
                                       depth_model=depth_model(config), rng=rng(f"depth{k}"))
                break
            except MeasurementError:
                continue
        else:
            raise MeasurementError(f"transparent: no camera of {_PLACEMENT_TRIES} sees the object; check camera.*")
        detection = detect(config, view, rng(f"mask{k}"))
        views.append(CameraView(W_T_C, view, detection, None if detection is None else thinned_rays(detection, config)))
    measured = W_T_G = plane = None
    if config.scene == "tbot":
        t = config.tactile
        noise = rng("kinematics")
        measured = ContactPoints(contacts.p_G + noise.normal(0.0, t.contact_sigma, contacts.p_G.shape), t.contact_sigma)
        bias = np.concatenate([noise.normal(0.0, t.bias_rotation, 3), noise.normal(0.0, t.bias_translation, 3)])
        if noise.random() < t.gross_rate:
            bias[3:] += noise.normal(0.0, t.gross_translation, 3)
        W_T_G = se3.expmap(bias)
    else:
        plane = Plane(np.array([0.0, 0.0, 1.0]), 0.0)
    starts, labels = noisy_starts(config, W_T_O, float(model.extent.max()), rng("starts"))
    hand = tuple(OrientedBox(se3.rotation(T), se3.translation(T), box.extent / 2.0) for box, T in occluders)
    return Scene(name, W_T_O, tuple(views), measured, W_T_G, plane, starts, labels, hand)


def depth_model(config: TransparentConfig) -> sim.TransparentDepth:
    d = config.depth
    return sim.TransparentDepth(edge_px=d.edge_px, p_edge=d.p_edge, edge_bias=d.edge_bias, sigma=d.sigma)


def detect(config: TransparentConfig, view: sim.View, rng: np.random.Generator) -> SilhouetteMask | None:
    """The configured detector's mask of ``view`` (``None`` for a YOLO miss)."""
    m = config.mask
    if config.masks == "exact":
        return view.visible
    if config.masks == "sam2":
        mask = sim.sam2_like(view.visible, rng, max_grow_px=m.sam2_max_grow_px, jagged=m.sam2_jagged)
        if rng.random() < m.sam2_fail_rate:
            mask = sim.sam2_failure(mask, rng, max_fraction=m.sam2_fail_fraction)
        return mask
    if rng.random() < m.yolo_miss_rate:
        return None
    return sim.yolo_like(view, rng, scale=m.yolo_scale, p_fingers_ignored=m.yolo_fingers_ignored)


def thinned_rays(mask: SilhouetteMask, config: TransparentConfig) -> SilhouetteRays:
    """All mask pixels as rays, thinned by the smallest stride that keeps about ``graph.ray_budget`` of them."""
    stride = max(1, int(np.ceil(np.sqrt(mask.mask.sum() / config.graph.ray_budget))))
    return mask_to_rays(mask, config.graph.sigma_silhouette, stride=stride)


def noisy_starts(config: TransparentConfig, W_T_O: gtsam.Pose3, size: float, rng: np.random.Generator
                 ) -> tuple[tuple[gtsam.Pose3, ...], tuple[tuple[float, float], ...]]:
    """SilRef §IV-A2: for every (angle, fraction) pair, rotate by the angle about a random axis through the
    object origin, then translate by fraction × size along a random direction (world frame)."""
    starts, labels = [], []
    for angle in config.noise.rotations:
        for frac in config.noise.translations:
            axis, direction = _unit(rng), _unit(rng)
            R = se3.rotation(W_T_O) @ gtsam.Rot3.AxisAngle(gtsam.Point3(*axis), angle).matrix()
            starts.append(se3.pose(R, se3.translation(W_T_O) + frac * size * direction))
            labels.append((float(angle), float(frac)))
    return tuple(starts), tuple(labels)


def _in_hand(config: TransparentConfig, model: ObjectModel, name: str, draw: np.random.Generator):
    """The object upright in the hand (tilted, offset, just above the palm) and the grasp's true contacts."""
    t = config.tactile
    for _ in range(_PLACEMENT_TRIES):
        tilt_axis = np.array([*_unit_2d(draw), 0.0])
        R = (gtsam.Rot3.AxisAngle(gtsam.Point3(*tilt_axis), draw.uniform(0.0, t.tilt_max))
             .compose(gtsam.Rot3.Rz(draw.uniform(-np.pi, np.pi))))
        W_T_O = gtsam.Pose3(R, np.zeros(3))
        lowest = se3.transform_points(W_T_O, np.asarray(model.mesh.convex_hull.vertices, dtype=float))[:, 2].min()
        offset = draw.uniform(-t.offset_max, t.offset_max, 2)
        W_T_O = gtsam.Pose3(R, np.array([*offset, draw.uniform(0.0, t.palm_gap_max) - lowest]))
        try:
            if t.gripper == "parallel":
                bottom = se3.translation(W_T_O)[2] + model.bounds[0, 2]
                heights = tuple(bottom + f * model.extent[2] for f in PARALLEL_HEIGHTS)
                return W_T_O, sim.parallel_grasp(harness.raycaster(objects.get(name)), W_T_O, heights), []
            h, pads = hand()
            contacts = sim.grasp(h, pads, model, W_T_O, contact_tol=t.contact_tol)
            return W_T_O, contacts, sim.hand_occluders(h, contacts.q)
        except MeasurementError:
            continue
    raise MeasurementError(f"transparent: no grasp of {name!r} found in {_PLACEMENT_TRIES} placements; "
                           "reduce tactile.tilt_max / tactile.offset_max")


def _on_table(model: ObjectModel, draw: np.random.Generator) -> gtsam.Pose3:
    """Upright on the table top z = 0 at a random yaw, within ±5 cm of the table origin."""
    return gtsam.Pose3(gtsam.Rot3.Rz(draw.uniform(-np.pi, np.pi)),
                       np.array([*draw.uniform(-0.05, 0.05, 2), -model.bounds[0, 2]]))


def _camera(config: TransparentConfig, model: ObjectModel, W_T_O: gtsam.Pose3, azimuth: float, draw) -> gtsam.Pose3:
    c = config.camera
    centre = se3.transform_points(W_T_O, model.bounds.mean(axis=0)[None])[0]
    low, high = ((c.elevation_min, c.elevation_max) if config.scene == "tbot"
                 else (c.table_elevation_min, c.table_elevation_max))
    elevation = draw.uniform(low, high)
    direction = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    eye = centre + draw.uniform(c.distance_min, c.distance_max) * direction
    return se3.look_at(eye, centre + draw.normal(0.0, c.aim_sigma, 3), up=(0.0, 0.0, 1.0))


def _background_C(config: TransparentConfig, W_T_C: gtsam.Pose3, W_T_O: gtsam.Pose3) -> Plane:
    """What lies behind the object in the camera frame: a wall facing the camera (TBot) or the table."""
    if config.scene == "tbot":
        depth = float(W_T_C.transformTo(W_T_O.translation())[2])
        return Plane(np.array([0.0, 0.0, -1.0]), -(depth + config.camera.background_gap))
    up = np.array([0.0, 0.0, 1.0])
    return Plane(se3.rotation(W_T_C).T @ up, -float(up @ se3.translation(W_T_C)))


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _unit_2d(rng: np.random.Generator) -> np.ndarray:
    a = rng.uniform(-np.pi, np.pi)
    return np.array([np.cos(a), np.sin(a)])
