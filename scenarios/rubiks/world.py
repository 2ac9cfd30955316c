"""The simulated world of the Rubik's-cube scenario: cube, two-arm cell, grasps, and their true errors.

Geometry (pre-touch Rubik's cube thesis, ch. 3): a 57 mm cube of 19 mm
sub-cubes, held by one of two PR2-like grippers of
:func:`manipgraph.robots.cell.rubiks_cell` while the other turns a face.

Frames.  ``O`` is the cube (+x = R, +y = U, +z = F faces).  ``G`` is the
robot's gripper frame (z approach, y closing).  ``H`` is the thesis's frame of
the holding gripper — x along the fingertips, y the closing direction, z = x × y
(``G_T_H``); every in-hand offset and error is reported in it.  The cube's
orientation in the holding gripper is fixed per arm (thesis constraint 3):

* left holds — pinches the U/D faces, fingertips towards R: ``O`` axes = ``H`` axes;
  R faces the right arm (+x_H), F and B are the bottom and top faces;
* right holds — pinches F/B, fingertips towards L: x_H = −x_O, y_H = +z_O, z_H = +y_O.

Grasp points (three per holding finger, thesis Fig. 3.2): the pad centre sits
on a boundary between sub-cubes so that two layers are held and the face to
turn is free (e.g. left, R free: pad at x_O = −9.5 mm).  The turning gripper
grasps the outer layer of its face at the mid-point, fingertips into the face.

True errors (all from :class:`~manipgraph.scenarios.rubiks.config.ErrorModel`):
a fixed error of each arm's base pose per trial, applied about the arm's home
tool point; encoder noise on every joint reading; when a gripper closes on the
cube the pinch centres the cube along the closing axis and squares it against
the pads, and the in-hand x, z and rotation about the pinch axis get the
regrasp execution error; every face turn makes the holding grasp slip in x, z.
A grasp fails when its actual x or z offset from the nominal grasp point
exceeds the tolerance (half a sub-cube).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import gtsam
import numpy as np

from manipgraph import se3
from manipgraph.errors import ConfigError, ModelError
from manipgraph.records import ProximityBeams
from manipgraph.scenarios.rubiks.config import RubiksConfig
from manipgraph.scenarios.rubiks.cube import FACE_NORMAL_O
from manipgraph.scenarios.rubiks.fsm import Arm, Transfer, Turn
from manipgraph.units import mm

CUBE_SIZE = mm(57.0)
SUBCUBE = mm(19.0)
HALF = CUBE_SIZE / 2

# The thesis frame H in the robot gripper frame G: x_H = z_G, y_H = y_G, z_H = −x_G.
G_T_H = se3.pose(np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]))
H_T_G = G_T_H.inverse()

# H axes expressed in O, per holding arm.
_R_OH = {"left": np.eye(3), "right": np.column_stack([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])}
# Pad centre of each grasp point in O (metres); index = grasp point (fsm.GRASP_POINT).
_GRASP_POINTS_O = {
    "left": (mm((-9.5, 0.0, 0.0)), mm((0.0, 0.0, -9.5)), mm((0.0, 0.0, 9.5))),    # R, F, B free
    "right": (mm((9.5, 0.0, 0.0)), mm((0.0, -9.5, 0.0)), mm((0.0, 9.5, 0.0))),    # L, U, D free
}

_IK_RESTARTS = 40
HOLD_ROLL = np.pi / 2  # rad: the holding home's roll about the approach axis relative to the cell's home
# Purposes of the per-event random streams (every draw of a trial is reproducible from its seed, and
# every method sees the same draws for the same event).  The ids are part of the results: never renumber.
CALIBRATION, PICKUP, HOLDER_READING, SCAN_TOF, GRASP_READING, GRASP_EXEC, TURN_SLIP = 0, 1, 2, 4, 5, 6, 7


def event_rng(seed: int, event: int, purpose: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(event), int(purpose)])


@lru_cache(maxsize=1)
def cell():
    """The two-arm cell (built once per process: its home poses come from inverse kinematics)."""
    from manipgraph.robots.cell import rubiks_cell

    return rubiks_cell()


@lru_cache(maxsize=2)
def holding_q(arm: Arm) -> np.ndarray:
    """Joint values of ``arm``'s holding home: the cell's home pose rolled by 90° about the approach axis, so
    the holder pinches vertically and the faces it leaves free face the other arm, the front and the back
    (at the cell's own home roll the face to turn on top is out of the Panda's reach)."""
    ca = cell_arm(arm)
    B_T_G = ca.arm.fk(ca.q_home).compose(gtsam.Pose3(gtsam.Rot3.Rz(HOLD_ROLL), np.zeros(3)))
    return ca.arm.inverse_kinematics(B_T_G, ca.q_home)


def calibration_pivot(arm: Arm) -> gtsam.Pose3:
    """``B_T_C``: the frame (world-aligned, at the cube's home position) about which an arm's base calibration
    error is drawn — a calibration done in the workspace is accurate there, and its rotation error grows
    with the distance from it."""
    c = cell()
    return cell_arm(arm).W_T_B.between(gtsam.Pose3(gtsam.Rot3(), np.asarray(c.W_p_cube_home, dtype=float)))


@lru_cache(maxsize=1)
def cube_model():
    from manipgraph import objects

    return objects.get("rubiks_cube")


@lru_cache(maxsize=1)
def raycaster():
    from manipgraph.sim.raycast import Raycaster

    return Raycaster(cube_model())


# ---------------------------------------------------------------------------------------------- grasp geometry
def O_T_H_hold(arm: Arm, grasp_point: int) -> gtsam.Pose3:
    """Nominal frame H of ``arm`` holding the cube at ``grasp_point`` (pad centre), in the cube frame."""
    return se3.pose(_R_OH[arm], _GRASP_POINTS_O[arm][grasp_point])


def O_T_H_turn(face: str, holder: Arm) -> gtsam.Pose3:
    """Nominal frame H of the turning gripper: fingertips into ``face``, pads on the outer layer's mid-point,
    closing across the holder's pinch axis (so the two grippers' fingers do not meet)."""
    n = FACE_NORMAL_O[face]
    y_hold = _R_OH[holder][:, 1]
    y = np.cross(n, y_hold)
    x = -n
    return se3.pose(np.column_stack([x, y, np.cross(x, y)]), n * SUBCUBE)


def O_T_G_scan(holder: Arm, tip_in_G: np.ndarray, standoff: float) -> gtsam.Pose3:
    """Scan pose of the free gripper (thesis ch. 3.4): its approach normal to the holder's +x_H face, closing
    along z_H, so the tip module's beam sweeps across the +z_H edge; ``standoff`` is the final reading's range."""
    R_OH = _R_OH[holder]
    x_H, z_H = R_OH[:, 0], R_OH[:, 2]
    z_G, y_G = -x_H, z_H
    R_OG = np.column_stack([np.cross(y_G, z_G), y_G, z_G])
    return se3.pose(R_OG, x_H * (HALF + standoff + tip_in_G[2]))


def grasp_frame(step: Transfer | Turn, holder: Arm) -> gtsam.Pose3:
    """``O_T_H`` the free gripper aims for in ``step``."""
    if isinstance(step, Transfer):
        return O_T_H_hold(step.taker, step.grasp_point)
    return O_T_H_turn(step.face, holder)


def spec_key(step: Transfer | Turn | None) -> tuple:
    """Hashable name of what the free gripper aims for: the scan (``None``), a turn or a take-over."""
    if step is None:
        return ("scan",)
    return ("take", step.grasp_point) if isinstance(step, Transfer) else ("turn", step.face)


def target_frame(key: tuple, holder: Arm, free: Arm, mount: str, standoff: float) -> gtsam.Pose3:
    """``O_T_G`` the free gripper aims for, for a :func:`spec_key` ``key``."""
    if key[0] == "scan":
        ca = cell_arm(free)
        return O_T_G_scan(holder, tip_in_G(ca, scan_mount(ca, mount)), standoff)
    if key[0] == "take":
        return O_T_H_hold(free, key[1]).compose(H_T_G)
    return O_T_H_turn(key[1], holder).compose(H_T_G)


@lru_cache(maxsize=512)
def nominal_q(free: Arm, holder: Arm, holder_gp: int, key: tuple, mount: str, standoff: float) -> np.ndarray:
    """Joint values of ``free`` for its target when everything is nominal (the start of every command's IK):
    from the home pose first, then from seeded restarts (a face turned from below needs another branch)."""
    ca = cell_arm(free)
    h = cell_arm(holder)
    W_T_O = h.W_T_B.compose(h.arm.fk(holding_q(holder))).compose(G_T_H).compose(O_T_H_hold(holder, holder_gp).inverse())
    B_T_G = ca.W_T_B.between(W_T_O.compose(target_frame(key, holder, free, mount, standoff)))
    starts = [ca.q_home] + list(np.random.default_rng(0).uniform(ca.arm.lower, ca.arm.upper, (_IK_RESTARTS, ca.arm.n_joints)))
    for q0 in starts:
        try:
            q = ca.arm.inverse_kinematics(B_T_G, q0)
        except ModelError:
            continue
        return q
    raise ModelError(f"the {free} arm cannot reach its {key} pose with the {holder} gripper holding at grasp point "
                     f"{holder_gp} ({_IK_RESTARTS} IK restarts); the cell geometry does not fit the scenario")


def command(free: Arm, W_T_G_target: gtsam.Pose3, W_T_B_believed: gtsam.Pose3, q_start: np.ndarray) -> np.ndarray:
    """Joint command that puts ``free``'s gripper at ``W_T_G_target`` according to the believed base pose."""
    return cell_arm(free).arm.inverse_kinematics(W_T_B_believed.between(W_T_G_target), q_start)


def cell_arm(arm: Arm):
    return cell().left if arm == "left" else cell().right


def scan_mount(ca, name: str):
    mounts = {m.name: m for m in ca.sensors}
    if name not in mounts:
        raise ConfigError(f"scan.mount: unknown ToF module {name!r}; choose one of {sorted(mounts)}")
    return mounts[name]


def xz_offset(H_T_O: gtsam.Pose3, O_T_H_nominal: gtsam.Pose3) -> np.ndarray:
    """The (x, z) offset, in H, of the cube centre from where the nominal grasp puts it."""
    d = se3.translation(H_T_O) - se3.translation(O_T_H_nominal.inverse())
    return d[[0, 2]]


# ---------------------------------------------------------------------------------------------- the world
@dataclass(frozen=True)
class Sweep:
    """One closing sweep: ToF beams in the scanning gripper's frame G (from its *read* finger angles)."""

    arm: Arm
    q_arm_read: np.ndarray  # the scanning arm's joint reading
    beams: ProximityBeams


@dataclass(frozen=True)
class GraspOutcome:
    offset: np.ndarray  # actual (x, z) offset in the grasping gripper's H frame, metres
    ok: bool
    H_T_O: gtsam.Pose3  # in-hand pose of the grasping gripper after the pinch


class World:
    """Ground truth of one trial: true arm bases, which gripper holds, the true in-hand pose."""

    def __init__(self, config: RubiksConfig, seed: int):
        self.config = config
        self.err = config.errors
        self.seed = int(seed)
        self.cell = cell()
        rng = event_rng(seed, 0, CALIBRATION)
        self.W_T_B = {arm: self._perturbed_base(arm, rng) for arm in ("left", "right")}
        scan_mount(self.cell.left, config.scan.mount)
        self.holder: Arm = "left"
        self.H_T_O = gtsam.Pose3()

    # ---------------------------------------------------------------- kinematics
    def arm(self, name: Arm):
        return cell_arm(name)

    def W_T_G(self, arm: Arm, q: np.ndarray) -> gtsam.Pose3:
        """True gripper pose of ``arm`` at joint values ``q`` (true base)."""
        return self.W_T_B[arm].compose(self.arm(arm).arm.fk(q))

    def W_T_O(self) -> gtsam.Pose3:
        """True cube pose: held by ``holder`` at its home pose."""
        return self.W_T_G(self.holder, holding_q(self.holder)).compose(G_T_H).compose(self.H_T_O)

    def read(self, q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Encoder reading of joint values ``q``."""
        return np.asarray(q, dtype=float) + rng.normal(0.0, self.err.encoder_sigma, np.shape(q)) \
            if self.err.encoder_sigma > 0 else np.array(q, dtype=float)

    # ---------------------------------------------------------------- events
    def pickup(self, holder: Arm, grasp_point: int, rng: np.random.Generator) -> None:
        nominal = O_T_H_hold(holder, grasp_point).inverse()
        dx, dz = rng.normal(0.0, self.err.pickup_sigma, 2)
        self.holder = holder
        self.H_T_O = gtsam.Pose3(nominal.rotation(), se3.translation(nominal) + np.array([dx, 0.0, dz]))

    def sweep(self, arm: Arm, q_arm: np.ndarray, rng: np.random.Generator) -> Sweep:
        """The closing sweep of ``arm``'s fingertip ToF module at arm joints ``q_arm`` (thesis ch. 3.4)."""
        from manipgraph.sim.tof import TofSensor

        cfg, err = self.config.scan, self.err
        tof_rng, fault_rng, read_rng = rng.spawn(3)  # separate streams: every method sees the same faults
        ca = self.arm(arm)
        mount = scan_mount(ca, cfg.mount)
        lower, upper = ca.gripper.lower[0], ca.gripper.upper[0]
        finger = np.linspace(upper, lower, cfg.readings)  # open → closed
        finger_read = np.clip(self.read(finger, read_rng), lower, upper)
        o_true, d_true = beam_geometry(ca, mount, finger)
        o_read, d_read = beam_geometry(ca, mount, finger_read)
        G_T_O = self.W_T_G(arm, q_arm).between(self.W_T_O())
        sim = TofSensor(sigma=err.tof_sigma, sigma_outside=3.0 * err.tof_sigma).simulate(
            raycaster(), G_T_O, o_true, d_true, tof_rng, colour="black")
        rng_m, returned = sim.range.copy(), sim.returned.copy()
        if fault_rng.random() < err.missed_edge_rate and returned.any():
            first = int(np.argmax(returned))
            lost = slice(first, first + err.missed_edge_readings)
            returned[lost], rng_m[lost] = False, sim.max_range
        spurious = fault_rng.random(cfg.readings) < err.spurious_rate
        spurious_range = fault_rng.uniform(0.0, sim.max_range, cfg.readings)
        rng_m[spurious] = spurious_range[spurious]
        returned[spurious] = True
        beams = ProximityBeams(origin_S=o_read, direction_S=d_read, range=rng_m, sigma=err.tof_sigma,
                               max_range=sim.max_range, returned=returned, sensor=cfg.mount)
        return Sweep(arm, self.read(q_arm, read_rng), beams)

    def close(self, arm: Arm, q_arm: np.ndarray, O_T_H_nominal: gtsam.Pose3, rng: np.random.Generator) -> GraspOutcome:
        """``arm`` closes on the cube at joints ``q_arm``: pinch, execution error, success check."""
        W_T_H = self.W_T_G(arm, q_arm).compose(G_T_H)
        raw = W_T_H.between(self.W_T_O())
        H_T_O = self._pinch(raw, O_T_H_nominal.inverse(), rng)
        offset = xz_offset(H_T_O, O_T_H_nominal)
        return GraspOutcome(offset, bool(np.all(np.abs(offset) <= self.config.tolerance)), H_T_O)

    def take(self, taker: Arm, outcome: GraspOutcome) -> None:
        """``taker`` now holds the cube (the other gripper opened) and carries it to its home pose."""
        self.holder = taker
        self.H_T_O = outcome.H_T_O

    def turn_slip(self, rng: np.random.Generator) -> None:
        """The holding grasp slips in x, z while the other gripper turns a face."""
        dx, dz = rng.normal(0.0, self.err.turn_slip_sigma, 2)
        self.H_T_O = gtsam.Pose3(self.H_T_O.rotation(), se3.translation(self.H_T_O) + np.array([dx, 0.0, dz]))

    # ---------------------------------------------------------------- internals
    def _perturbed_base(self, arm: Arm, rng: np.random.Generator) -> gtsam.Pose3:
        """True base = nominal base moved by ξ ~ N(0, Σ_cal) applied about the workspace point (see
        :func:`calibration_pivot`)."""
        xi = np.concatenate([rng.normal(0.0, self.err.calibration_sigma_rot, 3),
                             rng.normal(0.0, self.err.calibration_sigma, 3)])
        B_T_C = calibration_pivot(arm)
        return self.arm(arm).W_T_B.compose(B_T_C).compose(se3.expmap(xi)).compose(B_T_C.inverse())

    def _pinch(self, raw: gtsam.Pose3, nominal: gtsam.Pose3, rng: np.random.Generator) -> gtsam.Pose3:
        """In-hand pose after closing: centred along y_H and squared against the pads (up to ``pinch_sigma``),
        x, z and the rotation about y_H kept from ``raw`` plus the regrasp execution error."""
        err = self.err
        omega = gtsam.Rot3.Logmap(raw.rotation().compose(nominal.rotation().inverse()))
        dx, dz = rng.normal(0.0, err.regrasp_sigma, 2)
        dy, tilt_x, tilt_z = rng.normal(0.0, err.pinch_sigma, 3)
        omega_new = np.array([tilt_x, omega[1] + rng.normal(0.0, err.regrasp_sigma_rot), tilt_z])
        t_raw, t_nom = se3.translation(raw), se3.translation(nominal)
        t_new = np.array([t_raw[0] + dx, t_nom[1] + dy, t_raw[2] + dz])
        return gtsam.Pose3(gtsam.Rot3.Expmap(omega_new).compose(nominal.rotation()), t_new)


def beam_geometry(cell_arm, mount, finger: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Beam origins and unit directions (N, 3) in the gripper frame G at finger joint values ``finger``."""
    P_T_L = cell_arm.gripper.fk_matrices(np.asarray(finger, dtype=float)[:, None], mount.link)
    G_T_S = cell_arm.G_T_P.matrix() @ P_T_L @ mount.L_T_S.matrix()
    d = G_T_S[:, :3, 2]
    return G_T_S[:, :3, 3].copy(), d / np.linalg.norm(d, axis=1, keepdims=True)


def tip_in_G(cell_arm, mount) -> np.ndarray:
    """Origin of the ToF module in G with the fingers closed (the final reading's position)."""
    o, _ = beam_geometry(cell_arm, mount, np.array([cell_arm.gripper.lower[0]]))
    return o[0]
