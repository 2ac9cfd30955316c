"""The four estimators of the cube's pose compared on the same trials.

Every method answers the same questions at every grasp event: where is the
cube in the world (``W_T_O``), where is each arm's base (``W_T_B``), and where
is the cube in the holding gripper (``H_T_O``, thesis frame).  The free
gripper's commands are computed from those answers.

* :class:`Baseline` — the pre-touch Rubik's cube thesis's baseline: every
  regrasp is assumed to land exactly at its grasp point; nominal calibration.
* :class:`PretouchReset` — the thesis's method (ch. 3.4): before each regrasp
  the edge found by the closing sweep gives z, the final reading gives x (both in
  the holding gripper's frame), and the in-hand estimate is reset to them.
* :class:`GraphTracker` — iSAM2 over the whole sequence (``graph_online``):
  kinematic factors for every joint reading, with each arm's base pose a
  calibration variable; grasp/slip factors while the cube is held; regrasp
  factors when a gripper closes on it; a proximity-range factor per scan with
  every beam that passes a validation gate at the predicted pose, under a
  robust kernel.  ``graph_batch`` smooths the same factors offline after the
  run (:func:`smooth`).  With ``graph.scan="info"`` it chooses when and where
  to scan from its own covariance (:meth:`GraphTracker.next_scan`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, G, X
from scipy.special import erfc
from scipy.stats import chi2

from manipgraph import se3
from manipgraph.estimators.estimate import Report
from manipgraph.factors.base import noise_model
from manipgraph.factors.proximity import proximity_range
from manipgraph.frontends.proximity_model import beam_ends
from manipgraph.graph import Step
from manipgraph.io.rig import GraspsSpec
from manipgraph.records import ProximityBeams
from manipgraph.scenarios import harness
from manipgraph.scenarios.rubiks.config import RubiksConfig
from manipgraph.scenarios.rubiks.control import calibration_pivot, cell_arm, sweep_beams, target_frame
from manipgraph.scenarios.rubiks.frames import G_T_H, HALF, cube_model, grasp_frame, spec_key
from manipgraph.scenarios.rubiks.fsm import Arm, Transfer, Turn, other
from manipgraph.scenarios.rubiks.sensing import Sweep, tof_sensor
from manipgraph.tracking import grasps
from manipgraph.tracking.grasps import ArmModel, GraspTracker, gate, kept

ARM_INDEX = {"left": 0, "right": 1}
EVENTS, PLANNED = "/grasp/events", "/grasp/planned"  # the recording's grasp-event and planned-grasp topics
_WORTH_A_SWEEP = 0.5  # info: a sweep is made only if predicted to leave at most this fraction of the risk
_NEAR_BEST = 1.25  # info: sweeps whose predicted risk is within this factor of the best count as equally good


def base_covariance(arm: Arm, config: RubiksConfig) -> np.ndarray:
    """Prior covariance of an arm's base pose (body frame): the calibration error is drawn about the
    workspace pivot C, ``W_T_B = W_T_B⁰ · B_T_C · Exp(ξ) · C_T_B``, so Σ_B = Ad(B_T_C) Σ_ξ Ad(B_T_C)ᵀ."""
    e = config.errors
    sig = np.maximum(np.array([e.calibration_sigma_rot] * 3 + [e.calibration_sigma] * 3), 1e-6)
    return se3.cov_body_to_world(calibration_pivot(arm), np.diag(sig ** 2))


class Tracker(Protocol):
    """What the closed-loop simulation asks of every method, at every grasp event ``event``.

    Answers: ``W_T_B(arm)`` (believed arm base), ``W_T_O()`` (cube in the world), ``H_T_O()`` (cube in the
    holding gripper's thesis frame) and ``next_scan(event, step)`` (the :func:`~.frames.spec_key` of the next
    ToF sweep to make before regrasp ``step``, None for no more; asked again after every sweep).  Events:
    ``start`` (picked up), ``at_home`` (holder's joint reading at its home pose), ``scan`` (each sweep asked
    for), ``grasped`` (a turn or a transfer completed), ``finish`` (end of run).
    ``step_ms`` holds the method's own update times.  For the recording (:mod:`.scene`): ``covariance()``
    (6×6 body-frame covariance of the cube pose, None where the method has none), ``report()`` (the estimator's
    report — χ² per factor family, solver counters, rejections — None where the method has no factors) and
    ``used_beams`` (which beams of the last sweep the method kept, None for all or when it did not scan);
    ``rejected_sweeps`` counts the sweeps the method took for a sensor fault and left out.
    """

    name: str
    step_ms: list[float]
    used_beams: np.ndarray | None
    rejected_sweeps: int

    def W_T_B(self, arm: Arm) -> gtsam.Pose3: ...
    def W_T_O(self) -> gtsam.Pose3: ...
    def H_T_O(self) -> gtsam.Pose3: ...
    def covariance(self) -> np.ndarray | None: ...
    def report(self) -> Report | None: ...
    def next_scan(self, event: int, step: Transfer | Turn) -> tuple | None: ...
    def start(self, holder: Arm, O_T_H_nominal: gtsam.Pose3) -> None: ...
    def at_home(self, event: int, q_holder: np.ndarray) -> None: ...
    def scan(self, event: int, sweep: Sweep) -> None: ...
    def grasped(self, event: int, step: Transfer | Turn, q_read: np.ndarray, O_T_H_nominal: gtsam.Pose3) -> None: ...
    def finish(self) -> None: ...


class Baseline:
    """Dead reckoning: the cube is where the last grasp was meant to put it (thesis baseline)."""

    name = "baseline"
    used_beams = None  # every beam of a sweep counts (the pre-touch reset reads them all)
    rejected_sweeps = 0  # nor is a sweep ever left out

    def __init__(self, config: RubiksConfig):
        self.config = config
        self.holder: Arm = "left"
        self.H_T_O_hat = gtsam.Pose3()
        self.W_T_G_holder = gtsam.Pose3()
        self.step_ms: list[float] = []

    def W_T_B(self, arm: Arm) -> gtsam.Pose3:
        return cell_arm(arm).W_T_B

    def start(self, holder: Arm, O_T_H_nominal: gtsam.Pose3) -> None:
        self.holder, self.H_T_O_hat = holder, O_T_H_nominal.inverse()

    def at_home(self, event: int, q_holder: np.ndarray) -> None:
        self.W_T_G_holder = self.W_T_B(self.holder).compose(cell_arm(self.holder).arm.fk(q_holder))

    def next_scan(self, event: int, step: Transfer | Turn) -> tuple | None:
        return None  # the thesis's baseline never scans

    def scan(self, event: int, sweep: Sweep) -> None:
        """Never asked for (:meth:`next_scan` is None); dead reckoning would ignore a sweep."""

    def W_T_O(self) -> gtsam.Pose3:
        return self.W_T_G_holder.compose(G_T_H).compose(self.H_T_O_hat)

    def H_T_O(self) -> gtsam.Pose3:
        return self.H_T_O_hat

    def covariance(self) -> None:
        """Dead reckoning and the reset claim no uncertainty."""
        return None

    def report(self) -> None:
        """Nor do they weigh any measurement."""
        return None

    def grasped(self, event: int, step: Transfer | Turn, q_read: np.ndarray, O_T_H_nominal: gtsam.Pose3) -> None:
        if isinstance(step, Transfer):
            self.holder, self.H_T_O_hat = step.taker, O_T_H_nominal.inverse()

    def finish(self) -> None:
        """Nothing is pending: every event was applied when it happened."""


@dataclass(frozen=True)
class EdgeScan:
    """What the thesis's scan found, in the holding gripper's frame H (None where nothing was found)."""

    z_edge: float | None
    x_face: float | None


def detect_edge(beams: ProximityBeams, H_T_S: gtsam.Pose3, threshold: float) -> EdgeScan:
    """Thesis ch. 3.4, steps 3–4: the first reading that differs from the first one by more than
    ``threshold`` marks the cube edge (its hit point's z in H); the final reading gives the face's x."""
    hits_H = se3.transform_points(H_T_S, beam_ends(beams))
    changed = np.flatnonzero(np.abs(beams.range - beams.range[0]) > threshold)
    z_edge = float(hits_H[changed[0], 2]) if changed.size and beams.returned[changed[0]] else None
    x_face = float(hits_H[-1, 0]) if beams.returned[-1] else None
    return EdgeScan(z_edge, x_face)


class PretouchReset(Baseline):
    """Scan before every regrasp and reset the in-hand x and z to what this one scan says (thesis ch. 3.4).

    The sweep comes from the +z_H side of the cube (see :func:`.frames.O_T_G_scan`), so the edge it
    finds is the +z_H edge: ``z = z_edge − a/2``; the final beam hits the +x_H face: ``x = x_face − a/2``.
    """

    name = "pretouch_reset"

    def __init__(self, config: RubiksConfig):
        super().__init__(config)
        self._scanned: set[int] = set()

    def next_scan(self, event: int, step: Transfer | Turn) -> tuple | None:
        return _once(self._scanned, event)  # the thesis scans once before every regrasp

    def scan(self, event: int, sweep: Sweep) -> None:
        W_T_S = self.W_T_B(sweep.arm).compose(cell_arm(sweep.arm).arm.fk(sweep.q_arm_read))
        H_T_S = self.W_T_G_holder.compose(G_T_H).between(W_T_S)
        found = detect_edge(sweep.beams, H_T_S, self.config.scan.edge_threshold)
        t = se3.translation(self.H_T_O_hat).copy()
        if found.x_face is not None:
            t[0] = found.x_face - HALF
        if found.z_edge is not None:
            t[2] = found.z_edge - HALF
        self.H_T_O_hat = gtsam.Pose3(self.H_T_O_hat.rotation(), t)


class GraphTracker:
    """iSAM2 over the whole regrasp sequence (``graph_online``): the shared
    :class:`~manipgraph.tracking.grasps.GraspTracker` with the cell's arms, answering in the thesis frame H;
    :func:`smooth` gives ``graph_batch``."""

    name = "graph_online"

    def __init__(self, config: RubiksConfig):
        self.config = config
        arms = {arm: ArmModel(cell_arm(arm).arm, cell_arm(arm).W_T_B, base_covariance(arm, config),
                              config.errors.encoder_sigma) for arm in ARM_INDEX}
        self.core = GraspTracker(cube_model(), arms, grasp_spec(config), config.estimator)
        self.event_keys: dict[int, tuple[int, int]] = {}  # event → (X key, holder G key)
        self._scanned: set[int] = set()  # events scanned ("every_regrasp")
        self._scans: dict[int, int] = {}  # event → sweeps made ("info")
        self._risk_before: dict[int, float] = {}  # event → predicted miss risk before its last sweep ("info")
        self.rejected_sweeps = 0  # sweeps taken for a sensor fault and left out ("info")

    @property
    def tracker(self):
        return self.core.tracker

    @property
    def steps(self) -> list[Step]:
        return self.core.steps

    @property
    def step_ms(self) -> list[float]:
        return self.core.step_ms

    @property
    def used_beams(self) -> np.ndarray | None:
        return self.core.used_beams

    # ---------------------------------------------------------------- answers
    def W_T_B(self, arm: Arm) -> gtsam.Pose3:
        return self.core.base[arm]

    def W_T_O(self) -> gtsam.Pose3:
        return self.core.W_T_O()

    def H_T_O(self) -> gtsam.Pose3:
        return self.core.value(self.core.g_holder).compose(G_T_H).between(self.core.W_T_O())

    def covariance(self) -> np.ndarray | None:
        return self.core.covariance()

    def report(self) -> Report | None:
        return self.core.report()

    def next_scan(self, event: int, step: Transfer | Turn) -> tuple | None:
        """``graph.scan="every_regrasp"``: one sweep across the +z_H edge before every regrasp (the thesis).

        ``"info"``: the risk that the grasp of ``step`` misses — the estimate's error of the cube relative to
        the free arm's base, carried to that grasp's x and z (:func:`offset_map`), plus the execution error
        (:func:`grasp_miss_risk`) — is read from the current joint marginal.  While it exceeds
        ``graph.scan_risk`` (and fewer than ``graph.max_scans`` sweeps were made), the tracker makes the
        sweep of ``graph.scan_shifts`` whose prediction (:meth:`_after_scan`) leaves the smallest risk (of
        those within ``_NEAR_BEST`` of it, the one nearest the thesis's centred sweep).  A sweep is not made
        when it is predicted not to halve the risk, nor after a sweep of the same event that did not halve
        it: what is left is an error the sweep cannot see (the base along the holder's pinch axis, which is
        the turning grasp's z)."""
        gc = self.config.graph
        if gc.scan == "every_regrasp":
            return _once(self._scanned, event)
        if self._scans.get(event, 0) >= gc.max_scans:
            return None
        core = self.core
        core.flush()
        free = other(core.holder)
        b = B(ARM_INDEX[free])
        L = offset_map(core.W_T_O(), core.value(b), grasp_frame(step, core.holder))
        S = core.joint_covariance([core.x, b])
        risk = grasp_miss_risk(L @ S @ L.T, self.config)
        before = self._risk_before.get(event)
        if risk <= gc.scan_risk or (before is not None and risk > _WORTH_A_SWEEP * before):
            return None  # safe enough, or the last sweep did not help and another would not either
        after = {shift: grasp_miss_risk(L @ self._after_scan(free, shift, S) @ L.T, self.config)
                 for shift in gc.scan_shifts}
        best = min(after.values())
        if best > _WORTH_A_SWEEP * risk:
            return None
        self._scans[event] = self._scans.get(event, 0) + 1
        self._risk_before[event] = risk
        return spec_key(None, min((abs(v), v) for v, r in after.items() if r <= _NEAR_BEST * best)[1])

    # ---------------------------------------------------------------- events
    def start(self, holder: Arm, O_T_H_nominal: gtsam.Pose3) -> None:
        self.core.start(holder, G_T_H.compose(O_T_H_nominal.inverse()))

    def at_home(self, event: int, q_holder: np.ndarray) -> None:
        self.event_keys[event] = self.core.at_home(q_holder)

    def scan(self, event: int, sweep: Sweep) -> None:
        """``"info"``: a sweep that fails the post-fit test (:meth:`sweep_fit`) is taken for a sensor fault: only
        the scanning arm's joint reading enters the graph, the risk it was to reduce is still there, and
        :meth:`next_scan` asks for another sweep (within ``graph.max_scans``)."""
        if self.config.graph.scan == "info":
            cost, bound = self.sweep_fit(sweep)
            if cost > bound:
                self.rejected_sweeps += 1
                self._risk_before.pop(event, None)
                self.core.scan(sweep.arm, sweep.q_arm_read, None)
                self.core.used_beams = np.zeros(len(sweep.beams.range), dtype=bool)
                return
        self.core.scan(sweep.arm, sweep.q_arm_read, sweep.beams)

    def grasped(self, event: int, step: Transfer | Turn, q_read: np.ndarray, O_T_H_nominal: gtsam.Pose3) -> None:
        if isinstance(step, Turn):
            self.core.turn()
        else:
            self.core.transfer(step.taker, q_read, G_T_H.compose(O_T_H_nominal.inverse()))

    def finish(self) -> None:
        self.core.finish()

    # ---------------------------------------------------------------- internals
    def _after_scan(self, free: Arm, shift: float, S_XB: np.ndarray) -> np.ndarray:
        """Predicted joint covariance of (cube, free arm's base) after the sweep moved by ``shift`` along z_H.

        Statistical linearisation (the cubature rule of Arasaratnam & Haykin, "Cubature Kalman filters",
        IEEE TAC 2009) of the sweep's readings (:meth:`_predicted_sweep`): their covariance with the state gives
        the Kalman update.  A linearisation at the estimate alone would see only the range to the face: whether
        a beam finds the edge is a step in its reading, with zero derivative almost everywhere, and it is what
        a sweep learns about z.  The scanning pose's kinematic noise (~0.1 mm at the tool) is left out."""
        sc = self.config.scan
        O_T_G = target_frame(spec_key(None, shift), self.core.holder, free, sc.mount, sc.standoff)
        B_hat = self.core.value(B(ARM_INDEX[free]))
        B_T_G = B_hat.between(self.core.W_T_O().compose(O_T_G))
        points, z, P_zz = self._predicted_sweep(free, B_T_G, *sweep_beams(free, sc.mount, sc.readings), S_XB)
        P_xz = points.T @ (z - z.mean(axis=0)) / len(points)
        return S_XB - P_xz @ np.linalg.solve(P_zz, P_xz.T)

    def _predicted_sweep(self, free: Arm, B_T_G: gtsam.Pose3, o_G: np.ndarray, d_G: np.ndarray, S_XB: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The noise-free readings of beams ``o_G``, ``d_G`` (in the free gripper's frame G, at ``B_T_G`` in its
        believed base) at the 2n cubature points of the joint marginal ``S_XB`` of (cube, free arm's base):
        returns the points (2n, 12), their readings (2n, beams) and the readings' covariance with the ToF
        noise added.  Each point places the cube at ``Ô·Exp(ξ_O)`` and the base at ``B̂·Exp(ξ_B)``; the gripper
        goes where the command under the *believed* base puts it."""
        err = self.config.errors
        X_hat, B_hat = self.core.W_T_O(), self.core.value(B(ARM_INDEX[free]))
        n = S_XB.shape[0]
        points = np.sqrt(n) * np.linalg.cholesky(S_XB)  # columns: the cubature directions
        points = np.hstack([points, -points]).T  # (2n, 12), equal weights
        origins, directions = [], []
        for xi in points:
            O_T_G_i = X_hat.compose(gtsam.Pose3.Expmap(xi[:6])).between(
                B_hat.compose(gtsam.Pose3.Expmap(xi[6:])).compose(B_T_G))
            origins.append(se3.transform_points(O_T_G_i, o_G))
            d_O = d_G @ O_T_G_i.rotation().matrix().T
            directions.append(d_O / np.linalg.norm(d_O, axis=1, keepdims=True))  # estimates' rotations drift ~1e-6
        sweep = tof_sensor(err).expected(harness.raycaster(cube_model()), gtsam.Pose3(), np.concatenate(origins),
                                         np.concatenate(directions), colour="black")
        z = sweep.range.reshape(len(points), -1)
        dz = z - z.mean(axis=0)
        return points, z, dz.T @ dz / len(points) + err.tof_sigma ** 2 * np.eye(z.shape[1])

    def sweep_fit(self, sweep: Sweep) -> tuple[float, float]:
        """χ² of the sweep's own rows after fitting it alone under the current estimate, and the bound it is
        tested against: a post-fit residual test (as receiver integrity monitoring tests a fix against its own
        residuals).  The sweep's beams that pass the gate (:func:`~manipgraph.tracking.grasps.gate`) are fitted
        by LM together with a prior on the scanning gripper's pose relative to the cube, ``G_T_O``, at its
        estimate with the covariance of the joint marginal of (cube, scanning arm's base) carried to it; the
        χ² of the hit rows and of the free-space hinges at that fit is returned with the χ² quantile
        ``1 − graph.fault_alpha`` for one degree of freedom per hit.  A fault-free sweep is explained by a
        pose the prior allows; a missed edge (readings over the face that returned nothing) or a spurious
        return on the face is not, whichever way the cube moves (``tests/scenarios/rubiks/test_info_scan.py``)."""
        core = self.core
        core.flush()
        b = B(ARM_INDEX[sweep.arm])
        X_hat, B_hat = core.W_T_O(), core.value(b)
        J = np.hstack([np.eye(6), -X_hat.between(B_hat).AdjointMap()])  # [ξ_O; ξ_B] → body error of G_T_O
        S_rel = J @ core.joint_covariance([core.x, b]) @ J.T
        G_T_O = B_hat.compose(cell_arm(sweep.arm).arm.fk(sweep.q_arm_read)).between(X_hat)
        spec = grasp_spec(self.config)
        beams = kept(sweep.beams, gate(sweep.beams, G_T_O, cube_model(), spec))
        if beams is None:
            return float("inf"), 0.0
        fit = proximity_range(G(0), X(0), beams, cube_model(), mount=gtsam.Pose3(), free_samples=spec.free_samples,
                              robust=spec.robust, robust_k=spec.robust_k)
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPose3(G(0), gtsam.Pose3(), noise_model(sigmas=[grasps.TIGHT] * 6)))
        graph.add(gtsam.PriorFactorPose3(X(0), G_T_O, noise_model(covariance=S_rel)))
        graph.add(fit.factor)
        values = gtsam.Values()
        values.insert(G(0), gtsam.Pose3())
        values.insert(X(0), G_T_O)
        values = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams()).optimize()
        r = np.asarray(fit.factor.unwhitenedError(values)) / beams.sigma
        moved = gtsam.Pose3.Logmap(G_T_O.between(values.atPose3(X(0))))
        cost = float(r @ r + moved @ np.linalg.solve(S_rel, moved))
        return cost, float(chi2.ppf(1.0 - self.config.graph.fault_alpha, max(int(beams.returned.sum()), 1)))


def _once(done: set[int], event: int) -> tuple | None:
    """The thesis's scan (across the +z_H edge) the first time ``event`` asks, None after."""
    if event in done:
        return None
    done.add(event)
    return spec_key(None)


def offset_map(W_T_O_hat: gtsam.Pose3, W_T_B_hat: gtsam.Pose3, O_T_H_next: gtsam.Pose3) -> np.ndarray:
    """2×12 map from the errors ``[ξ_O; ξ_B]`` (body frame, GTSAM's [ω; v]) of the cube and of the free arm's
    base estimates to the x, z offset of the next grasp (:func:`.frames.xz_offset`).

    The free gripper is commanded to ``Ô·O_T_H`` under the believed base ``B̂`` and lands at ``B·B̂⁻¹·Ô·O_T_H``;
    with ``O = Ô·Exp(ξ_O)`` and ``B = B̂·Exp(ξ_B)`` the cube sits in that grasp at
    ``H⁻¹·Exp(ξ_O − Ad(Ô⁻¹B̂)·ξ_B)``, whose translation moves by the linear part ``v`` in H's axes."""
    J = np.hstack([np.eye(6), -W_T_O_hat.between(W_T_B_hat).AdjointMap()])[3:]
    return (O_T_H_next.rotation().matrix().T @ J)[[0, 2]]


def grasp_miss_risk(offset_cov: np.ndarray, config: RubiksConfig) -> float:
    """Probability (union bound over x and z) that a grasp misses by more than ``config.tolerance`` when its
    offset is the estimate's error (covariance ``offset_cov``, 2×2) plus the execution error
    (``errors.regrasp_sigma`` per axis)."""
    sigma = np.sqrt(np.diag(offset_cov) + config.errors.regrasp_sigma ** 2)
    return float(np.sum(erfc(config.tolerance / (np.sqrt(2.0) * sigma))))


def grasp_spec(config: RubiksConfig) -> GraspsSpec:
    """The scenario's error model and graph settings as the grasp tracker's parameters (a rig's ``grasps``);
    the thesis frame's x, z are the gripper frame's z, x, and every σ pair below is symmetric in them."""
    e, g = config.errors, config.graph
    return GraspsSpec(events=EVENTS, planned=PLANNED, pickup_sigma=e.pickup_sigma, turn_slip_sigma=e.turn_slip_sigma,
                      regrasp_sigma=e.regrasp_sigma, regrasp_sigma_rot=e.regrasp_sigma_rot,
                      centring_sigma=2e-3 + 2 * e.calibration_sigma, pinch_sigma=e.pinch_sigma, gate=g.gate,
                      free_samples=g.free_samples, robust=g.robust, robust_k=g.robust_k)


def gate_beams(beams: ProximityBeams, S_T_O: gtsam.Pose3, config: RubiksConfig) -> ProximityBeams | None:
    """The beams that pass the grasp tracker's gate at ``S_T_O`` (None if none does)."""
    return kept(beams, gate(beams, S_T_O, cube_model(), grasp_spec(config)))


def smooth(online: GraphTracker):
    """``graph_batch``: every factor of the online run, optimised jointly after the run (``estimator.smoother``)."""
    return online.core.smooth()
