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

import time
from dataclasses import dataclass
from typing import Protocol

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, G, X
from scipy.special import erfc

from manipgraph import se3
from manipgraph.factors.base import Factor, noise_model
from manipgraph.factors.kinematic import kinematic_base_factor, kinematic_noise
from manipgraph.factors.motion import grasp_slip, regrasp
from manipgraph.factors.proximity import free_space_samples, proximity_range
from manipgraph.frontends.proximity_model import beam_ends
from manipgraph.graph import Graph, Step
from manipgraph.records import ProximityBeams
from manipgraph.scenarios import harness
from manipgraph.scenarios.rubiks.config import RubiksConfig
from manipgraph.scenarios.rubiks.control import calibration_pivot, cell_arm, holding_q, sweep_beams, target_frame
from manipgraph.scenarios.rubiks.frames import G_T_H, HALF, cube_model, grasp_frame, spec_key
from manipgraph.scenarios.rubiks.fsm import Arm, Transfer, Turn, other
from manipgraph.scenarios.rubiks.sensing import Sweep, tof_sensor

ARM_INDEX = {"left": 0, "right": 1}
_TIGHT = 1e-4  # m / rad: what stays put while a gripper carries the cube home
_CLEARANCE_SAMPLES = 25  # points per beam when checking how close a no-return beam passes the cube
_LOOSE, _LOOSE_ROT = 0.1, 1.0  # m, rad: directions a factor leaves to the others
_WORTH_A_SWEEP = 0.5  # info: a sweep is made only if predicted to leave at most this fraction of the risk
_NEAR_BEST = 1.25  # info: sweeps whose predicted risk is within this factor of the best count as equally good


def incremental_tracker(config: RubiksConfig):
    """The iSAM2 tracker of ``graph_online``, relinearising as ``config.graph`` says (full check: a trial is short)."""
    from manipgraph.estimators.incremental import IncrementalTracker

    return IncrementalTracker(relinearize_threshold=config.graph.relinearize_threshold,
                              relinearize_skip=config.graph.relinearize_skip, partial_relinearization_check=False)


def base_covariance(arm: Arm, config: RubiksConfig) -> np.ndarray:
    """Prior covariance of an arm's base pose (body frame): the calibration error is drawn about the
    workspace pivot C, ``W_T_B = W_T_B⁰ · B_T_C · Exp(ξ) · C_T_B``, so Σ_B = Ad(B_T_C) Σ_ξ Ad(B_T_C)ᵀ."""
    e = config.errors
    sig = np.maximum(np.array([e.calibration_sigma_rot] * 3 + [e.calibration_sigma] * 3), 1e-6)
    return se3.cov_body_to_world(calibration_pivot(arm), np.diag(sig ** 2))


def in_hand_covariance(G_T_O: gtsam.Pose3, sigmas_H: np.ndarray) -> np.ndarray:
    """6×6 covariance in the object frame O of an in-hand disturbance given per axis of the thesis frame H."""
    return se3.cov_body_to_world(G_T_O.inverse().compose(G_T_H), np.diag(np.asarray(sigmas_H, dtype=float) ** 2))


class Tracker(Protocol):
    """What the closed-loop simulation asks of every method, at every grasp event ``event``.

    Answers: ``W_T_B(arm)`` (believed arm base), ``W_T_O()`` (cube in the world), ``H_T_O()`` (cube in the
    holding gripper's thesis frame) and ``next_scan(event, step)`` (the :func:`~.frames.spec_key` of the next
    ToF sweep to make before regrasp ``step``, None for no more; asked again after every sweep).  Events:
    ``start`` (picked up), ``at_home`` (holder's joint reading at its home pose), ``scan`` (each sweep asked
    for), ``grasped`` (a turn or a transfer completed), ``finish`` (end of run).
    ``step_ms`` holds the method's own update times.  For the recording (:mod:`.scene`): ``covariance()``
    (6×6 body-frame covariance of the cube pose, None where the method has none) and ``used_beams`` (which
    beams of the last sweep the method kept, None for all or when it did not scan).
    """

    name: str
    step_ms: list[float]
    used_beams: np.ndarray | None

    def W_T_B(self, arm: Arm) -> gtsam.Pose3: ...
    def W_T_O(self) -> gtsam.Pose3: ...
    def H_T_O(self) -> gtsam.Pose3: ...
    def covariance(self) -> np.ndarray | None: ...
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
    """iSAM2 over the whole regrasp sequence (``graph_online``); :func:`smooth` gives ``graph_batch``."""

    name = "graph_online"

    def __init__(self, config: RubiksConfig):
        self.config = config
        self.tracker = incremental_tracker(config)
        self.steps: list[Step] = []
        self.event_keys: dict[int, tuple[int, int]] = {}  # event → (X key, holder G key)
        self.step_ms: list[float] = []
        self._n_x = self._n_g = 0
        self._factors: list = []
        self._values: dict[int, object] = {}
        self._link = None  # how the next cube variable follows from the last grasp
        self._est = None
        self._base = {arm: cell_arm(arm).W_T_B for arm in ARM_INDEX}
        self._sigma_q = np.full(cell_arm("left").arm.n_joints, max(config.errors.encoder_sigma, 1e-7))
        self._home_noise = {arm: kinematic_noise(cell_arm(arm).arm, holding_q(arm), self._sigma_q)[1]
                            for arm in ARM_INDEX}
        for arm, i in ARM_INDEX.items():
            self._values[B(i)] = self._base[arm]
            self._factors.append(gtsam.PriorFactorPose3(B(i), self._base[arm],
                                                        noise_model(covariance=base_covariance(arm, config))))
        self.holder: Arm = "left"
        self._G_T_O_pred = gtsam.Pose3()
        self._x = self._g_holder = 0
        self.used_beams: np.ndarray | None = None
        self._scanned: set[int] = set()  # events scanned ("every_regrasp")
        self._scans: dict[int, int] = {}  # event → sweeps made ("info")
        self._risk_before: dict[int, float] = {}  # event → predicted miss risk before its last sweep ("info")

    # ---------------------------------------------------------------- answers
    def W_T_B(self, arm: Arm) -> gtsam.Pose3:
        return self._base[arm]

    def W_T_O(self) -> gtsam.Pose3:
        return self._value(self._x)

    def H_T_O(self) -> gtsam.Pose3:
        return self._value(self._g_holder).compose(G_T_H).between(self._value(self._x))

    def covariance(self) -> np.ndarray | None:
        """iSAM2's marginal covariance of the current cube pose (None before its first update)."""
        return self._est.covariance(self._x) if self._est is not None and self._x in self._est else None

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
        if self._factors:
            self._update()
        free = other(self.holder)
        b = B(ARM_INDEX[free])
        L = offset_map(self._value(self._x), self._value(b), grasp_frame(step, self.holder))
        S = self._est.joint_covariance([self._x, b])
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
        self.holder = holder
        self._G_T_O_pred = G_T_H.compose(O_T_H_nominal.inverse())
        e = self.config.errors
        sig = [_TIGHT, _TIGHT, _TIGHT, max(e.pickup_sigma, _TIGHT), _TIGHT, max(e.pickup_sigma, _TIGHT)]
        self._link = ("pickup", in_hand_covariance(self._G_T_O_pred, sig))

    def at_home(self, event: int, q_holder: np.ndarray) -> None:
        ca = cell_arm(self.holder)
        g = self._new_g()
        B_T_G = ca.arm.fk(q_holder)
        self._kinematic(self.holder, g, B_T_G, self._home_noise[self.holder])
        x = self._new_x(self._base[self.holder].compose(B_T_G).compose(self._G_T_O_pred))
        kind, *rest = self._link
        if kind == "pickup":
            self._factors.append(gtsam.BetweenFactorPose3(g, x, self._G_T_O_pred, noise_model(covariance=rest[0])))
        elif kind == "slip":
            x_prev, g_prev, cov = rest
            self._factors.append(grasp_slip(x_prev, x, g_prev, g, covariance=cov))
        else:  # carried home by the gripper that took it
            x_prev, g_prev = rest
            self._factors.append(grasp_slip(x_prev, x, g_prev, g, sigmas=[_TIGHT] * 6))
        self._x, self._g_holder = x, g
        self.event_keys[event] = (x, g)

    def scan(self, event: int, sweep: Sweep) -> None:
        ca = cell_arm(sweep.arm)
        g = self._new_g()
        B_T_G, noise = kinematic_noise(ca.arm, sweep.q_arm_read, self._sigma_q)
        self._kinematic(sweep.arm, g, B_T_G, noise)
        W_T_S = self._base[sweep.arm].compose(B_T_G)
        self.used_beams = gate(sweep.beams, W_T_S.between(self._value(self._x)), self.config)
        beams = _kept(sweep.beams, self.used_beams)
        if beams is not None:
            self._factors.append(self._proximity(g, beams))
        self._update()

    def grasped(self, event: int, step: Transfer | Turn, q_read: np.ndarray, O_T_H_nominal: gtsam.Pose3) -> None:
        e = self.config.errors
        if isinstance(step, Turn):
            G_T_O = self._value(self._g_holder).between(self._value(self._x))
            sig = [_TIGHT, _TIGHT, _TIGHT, max(e.turn_slip_sigma, _TIGHT), _TIGHT, max(e.turn_slip_sigma, _TIGHT)]
            self._link = ("slip", self._x, self._g_holder, in_hand_covariance(G_T_O, sig))
            self._G_T_O_pred = G_T_O
            return
        ca = cell_arm(step.taker)
        g = self._new_g()
        B_T_G, noise = kinematic_noise(ca.arm, q_read, self._sigma_q)
        self._kinematic(step.taker, g, B_T_G, noise)
        W_T_G = self._base[step.taker].compose(B_T_G)
        G_T_O_nominal = G_T_H.compose(O_T_H_nominal.inverse())
        # The pinch moves the cube in the world: x, z by the execution error, y and the tilt by what it centres.
        centring = 2e-3 + 2 * e.calibration_sigma
        sig = [0.01, max(e.regrasp_sigma_rot, _TIGHT), 0.01, max(e.regrasp_sigma, _TIGHT), centring,
               max(e.regrasp_sigma, _TIGHT)]
        x_new = self._new_x(self._value(self._x))
        self._factors.append(regrasp(self._x, x_new, covariance=_in_gripper(sig), G_T_O=G_T_O_nominal))
        # The pinch: centred between the fingers and square to the pads; x, z and the roll about y are free.
        pinch = [max(e.pinch_sigma, _TIGHT), _LOOSE_ROT, max(e.pinch_sigma, _TIGHT), _LOOSE, max(e.pinch_sigma, _TIGHT),
                 _LOOSE]
        pinch_noise = noise_model(covariance=in_hand_covariance(G_T_O_nominal, pinch))
        self._factors.append(Factor("pinch", gtsam.BetweenFactorPose3(g, x_new, G_T_O_nominal, pinch_noise)))
        self.holder = step.taker
        self._link = ("carry", x_new, g)
        self._G_T_O_pred = W_T_G.between(self._values[x_new])

    def finish(self) -> None:
        """Hand the factors of the last grasp to the tracker (so the batch smoother sees everything)."""
        if self._factors:
            self._update()

    # ---------------------------------------------------------------- internals
    def _after_scan(self, free: Arm, shift: float, S_XB: np.ndarray) -> np.ndarray:
        """Predicted joint covariance of (cube, free arm's base) after the sweep moved by ``shift`` along z_H.

        Statistical linearisation (the cubature rule of Arasaratnam & Haykin, "Cubature Kalman filters",
        IEEE TAC 2009): the 2n cubature points of the current joint marginal ``S_XB`` each place the cube and
        the base; the free gripper goes where the command under the *believed* base puts it; the noise-free
        sweep of each point is cast (:meth:`~manipgraph.sim.tof.TofSensor.expected`), and the readings'
        covariance with the state gives the Kalman update.  A linearisation at the estimate alone would see
        only the range to the face: whether a beam finds the edge is a step in the reading, with zero
        derivative almost everywhere, and it is what a sweep learns about z.  The scanning pose's kinematic
        noise (~0.1 mm at the tool) is left out."""
        sc, err = self.config.scan, self.config.errors
        O_T_G = target_frame(spec_key(None, shift), self.holder, free, sc.mount, sc.standoff)
        o_G, d_G = sweep_beams(free, sc.mount, sc.readings)
        X_hat, B_hat = self._value(self._x), self._value(B(ARM_INDEX[free]))
        B_T_G = B_hat.between(X_hat.compose(O_T_G))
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
        P_zz = dz.T @ dz / len(points) + err.tof_sigma ** 2 * np.eye(z.shape[1])
        P_xz = points.T @ dz / len(points)
        return S_XB - P_xz @ np.linalg.solve(P_zz, P_xz.T)

    def _proximity(self, g: int, beams: ProximityBeams) -> Factor:
        """The sweep's proximity factor between scanning pose ``g`` and the current cube variable."""
        gc = self.config.graph
        return proximity_range(g, self._x, beams, cube_model(), mount=gtsam.Pose3(), free_samples=gc.free_samples,
                               robust=gc.robust, robust_k=gc.robust_k)

    def _kinematic(self, arm: Arm, g: int, B_T_G: gtsam.Pose3, noise) -> None:
        self._values[g] = self._base[arm].compose(B_T_G)
        self._factors.append(kinematic_base_factor(g, B(ARM_INDEX[arm]), B_T_G, noise))

    def _new_x(self, value: gtsam.Pose3) -> int:
        self._n_x += 1
        self._values[X(self._n_x)] = value
        return X(self._n_x)

    def _new_g(self) -> int:
        self._n_g += 1
        return G(self._n_g)

    def _value(self, key: int) -> gtsam.Pose3:
        return self._est.pose(key) if self._est is not None and key in self._est else self._values[key]

    def _update(self) -> None:
        step = Step(self._factors, self._values)
        t0 = time.perf_counter()
        self._est = self.tracker.update(step)
        self.step_ms.append(1e3 * (time.perf_counter() - t0))
        self.steps.append(step)
        self._factors, self._values = [], {}
        self._base = {arm: self._est.pose(B(i)) for arm, i in ARM_INDEX.items()}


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


def _in_gripper(sigmas_H) -> np.ndarray:
    """Diagonal in-hand disturbance given per H axis, as a covariance in the gripper frame G ([ω; v])."""
    return se3.cov_body_to_world(G_T_H, np.diag(np.asarray(sigmas_H, dtype=float) ** 2))


def gate_beams(beams: ProximityBeams, S_T_O: gtsam.Pose3, config: RubiksConfig) -> ProximityBeams | None:
    """The beams that pass :func:`gate` (None if none does)."""
    return _kept(beams, gate(beams, S_T_O, config))


def gate(beams: ProximityBeams, S_T_O: gtsam.Pose3, config: RubiksConfig) -> np.ndarray:
    """Which beams have a residual at the predicted pose ``S_T_O`` within ``graph.gate``:
    a returned beam's hit-point distance to the surface, and how deep any free-space sample lies inside;
    of the beams that returned nothing only those passing within the gate of the cube are kept."""
    gc = config.graph
    model = cube_model()
    O_T_S = S_T_O.inverse()
    n = len(beams.range)
    hit_S = beam_ends(beams)
    residual = np.where(beams.returned, np.abs(model.sdf(se3.transform_points(O_T_S, hit_S))), 0.0)
    if gc.free_samples:
        free_S = free_space_samples(beams, gc.free_samples, 3.0 * beams.sigma)
        depth = -model.sdf(se3.transform_points(O_T_S, free_S)).reshape(n, gc.free_samples)
        residual = np.maximum(residual, np.maximum(depth.max(axis=1), 0.0))
    keep = residual <= gc.gate
    # A beam that returned nothing and passes farther than the gate from the predicted cube cannot become
    # active within the gate: it adds rows that are zero (hinge slack) and cost, not information.
    t = np.linspace(0.0, 1.0, _CLEARANCE_SAMPLES)[None, :, None] * beams.max_range
    along = beams.origin_S[:, None, :] + t * beams.direction_S[:, None, :]
    clearance = model.sdf(se3.transform_points(O_T_S, along.reshape(-1, 3))).reshape(n, -1).min(axis=1)
    return keep & (beams.returned | (clearance <= gc.gate))


def _kept(beams: ProximityBeams, keep: np.ndarray) -> ProximityBeams | None:
    if not keep.any():
        return None
    return ProximityBeams(origin_S=beams.origin_S[keep], direction_S=beams.direction_S[keep],
                          range=beams.range[keep], sigma=beams.sigma, max_range=beams.max_range,
                          returned=beams.returned[keep], sensor=beams.sensor, stamp=beams.stamp)


def smooth(online: GraphTracker):
    """``graph_batch``: every factor of the online run, optimised jointly (LM) after the run, warm-started
    from the online solution.  Returns the batch estimate."""
    from manipgraph.estimators.batch import BatchSmoother

    graph = Graph(cube_model())
    for step in online.steps:
        graph.add_step(step)
    initial = online.tracker.estimate().values(graph.keys())
    return BatchSmoother("lm", check_observability=False).solve(graph, initial)
