"""The simulated world of the RGB-D/proximity thesis's scene calibration (§4.1, Algorithm 1).

* **Scene** — ``n_cubes`` 25 mm cubes resting on the table top (z = 0 of the
  robot base frame W), aligned with the robot axes up to a placement yaw, at
  least ``min_spacing`` apart; a camera ``W_T_C`` looking at them.
* **Calibration error** — the believed extrinsic is ``Δ · W_T_C``: a rotation of
  up to ``extrinsic_rotation_max`` about a random axis through the AR tag
  (held near the cube area, where the thesis's wrist-mounted tag is seen),
  then a translation of ``extrinsic_translation`` in a random direction.
* **Camera** — each cube is rendered by ray casting (:func:`manipgraph.frontends.camera.render_depth`)
  in a small window of the 640 × 480 image, so its cloud holds only the faces the
  camera sees (at most three); depth noise grows as z², and the depth scale is
  off by a per-trial factor.  The published centroid is the centre of mass of
  that cloud — biased toward the visible faces (thesis: ~0.5 cm).
* **Touch** — Algorithm 1 with the Baxter parallel gripper and its finger IR
  sensors (:func:`manipgraph.robots.hands.baxter_gripper`, indices as in the
  thesis: 6 and 14 the inner sensors nearest the tips, 7 and 15 the tip sensors):
  lower until the tip sensors see the table, centre the hand on the cube by
  balancing ``x6`` against ``x14`` in steps of Δ, close: ``P0 = S6``, ``P1 = S14``
  on the two faces across the closing axis; the same across the other
  horizontal axis gives ``P2``, ``P3``.  Each closing happens wherever along the
  face the search found the cube; the fingers close symmetrically about the
  hand, so a cube off-centre by the centring error is pushed by it (thesis
  §4.1.2: "if not aligned properly, the cube would be moved").  The touched
  centroid is Algorithm 1's ``COM(P0–P3)``: it carries half of each closing's
  offset along the face, and its height is where the descent to the table
  stopped (the hand is lowered in steps Δ until the tip sensors read ε_table,
  which puts sensors 6 and 14 at the height of the cube centre).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import gtsam
import numpy as np

from manipgraph import se3
from manipgraph.errors import ConfigError
from manipgraph.frontends.camera import depth_to_points
from manipgraph.records import CentroidObservation, TouchedCentroid
from manipgraph.robots.hands import BAXTER_CLOSED_GAP, baxter_gripper, baxter_ir_array
from manipgraph.scenarios import harness
from manipgraph.scenarios.calibration.config import CalibrationConfig
from manipgraph.scenarios.config import ObjectSpec
from manipgraph.sim.camera import render_depth

IMAGE_W, IMAGE_H = 640, 480  # Asus Xtion depth image
TIP_STANDOFF = 0.0045  # m: ε_table of Algorithm 1: sensors 6/14 then sit at the cube centre's height
S6, S7, S14, S15 = 6, 7, 14, 15  # Algorithm 1's sensor indices into baxter_ir_array

# purposes of the random streams of one trial: ``trial.rng(PURPOSE, cube index)``, the same for every method
SCENE, CLOUD, TOUCH, ORDER = 1, 2, 3, 4


@lru_cache(maxsize=4)
def cube_model(spec: ObjectSpec):
    """The cube of ``config.object``, refused unless it is a cube centred in O with the cube's symmetry
    declared: Algorithm 1 centres the fingers on a cube's faces and the matcher's orientation is a cube's."""
    model = spec.load()
    lo, hi = model.bounds
    if not (np.allclose(hi, hi[0], rtol=0.01) and np.allclose(-lo, hi, atol=0.01 * hi[0])) or len(
            model.symmetry) != 24:
        raise ConfigError(f"config key 'object': the calibration experiment touches cubes centred in O with the "
                          f"24 rotations of a cube declared; {model!r} is not one (a mesh needs symmetry=cube)")
    return model



@lru_cache(maxsize=1)
def gripper():
    """The Baxter parallel gripper and its 16 finger IR sensors (thesis indices 0–15)."""
    model = baxter_gripper()
    return model, tuple(baxter_ir_array(model))


def half_edge(spec: ObjectSpec) -> float:
    return 0.5 * float(cube_model(spec).extent[0])


@dataclass(frozen=True)
class Scene:
    W_T_O: tuple[gtsam.Pose3, ...]  # true cube poses
    W_T_C: gtsam.Pose3  # true camera extrinsic
    W_T_C_believed: gtsam.Pose3  # what the AR-tag calibration gave

    @property
    def centers_W(self) -> np.ndarray:
        return np.array([se3.translation(T) for T in self.W_T_O])


@dataclass(frozen=True)
class View:
    """What the camera publishes for one cube: its cloud (frame C) and the cloud's centre of mass."""

    p_C: np.ndarray
    centroid: CentroidObservation


@dataclass(frozen=True)
class Closing:
    """One closing of the gripper across a horizontal axis: the reported hand pose and finger opening."""

    W_T_G: gtsam.Pose3  # as the arm's kinematics report it
    q: np.ndarray  # finger opening read by the encoder (1,)
    push_sigma: float  # m: how far the centring error may have pushed the cube along the closing axis


@dataclass(frozen=True)
class Touch:
    """Algorithm 1 on one cube: contacts P0–P3 (robot frame), the touched centroid, the two closings."""

    P_W: np.ndarray  # (4, 3): S6, S14 of the closing across x, then across y
    centroid: TouchedCentroid  # COM(P0–P3)
    closings: tuple[Closing, Closing]


def sample_scene(config: CalibrationConfig, trial: harness.Trial) -> Scene:
    """Cube layout, the true camera and its mis-calibrated belief for ``trial``."""
    sc, er = config.scene, config.errors
    rng = trial.rng(SCENE, 0)
    h = half_edge(config.object)
    center = np.asarray(sc.area_center, dtype=float)
    xy: list[np.ndarray] = []
    for _ in range(10000):
        p = center + rng.uniform(-sc.area_half, sc.area_half, 2)
        if all(np.linalg.norm(p - q) >= sc.min_spacing for q in xy):
            xy.append(p)
            if len(xy) == sc.n_cubes:
                break
    else:
        raise ConfigError(f"scene: cannot place {sc.n_cubes} cubes {sc.min_spacing} m apart in a square of half "
                          f"side {sc.area_half} m; enlarge scene.area_half or lower scene.min_spacing")
    yaws = rng.normal(0.0, er.placement_yaw_sigma, sc.n_cubes)
    W_T_O = tuple(gtsam.Pose3(gtsam.Rot3.Rz(a), np.array([p[0], p[1], h])) for p, a in zip(xy, yaws))
    W_T_C = se3.look_at(sc.camera_eye, sc.camera_target)
    axis = rng.normal(size=3)
    angle = rng.uniform(0.0, er.extrinsic_rotation_max)
    pivot = np.array([center[0], center[1], 0.0]) + rng.normal(0.0, er.pivot_sigma, 3)
    direction = rng.normal(size=3)
    R = gtsam.Rot3.AxisAngle(gtsam.Unit3(axis / np.linalg.norm(axis)).point3(), angle)
    t = er.extrinsic_translation * direction / np.linalg.norm(direction)
    delta = gtsam.Pose3(R, pivot - R.matrix() @ pivot + t)
    return Scene(W_T_O=W_T_O, W_T_C=W_T_C, W_T_C_believed=delta.compose(W_T_C))


def extrinsic_prior_covariance(config: CalibrationConfig, W_T_C_believed: gtsam.Pose3) -> np.ndarray:
    """6×6 body-frame covariance of the true extrinsic about the believed one, from the error model's moments.

    To first order the error is the world twist ``η = [ω; t + p × ω]`` (angle ω,
    pivot p = p̄ + δp, translation t), with ``E ωωᵀ = θ²_max/9 I``,
    ``E ttᵀ = |t|²/3 I``, ``E δp δpᵀ = σ_p² I``; the truth is ``Exp(−η)`` times the
    belief, i.e. the body perturbation ``−Ad(W_T_C⁻¹) η``.
    """
    er = config.errors
    s_w2 = max(er.extrinsic_rotation_max ** 2 / 9.0, 1e-10)
    s_t2 = max(er.extrinsic_translation ** 2 / 3.0, 1e-10)
    p0 = np.array([*config.scene.area_center, 0.0])
    P = se3.skew(p0)
    cov = np.zeros((6, 6))
    cov[:3, :3] = s_w2 * np.eye(3)
    cov[3:, 3:] = s_t2 * np.eye(3) + s_w2 * (P @ P.T + 2.0 * er.pivot_sigma ** 2 * np.eye(3))
    cov[:3, 3:] = s_w2 * P.T
    cov[3:, :3] = cov[:3, 3:].T
    return se3.cov_world_to_body(W_T_C_believed, cov)


def intrinsics_window(config: CalibrationConfig, p_C: np.ndarray) -> tuple[np.ndarray, int]:
    """Pinhole ``K`` of the ``crop``-pixel window of the full image centred on the projection of ``p_C``."""
    f, n = config.scene.fx, config.scene.crop
    cx, cy = (IMAGE_W - 1) / 2.0, (IMAGE_H - 1) / 2.0
    u, v = f * p_C[0] / p_C[2] + cx, f * p_C[1] / p_C[2] + cy
    if p_C[2] <= 0 or not (n / 2 <= u <= IMAGE_W - n / 2 and n / 2 <= v <= IMAGE_H - n / 2):
        raise ConfigError(f"scene: a cube projects to pixel ({u:.0f}, {v:.0f}), outside the {IMAGE_W}×{IMAGE_H} "
                          "image; move scene.camera_eye / camera_target so the camera sees every cube")
    u0, v0 = int(round(u)) - n // 2, int(round(v)) - n // 2
    return np.array([[f, 0.0, cx - u0], [0.0, f, cy - v0], [0.0, 0.0, 1.0]]), n


def see(config: CalibrationConfig, scene: Scene, i: int, trial: harness.Trial) -> View:
    """Cube ``i``'s depth cloud (frame C, only what the camera sees) and its centre of mass."""
    C_T_O = scene.W_T_C.between(scene.W_T_O[i])
    center_C = se3.translation(C_T_O)
    K, n = intrinsics_window(config, center_C)
    z = float(center_C[2])
    sigma = config.errors.depth_sigma_1m * z ** 2
    depth = render_depth(harness.raycaster(cube_model(config.object)), C_T_O, K, (n, n), sigma=sigma,
                         rng=trial.rng(CLOUD, i))
    p_C = depth_to_points(depth, K)
    com = p_C.mean(axis=0)
    ray = com / np.linalg.norm(com)
    cov = sigma ** 2 / len(p_C) * np.outer(ray, ray) + config.graph.centroid_sigma ** 2 * np.eye(3)
    return View(p_C=p_C, centroid=CentroidObservation(p_C=com, covariance=cov))


def touch(config: CalibrationConfig, scene: Scene, i: int, trial: harness.Trial) -> Touch:
    """Algorithm 1 ``find_object_centroid`` on cube ``i``: a centred closing across x, then one across y.

    Each closing happens where the search found the cube: centred across the
    closing axis (balance of x6 and x14 on the Δ grid), anywhere along the face
    (within ``contact_offset_max``) in the other axis.  The closing pushes the
    cube onto the hand's centre.
    """
    er = config.errors
    rng = trial.rng(TOUCH, i)
    _, mounts = gripper()
    h = half_edge(config.object)
    cube = se3.translation(scene.W_T_O[i]).copy()  # moves when a closing pushes it
    q = np.array([h - BAXTER_CLOSED_GAP / 2.0])  # each finger's opening when both touch the cube
    step = er.centering_step
    push_sigma = float(np.sqrt(step ** 2 / 12.0 + er.ir_sigma ** 2 / 2.0))
    contacts, closings = [], []
    for axis in (0, 1):
        # lowering in steps Δ_Z while the tip sensors read more than ε_table: the hand stops on its grid
        standoff = TIP_STANDOFF + rng.normal(0.0, er.ir_sigma) - step * rng.uniform(0.0, 1.0)
        other = 1 - axis
        balanced = cube[axis] + rng.normal(0.0, er.ir_sigma / np.sqrt(2.0))  # where x6 = x14 reads balanced
        phase = rng.uniform(0.0, 1.0)
        hand = np.empty(3)
        hand[axis] = balanced if step == 0 else step * (np.round(balanced / step - phase) + phase)
        hand[other] = cube[other] + rng.uniform(-er.contact_offset_max, er.contact_offset_max)
        hand[2] = standoff + se3.translation(mounts[S7].B_T_S(q))[2]  # the gripper's z points down
        cube[axis] = hand[axis]  # the fingers close symmetrically: the cube ends centred
        y_g, z_g = np.eye(3)[axis], np.array([0.0, 0.0, -1.0])
        R = np.column_stack([np.cross(y_g, z_g), y_g, z_g])
        W_T_G_read = se3.pose(R, hand + rng.normal(0.0, er.arm_sigma, 3))
        q_read = q + rng.normal(0.0, er.encoder_sigma, 1)
        closings.append(Closing(W_T_G=W_T_G_read, q=q_read, push_sigma=push_sigma))
        for s in (S6, S14):
            contacts.append(se3.translation(mounts[s].W_T_S(q_read, W_T_G_read)))
    P_W = np.array(contacts)
    return Touch(P_W=P_W, centroid=TouchedCentroid(p_W=P_W.mean(axis=0), covariance=touch_covariance(config)),
                 closings=(closings[0], closings[1]))


def touch_covariance(config: CalibrationConfig) -> np.ndarray:
    """Covariance of Algorithm 1's COM(P0–P3) about the cube centre under this error model.  In x: the first
    closing's centring (Δ grid, uniform, and the IR balance), half the second closing's offset along the face
    (uniform), the arm error; y likewise; z: the two descents (Δ grid and a tip reading each), the arm error.
    The descents also leave a mean height error of −Δ/2 (the same for every cube)."""
    er = config.errors
    step2, ir2, arm2 = er.centering_step ** 2, er.ir_sigma ** 2, er.arm_sigma ** 2
    across = step2 / 12.0 + ir2 / 2.0 + er.contact_offset_max ** 2 / 12.0 + arm2
    height = (step2 / 12.0 + ir2) / 2.0 + arm2 / 2.0
    return np.diag([across, across, height])
