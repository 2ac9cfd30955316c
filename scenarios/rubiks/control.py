"""The two-arm cell of the Rubik's-cube scenario: kinematics, sensor placement and joint commands.

What the arms can do, independent of any estimate: the holding home pose,
the frame about which each base's calibration error is drawn, the nominal
joint values for every target (inverse kinematics with seeded restarts),
the command that puts a gripper at a target under a *believed* base pose, and
where the fingertip ToF module's beams start and point.
"""

from __future__ import annotations

from functools import lru_cache

import gtsam
import numpy as np

from manipgraph.errors import ConfigError, ModelError
from manipgraph.scenarios.rubiks.frames import G_T_H, H_T_G, O_T_G_scan, O_T_H_hold, O_T_H_turn
from manipgraph.scenarios.rubiks.fsm import Arm

_IK_RESTARTS = 40
HOLD_ROLL = np.pi / 2  # rad: the holding home's roll about the approach axis relative to the cell's home


@lru_cache(maxsize=1)
def cell():
    """The two-arm cell (built once per process: its home poses come from inverse kinematics)."""
    from manipgraph.robots.cell import rubiks_cell

    return rubiks_cell()


def cell_arm(arm: Arm):
    return cell().left if arm == "left" else cell().right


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


def target_frame(key: tuple, holder: Arm, free: Arm, mount: str, standoff: float) -> gtsam.Pose3:
    """``O_T_G`` the free gripper aims for, for a :func:`spec_key` ``key``."""
    if key[0] == "scan":
        return O_T_G_scan(holder, scan_tip(free, mount), standoff, key[1])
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
    restarts = np.random.default_rng(0).uniform(ca.arm.lower, ca.arm.upper, (_IK_RESTARTS, ca.arm.n_joints))
    starts = [ca.q_home, *restarts]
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


def scan_mount(ca, name: str):
    mounts = {m.name: m for m in ca.sensors}
    if name not in mounts:
        raise ConfigError(f"scan.mount: unknown ToF module {name!r}; choose one of {sorted(mounts)}")
    return mounts[name]


def beam_geometry(cell_arm, mount, finger: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Beam origins and unit directions (N, 3) in the gripper frame G at finger joint values ``finger``."""
    P_T_L = cell_arm.gripper.fk_matrices(np.asarray(finger, dtype=float)[:, None], mount.link)
    G_T_S = cell_arm.G_T_P.matrix() @ P_T_L @ mount.L_T_S.matrix()
    d = G_T_S[:, :3, 2]
    return G_T_S[:, :3, 3].copy(), d / np.linalg.norm(d, axis=1, keepdims=True)


def sweep_fingers(arm: Arm, readings: int) -> np.ndarray:
    """Finger joint values of the closing sweep's ``readings`` (open → closed)."""
    ca = cell_arm(arm)
    return np.linspace(ca.gripper.upper[0], ca.gripper.lower[0], readings)


@lru_cache(maxsize=8)
def sweep_beams(arm: Arm, mount: str, readings: int) -> tuple[np.ndarray, np.ndarray]:
    """Beam origins and directions in G of ``arm``'s nominal closing sweep (read-only; the fingers' forward
    kinematics are computed once)."""
    ca = cell_arm(arm)
    o, d = beam_geometry(ca, scan_mount(ca, mount), sweep_fingers(arm, readings))
    o.flags.writeable = d.flags.writeable = False
    return o, d


@lru_cache(maxsize=4)
def scan_tip(arm: Arm, mount: str) -> np.ndarray:
    """:func:`tip_in_G` of ``arm``'s ToF module ``mount`` (read-only, computed once)."""
    ca = cell_arm(arm)
    tip = tip_in_G(ca, scan_mount(ca, mount))
    tip.flags.writeable = False
    return tip


def tip_in_G(cell_arm, mount) -> np.ndarray:
    """Origin of the ToF module in G with the fingers closed (the final reading's position)."""
    o, _ = beam_geometry(cell_arm, mount, np.array([cell_arm.gripper.lower[0]]))
    return o[0]
