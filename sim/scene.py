"""A public in-hand scene simulator: a user's object held in a gripper on an arm, seen and touched.

:class:`GraspScene` simulates what the in-hand pose thesis and the in-hand
RGB+GelSight paper record, for any :class:`~manipgraph.objects.ObjectModel`:

* **Grasp** (:meth:`GraspScene.grasp`): the object is placed at a nominal
  in-hand pose ``G_T_O`` (G: the gripper's root link) and the fingers close
  until the pads press ``squeeze`` into it — bisection on the finger joint on
  the pads' deepest penetration (the model's SDF at a grid of points on each pad
  surface); the object is then slid along the closing axis until both pads press
  equally (a parallel gripper centres what it squeezes).  An object the open
  gripper cannot hold, or the closed one does not reach, is a :class:`ModelError`.
* **Motion** (:meth:`GraspScene.move`): arm joints; the gripper's root sits on
  the arm's flange (``mount_link``, ``panda_link8`` for the Panda).  With
  ``creep`` (6 σ, [ω; v] in radians and metres) the held object also creeps in
  the hand at every move, ``G_T_O ← G_T_O·Exp(ξ)``, ξ ~ N(0, diag(creep²)) —
  the random walk the grasp / slip factor models while the object is held.
* **Events**: :meth:`slip` turns and shifts the in-hand pose by a random
  rotation and translation of the given magnitudes and re-closes the fingers;
  :meth:`regrasp` re-grasps at a new nominal in-hand pose.
* **Observation** (:meth:`observe`): the truth (``W_T_O``, ``W_T_G``, ``G_T_O``,
  joint values), noisy joint readings (:class:`~manipgraph.records.JointReading`,
  ``joint_sigma`` per joint), a depth image from a fixed camera with the gripper
  as occluder (a pixel keeps the object only where the object is nearer than
  the gripper's links), and one GelSight depth image per pad
  (:func:`~manipgraph.sim.tactile.render_tactile_depth`, with the correlated
  pixel noise of ``docs/tactile-noise.md``; None where a pad touches nothing).
* **Proximity** (:meth:`GraspScene.tof`): the readings of a ToF module mounted on
  a gripper link (:class:`~manipgraph.robots.sensors.Mount`), one beam along its +z
  or a fan of given directions, cast against the object
  (:class:`~manipgraph.sim.tof.TofSensor`: range noise, no return beyond the
  colour's detection range); in the module's frame S, ready for
  :func:`~manipgraph.factors.proximity_range` with that mount.

Randomness comes from one generator seeded by ``seed``: a scene is reproducible
from (object, settings, seed, calls).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
import open3d as o3d
import trimesh
from numpy.typing import ArrayLike

from manipgraph import se3
from manipgraph.errors import MeasurementError, ModelError
from manipgraph.frontends.camera import pixel_rays
from manipgraph.objects import ObjectModel, axis_angle, raycasting_scene
from manipgraph.records import JointReading, ProximityBeams, TactileDepthImage
from manipgraph.robots.hands import robotiq_inhand_sensors
from manipgraph.robots.model import RobotModel
from manipgraph.robots.sensors import Mount
from manipgraph.sim.raycast import Raycaster, add_noise
from manipgraph.sim.tactile import render_tactile_depth
from manipgraph.sim.tof import Colour, TofSensor

_PAD_PROBES = 12  # probe points per pad side in the closing search
_BISECTIONS = 30  # finger-joint bisection steps: 0.8 rad / 2³⁰, far below a micrometre at the pads
_CENTRING_ROUNDS = 4


@dataclass(frozen=True)
class SceneFrame:
    """One observation of the scene: the truth, the noisy joint readings and the rendered sensors."""

    step: int
    event: str
    W_T_O: gtsam.Pose3
    W_T_G: gtsam.Pose3
    G_T_O: gtsam.Pose3
    q_arm: np.ndarray
    q_gripper: np.ndarray
    joints: JointReading
    depth: np.ndarray
    gelsight: tuple[TactileDepthImage | None, ...]


class GraspScene:
    """An object in a gripper on an arm, a fixed depth camera and the gripper's GelSight pads (module docstring)."""

    def __init__(self, model: ObjectModel, gripper: RobotModel, arm: RobotModel, *, seed: int,
                 pads: list[Mount] | None = None, mount_link: str = "panda_link8", W_T_B: gtsam.Pose3 | None = None,
                 W_T_C: gtsam.Pose3 | None = None, K: np.ndarray | None = None,
                 image_shape: tuple[int, int] = (240, 320),
                 depth_sigma: float = 1.5e-3, joint_sigma: float = 1e-4, gelsight_sigma: float = 2e-5,
                 correlation_length: float = 1e-4, gelsight_stride: int = 4, squeeze: float = 5e-4,
                 creep: ArrayLike | None = None):
        if mount_link not in arm.links:
            raise ModelError(f"mount_link '{mount_link}' is not a link of {arm.name}; its links are {list(arm.links)}")
        if not (0.0 < squeeze < 2e-3):
            raise ModelError(f"squeeze must be an indentation in metres in (0, 0.002), got {squeeze!r}")
        self.model, self.gripper, self.arm = model, gripper, arm
        self.pads = [m for m in robotiq_inhand_sensors(gripper) if m.name.startswith("gelsight")] if pads is None \
            else list(pads)
        self.mount_link, self.squeeze = mount_link, float(squeeze)
        self.W_T_B = gtsam.Pose3() if W_T_B is None else W_T_B
        self.K = np.array([[570.0, 0.0, image_shape[1] / 2], [0.0, 570.0, image_shape[0] / 2], [0.0, 0.0, 1.0]]) \
            if K is None else np.asarray(K, dtype=float)
        self.image_shape = image_shape
        self.W_T_C = W_T_C
        self.depth_sigma, self.joint_sigma = float(depth_sigma), float(joint_sigma)
        self.gelsight_sigma, self.correlation_length = float(gelsight_sigma), float(correlation_length)
        self.gelsight_stride = int(gelsight_stride)
        self.creep = np.zeros(6) if creep is None else np.asarray(creep, dtype=float)
        if self.creep.shape != (6,) or not np.all(np.isfinite(self.creep)) or np.any(self.creep < 0.0):
            raise ModelError(f"creep must be 6 sigmas ≥ 0 ([ω; v]: rad, m) of the in-hand drift per move, "
                             f"got {creep!r}")
        self.rng = np.random.default_rng(seed)
        self.raycaster = Raycaster(model)
        self._link_meshes = {link: self._visual(link) for link in gripper.links}
        self.q_arm = 0.5 * (arm.lower + arm.upper)
        self.q_gripper = np.zeros(gripper.n_joints)
        self.G_T_O: gtsam.Pose3 | None = None
        self.event, self.step = "grasp", 0

    # ------------------------------------------------------------- events
    def grasp(self, G_T_O: gtsam.Pose3) -> None:
        """Place the object at ``G_T_O`` and close the fingers until both pads press ``squeeze`` into it."""
        self.q_gripper, self.G_T_O = self._close(G_T_O)
        self.event = "grasp"

    def move(self, q_arm: np.ndarray) -> None:
        """Move the arm (the object rides along in the hand, creeping by ``creep`` if held)."""
        self.q_arm = self.arm.check_joints(q_arm)[0]
        if self.G_T_O is not None and np.any(self.creep > 0.0):
            self.G_T_O = self.G_T_O.compose(se3.expmap(self.rng.normal(0.0, 1.0, 6) * self.creep))

    def slip(self, translation: float, rotation: float) -> None:
        """The object slips in the hand by ``translation`` metres and ``rotation`` radians in random directions."""
        self._held()
        axis, direction = self.rng.normal(size=3), self.rng.normal(size=3)
        delta = se3.pose(axis_angle(axis, rotation), translation * direction / np.linalg.norm(direction))
        self.q_gripper, self.G_T_O = self._close(self.G_T_O.compose(delta))
        self.event = "slip"

    def regrasp(self, G_T_O: gtsam.Pose3) -> None:
        """Open, and grasp again at a new nominal in-hand pose."""
        self.grasp(G_T_O)
        self.event = "regrasp"

    # -------------------------------------------------------- observation
    @property
    def W_T_G(self) -> gtsam.Pose3:
        return self.W_T_B.compose(self.arm.fk(self.q_arm, self.mount_link))

    def observe(self) -> SceneFrame:
        """The truth and every sensor at the current state (see the module docstring)."""
        self._held()
        W_T_G = self.W_T_G
        W_T_O = W_T_G.compose(self.G_T_O)
        noisy = self.q_arm + self.rng.normal(0.0, self.joint_sigma, self.q_arm.shape)
        joints = JointReading(names=self.arm.joint_names, q=noisy, sigma=np.full(self.arm.n_joints, self.joint_sigma))
        frame = SceneFrame(self.step, self.event, W_T_O, W_T_G, self.G_T_O, self.q_arm.copy(), self.q_gripper.copy(),
                           joints, self._depth(W_T_G, W_T_O), tuple(self._gelsight(pad) for pad in self.pads))
        self.step += 1
        self.event = "hold"
        return frame

    def tof(self, mount: Mount, directions_S: ArrayLike | None = None, *, sensor: TofSensor | None = None,
            colour: Colour = "white") -> ProximityBeams:
        """ToF readings of ``mount`` (a module on one of the gripper's links) at the current state: one beam along
        the module's +z, or one per row of ``directions_S`` (unit vectors in its frame S), all from its origin.
        The object is the only target (the gripper's own links do not occlude the beams); ``sensor`` defaults to
        :class:`~manipgraph.sim.tof.TofSensor`'s VL6180x model."""
        self._held()
        if mount.robot is not self.gripper:
            raise ModelError(f"tof: mount '{mount.name}' is on {getattr(mount.robot, 'name', 'the world')}, not on "
                             f"the scene's gripper {self.gripper.name}")
        d = np.array([[0.0, 0.0, 1.0]]) if directions_S is None else np.asarray(directions_S, dtype=float)
        if d.ndim != 2 or d.shape[1] != 3 or len(d) == 0:
            raise MeasurementError(f"tof: directions_S must be (N, 3) unit vectors, got shape {d.shape}")
        S_T_O = mount.B_T_S(self.q_gripper).between(self.G_T_O)
        tof = TofSensor() if sensor is None else sensor
        return tof.simulate(self.raycaster, S_T_O, np.zeros_like(d), d, self.rng, colour=colour,
                            stamp=float(self.step), sensor=mount.name)

    def camera(self) -> gtsam.Pose3:
        """``W_T_C``: the given one, else 0.6 m from the grasp along world −x, looking at it."""
        if self.W_T_C is not None:
            return self.W_T_C
        target = se3.translation(self.W_T_G.compose(self.G_T_O))
        return se3.look_at(target + np.array([0.6, 0.1, 0.2]), target, up=(0.0, 0.0, 1.0))

    # ------------------------------------------------------------ helpers
    def _held(self) -> None:
        if self.G_T_O is None:
            raise MeasurementError("the scene holds no object yet: call grasp(G_T_O) first")

    def _visual(self, link: str) -> trimesh.Trimesh | None:
        try:
            return self.gripper.visual_mesh(link)
        except ModelError:
            return None

    def _pad_points(self, pad: Mount, q: np.ndarray) -> np.ndarray:
        """Probe points on the pad surface, in the gripper root frame G."""
        w, h = pad.sensor.width, pad.sensor.height
        u, v = np.meshgrid(np.linspace(-w / 2, w / 2, _PAD_PROBES), np.linspace(-h / 2, h / 2, _PAD_PROBES))
        p_S = np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], axis=1)
        return se3.transform_points(pad.B_T_S(q), p_S)

    def _penetrations(self, G_T_O: gtsam.Pose3, q: np.ndarray) -> np.ndarray:
        """Deepest penetration of the object into each pad (metres, ≤ 0 where it does not touch)."""
        return np.array([-float(np.min(self.model.sdf(se3.inverse_transform_points(G_T_O, self._pad_points(p, q)))))
                         for p in self.pads])

    def _close(self, G_T_O: gtsam.Pose3) -> tuple[np.ndarray, gtsam.Pose3]:
        lo, hi = self.gripper.lower.copy(), self.gripper.upper.copy()
        if np.any(self._penetrations(G_T_O, lo) > 0.0):
            raise ModelError(f"{self.model.name} at this G_T_O intersects the open gripper's pads; "
                             "place it between them")
        for _ in range(_CENTRING_ROUNDS):
            q = self._bisect(G_T_O, lo, hi)
            pen = self._penetrations(G_T_O, q)
            normal_G = se3.rotation(self.pads[0].B_T_S(q))[:, 2]  # first pad's +z: towards the other pad
            # a pad pressing deeper pushes the object away from it: shift along the closing axis to balance
            G_T_O = se3.pose(se3.rotation(G_T_O), se3.translation(G_T_O) + 0.5 * (pen[0] - pen[-1]) * normal_G)
        return q, G_T_O

    def _bisect(self, G_T_O: gtsam.Pose3, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        if np.max(self._penetrations(G_T_O, hi)) < self.squeeze:
            raise ModelError(f"the closed gripper does not reach {self.model.name}: too small or placed off the pads")
        a, b = lo, hi
        for _ in range(_BISECTIONS):
            mid = 0.5 * (a + b)
            if np.max(self._penetrations(G_T_O, mid)) < self.squeeze:
                a = mid
            else:
                b = mid
        return b

    def _depth(self, W_T_G: gtsam.Pose3, W_T_O: gtsam.Pose3) -> np.ndarray:
        W_T_C = self.camera()
        d_C = pixel_rays(self.K, self.image_shape).reshape(-1, 3)
        t, hit, _ = self.raycaster.cast(W_T_C.between(W_T_O), np.zeros_like(d_C), d_C)
        C_T_G = W_T_C.between(W_T_G)
        parts = []
        for link, mesh in self._link_meshes.items():
            if mesh is not None:
                parts.append(mesh.copy().apply_transform(C_T_G.compose(self.gripper.fk(self.q_gripper, link)).matrix()))
        if parts:
            rays = np.hstack([np.zeros_like(d_C), d_C]).astype(np.float32)
            t_grip = raycasting_scene(trimesh.util.concatenate(parts)).cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
            hit &= t < t_grip  # the gripper occludes what lies behind it
        t = add_noise(np.where(hit, t, 0.0), hit, self.depth_sigma, self.rng)
        return np.where(hit, t * d_C[:, 2], 0.0).reshape(self.image_shape)

    def _gelsight(self, pad: Mount) -> TactileDepthImage | None:
        S_T_O = pad.B_T_S(self.q_gripper).between(self.G_T_O)
        rows, cols = pad.sensor.image_shape
        s = self.gelsight_stride
        try:
            image = render_tactile_depth(self.raycaster, S_T_O, (rows // s, cols // s), pad.sensor.pixel_pitch * s,
                                         pad.sensor.max_depth, sigma=self.gelsight_sigma, rng=self.rng,
                                         correlation_length=self.correlation_length, sensor=pad.name)
        except MeasurementError as exc:  # the object reaches through the pad: this grasp cannot hold it
            raise ModelError(f"{self.model.name} has moved into {pad.name} ({exc}); the gripper cannot hold it "
                             "here") from exc
        return image if np.any(image.depth > 0.0) else None
