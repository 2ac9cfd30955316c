"""The ground truth of one Rubik's-cube trial: true arm bases, who holds the cube, the true in-hand pose.

Frames and grasp geometry are in :mod:`.frames`, the cell's kinematics in :mod:`.control`,
what the sensors read in :mod:`.sensing`.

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

import gtsam
import numpy as np

from manipgraph import se3
from manipgraph.scenarios import harness
from manipgraph.scenarios.rubiks.config import RubiksConfig
from manipgraph.scenarios.rubiks.control import calibration_pivot, cell, cell_arm, holding_q, scan_mount
from manipgraph.scenarios.rubiks.frames import G_T_H, O_T_H_hold, xz_offset
from manipgraph.scenarios.rubiks.fsm import Arm

# Purposes of the per-event random streams ``trial.rng(event, PURPOSE)`` (every draw of a trial is reproducible
# from its seed, and every method sees the same draws for the same event).  The ids are part of the results:
# never renumber.
CALIBRATION, PICKUP, HOLDER_READING, SCAN_TOF, GRASP_READING, GRASP_EXEC, TURN_SLIP = 0, 1, 2, 4, 5, 6, 7


@dataclass(frozen=True)
class GraspOutcome:
    offset: np.ndarray  # actual (x, z) offset in the grasping gripper's H frame, metres
    ok: bool
    H_T_O: gtsam.Pose3  # in-hand pose of the grasping gripper after the pinch


class World:
    """Ground truth of one trial: true arm bases, which gripper holds, the true in-hand pose."""

    def __init__(self, config: RubiksConfig, trial: harness.Trial):
        self.config = config
        self.err = config.errors
        self.cell = cell()
        rng = trial.rng(0, CALIBRATION)
        self.W_T_B = {arm: self._perturbed_base(arm, rng) for arm in ("left", "right")}
        scan_mount(self.cell.left, config.scan.mount)
        self.holder: Arm = "left"
        self.H_T_O = gtsam.Pose3()
        self._home: dict[Arm, gtsam.Pose3] = {}
        self._last_fk: tuple = (None, None)  # (arm, joint bytes) → W_T_G of the last W_T_G call

    # ---------------------------------------------------------------- kinematics
    def arm(self, name: Arm):
        return cell_arm(name)

    def W_T_G(self, arm: Arm, q: np.ndarray) -> gtsam.Pose3:
        """True gripper pose of ``arm`` at joint values ``q`` (true base).  The last one is kept: a sweep and the
        recording of its grasp event ask for the same pose, and forward kinematics costs a millisecond."""
        key = (arm, np.asarray(q, dtype=float).tobytes())
        if self._last_fk[0] != key:
            self._last_fk = (key, self.W_T_B[arm].compose(self.arm(arm).arm.fk(q)))
        return self._last_fk[1]

    def W_T_G_home(self, arm: Arm) -> gtsam.Pose3:
        """True pose of ``arm``'s gripper at its holding home (fixed for the trial: computed once per arm)."""
        if arm not in self._home:
            self._home[arm] = self.W_T_G(arm, holding_q(arm))
        return self._home[arm]

    def W_T_O(self) -> gtsam.Pose3:
        """True cube pose: held by ``holder`` at its home pose."""
        return self.W_T_G_home(self.holder).compose(G_T_H).compose(self.H_T_O)

    # ---------------------------------------------------------------- events
    def pickup(self, holder: Arm, grasp_point: int, rng: np.random.Generator) -> None:
        nominal = O_T_H_hold(holder, grasp_point).inverse()
        dx, dz = rng.normal(0.0, self.err.pickup_sigma, 2)
        self.holder = holder
        self.H_T_O = gtsam.Pose3(nominal.rotation(), se3.translation(nominal) + np.array([dx, 0.0, dz]))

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
