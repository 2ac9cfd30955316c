"""An object moved by grasps, tracked from grasp events, joint readings and proximity sweeps (one construction
for the ``rubiks`` scenario and for recordings).

The pre-touch Rubik's cube thesis (ch. 3) holds the cube in one gripper while the
other turns a face or takes it over; before each regrasp the free gripper sweeps
its fingertip ToF sensor across the cube.  :class:`GraspTracker` is the iSAM2
graph of that sequence:

* each arm's base pose ``B(i)`` is a calibration variable with a prior at its
  calibrated pose and covariance;
* every joint reading adds a gripper pose ``G(k)`` and a kinematic factor
  ``G = B · FK(q)`` with the noise ``J Σq Jᵀ`` at the reading (:func:`kinematic_noise`);
* ``home``: the holder's reading at its home pose starts a new cube variable
  ``X(k)``, linked to the last one by the pick-up prior (``G → X`` at the planned
  grasp), a slip factor (after a turn) or a tight grasp factor (after a transfer);
* ``scan``: the scanning gripper's pose and a proximity-range factor with every
  beam that passes a validation gate at the predicted pose (:func:`gate`), under
  a robust kernel; then one iSAM2 update;
* ``turn``: the next home reading is linked by the in-hand slip of a face turn;
* ``transfer``: the taker's pose, a regrasp factor (the cube moves by the
  execution error) and a pinch factor (the cube centred between the fingers).

Every σ is per axis of the gripper frame G ([ω; v]); the in-hand ones are carried
to the object frame with ``Ad(O_T_G)`` (:func:`in_hand_covariance`).  The
parameters are a rig's :class:`~manipgraph.io.rig.GraspsSpec`, so a recording
tracked with ``manipgraph track`` builds the same factors in the same order as
the scenario's ``graph_online``; :meth:`GraspTracker.smooth` is ``graph_batch``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, G, X

from manipgraph import se3
from manipgraph.estimator_config import EstimatorConfig
from manipgraph.estimators.config import batch_smoother, get_estimator
from manipgraph.estimators.estimate import Report
from manipgraph.factors.base import Factor, noise_model
from manipgraph.factors.kinematic import kinematic_base_factor, kinematic_noise
from manipgraph.factors.motion import grasp_slip, regrasp
from manipgraph.factors.proximity import free_space_samples, proximity_range
from manipgraph.frontends.proximity_model import beam_ends
from manipgraph.graph import Step
from manipgraph.io.rig import GRASP_ESTIMATOR, GraspsSpec
from manipgraph.records import ProximityBeams

TIGHT = 1e-4  # m / rad: what stays put while a gripper holds or carries the object
LOOSE, LOOSE_ROT = 0.1, 1.0  # m, rad: directions a factor leaves to the others
MIN_ENCODER_SIGMA = 1e-7  # rad: floor of the joint noise (a noiseless simulation still needs a finite factor)
_CLEARANCE_SAMPLES = 25  # points per beam when checking how close a no-return beam passes the object


@dataclass(frozen=True)
class ArmModel:
    """One arm: its kinematics (``robot.fk`` gives ``B_T_G``), its calibrated base pose with its body-frame
    covariance, and its encoders' σ (rad)."""

    robot: object
    W_T_B: gtsam.Pose3
    base_covariance: np.ndarray
    encoder_sigma: float


def in_hand_covariance(G_T_O: gtsam.Pose3, sigmas_G) -> np.ndarray:
    """6×6 covariance in the object frame O of an in-hand disturbance given per axis of the gripper frame G."""
    return se3.cov_body_to_world(G_T_O.inverse(), np.diag(np.asarray(sigmas_G, dtype=float) ** 2))


def gate(beams: ProximityBeams, S_T_O: gtsam.Pose3, model, spec: GraspsSpec) -> np.ndarray:
    """Which beams have a residual at the predicted pose ``S_T_O`` within ``spec.gate``:
    a returned beam's hit-point distance to the surface, and how deep any free-space sample lies inside;
    of the beams that returned nothing only those passing within the gate of the object are kept."""
    O_T_S = S_T_O.inverse()
    n = len(beams.range)
    hit_S = beam_ends(beams)
    residual = np.where(beams.returned, np.abs(model.sdf(se3.transform_points(O_T_S, hit_S))), 0.0)
    if spec.free_samples:
        free_S = free_space_samples(beams, spec.free_samples, 3.0 * beams.sigma)
        depth = -model.sdf(se3.transform_points(O_T_S, free_S)).reshape(n, spec.free_samples)
        residual = np.maximum(residual, np.maximum(depth.max(axis=1), 0.0))
    keep = residual <= spec.gate
    # A beam that returned nothing and passes farther than the gate from the predicted object cannot become
    # active within the gate: it adds rows that are zero (hinge slack) and cost, not information.
    t = np.linspace(0.0, 1.0, _CLEARANCE_SAMPLES)[None, :, None] * beams.max_range
    along = beams.origin_S[:, None, :] + t * beams.direction_S[:, None, :]
    clearance = model.sdf(se3.transform_points(O_T_S, along.reshape(-1, 3))).reshape(n, -1).min(axis=1)
    return keep & (beams.returned | (clearance <= spec.gate))


def kept(beams: ProximityBeams, keep: np.ndarray) -> ProximityBeams | None:
    """The beams flagged in ``keep`` (None if none is)."""
    if not keep.any():
        return None
    return ProximityBeams(origin_S=beams.origin_S[keep], direction_S=beams.direction_S[keep],
                          range=beams.range[keep], sigma=beams.sigma, max_range=beams.max_range,
                          returned=beams.returned[keep], sensor=beams.sensor, stamp=beams.stamp)


class GraspTracker:
    """The online estimator of ``estimator`` over a grasp sequence (see the module docstring; by default iSAM2,
    every variable checked at every update and one update per event: the rubiks study, docs/scenarios/rubiks.md,
    was measured so); ``arms`` maps each arm's name to its model, in the order of their ``B`` keys, which a
    fixed-lag window or a filter keeps for the whole sequence.  Update ``k`` is stamped ``k`` seconds (a
    fixed-lag window counts updates)."""

    def __init__(self, model, arms: Mapping[str, ArmModel], spec: GraspsSpec,
                 estimator: EstimatorConfig = GRASP_ESTIMATOR):
        self.model, self.arms, self.spec = model, dict(arms), spec
        self.tracker = get_estimator(estimator, persistent=[B(i) for i in range(len(self.arms))])
        self._smoother = batch_smoother(estimator)
        self.steps: list[Step] = []
        self.step_ms: list[float] = []
        self.used_beams: np.ndarray | None = None
        self._index = {name: i for i, name in enumerate(self.arms)}
        self._n_x = self._n_g = 0
        self._factors: list = []
        self._values: dict[int, object] = {}
        self._link = None  # how the next object variable follows from the last grasp
        self._est = None
        self.base = {name: a.W_T_B for name, a in self.arms.items()}
        for name, a in self.arms.items():
            self._values[B(self._index[name])] = a.W_T_B
            self._factors.append(gtsam.PriorFactorPose3(B(self._index[name]), a.W_T_B,
                                                        noise_model(covariance=a.base_covariance)))
        self.holder: str = next(iter(self.arms))
        self._G_T_O_pred = gtsam.Pose3()
        self.x = self.g_holder = 0  # the current object and holder-gripper keys

    # ---------------------------------------------------------------- answers
    def value(self, key: int) -> gtsam.Pose3:
        """The latest estimate of ``key`` (its initial value before it reached iSAM2)."""
        return self._est.pose(key) if self._est is not None and key in self._est else self._values[key]

    def W_T_O(self) -> gtsam.Pose3:
        return self.value(self.x)

    def covariance(self) -> np.ndarray | None:
        """iSAM2's marginal covariance of the current object pose (None before its first update)."""
        return self._est.covariance(self.x) if self._est is not None and self.x in self._est else None

    def report(self) -> Report | None:
        """iSAM2's report at its current estimate (None before its first update)."""
        return self._est.report() if self._est is not None else None

    def joint_covariance(self, keys: list[int]) -> np.ndarray:
        """iSAM2's joint marginal covariance of ``keys`` (call :meth:`flush` first for the latest events)."""
        return self._est.joint_covariance(keys)

    # ---------------------------------------------------------------- events
    def start(self, holder: str, G_T_O_planned: gtsam.Pose3) -> None:
        """The object is picked up by ``holder`` at the planned in-hand pose."""
        self.holder = self._arm(holder)
        self._G_T_O_pred = G_T_O_planned
        s = max(self.spec.pickup_sigma, TIGHT)
        self._link = ("pickup", in_hand_covariance(G_T_O_planned, [TIGHT, TIGHT, TIGHT, s, TIGHT, s]))

    def at_home(self, q_holder: np.ndarray) -> tuple[int, int]:
        """The holder's joint reading at its home pose: a new object variable; returns its (X, G) keys."""
        g = self._new_g()
        B_T_G = self._kinematic(self.holder, g, q_holder)
        x = self._new_x(self.base[self.holder].compose(B_T_G).compose(self._G_T_O_pred))
        kind, *rest = self._link
        if kind == "pickup":
            self._factors.append(gtsam.BetweenFactorPose3(g, x, self._G_T_O_pred, noise_model(covariance=rest[0])))
        elif kind == "slip":
            x_prev, g_prev, cov = rest
            self._factors.append(grasp_slip(x_prev, x, g_prev, g, covariance=cov))
        else:  # carried home by the gripper that took it
            x_prev, g_prev = rest
            self._factors.append(grasp_slip(x_prev, x, g_prev, g, sigmas=[TIGHT] * 6))
        self.x, self.g_holder = x, g
        return x, g

    def scan(self, arm: str, q_arm: np.ndarray, beams_G: ProximityBeams | None) -> None:
        """A sweep of ``arm``'s gripper sensor (beams in its gripper frame G) at joint reading ``q_arm``."""
        g = self._new_g()
        B_T_G = self._kinematic(self._arm(arm), g, q_arm)
        W_T_S = self.base[arm].compose(B_T_G)
        self.used_beams = None
        if beams_G is not None:
            self.used_beams = gate(beams_G, W_T_S.between(self.value(self.x)), self.model, self.spec)
            beams = kept(beams_G, self.used_beams)
            if beams is not None:
                self._factors.append(proximity_range(g, self.x, beams, self.model, mount=gtsam.Pose3(),
                                                     free_samples=self.spec.free_samples, robust=self.spec.robust,
                                                     robust_k=self.spec.robust_k))
        self._update()

    def turn(self) -> None:
        """The holder's object had a face turned: the next home reading is linked by the turn's slip."""
        G_T_O = self.value(self.g_holder).between(self.value(self.x))
        s = max(self.spec.turn_slip_sigma, TIGHT)
        self._link = ("slip", self.x, self.g_holder, in_hand_covariance(G_T_O, [TIGHT, TIGHT, TIGHT, s, TIGHT, s]))
        self._G_T_O_pred = G_T_O

    def transfer(self, taker: str, q_taker: np.ndarray, G_T_O_planned: gtsam.Pose3) -> None:
        """``taker`` closed on the object at the planned in-hand pose (its joint reading ``q_taker``)."""
        sp = self.spec
        g = self._new_g()
        B_T_G = self._kinematic(self._arm(taker), g, q_taker)
        W_T_G = self.base[taker].compose(B_T_G)
        # The pinch moves the object in the world: z, x of G by the execution error, y and the tilt by what it
        # centres.
        rs = max(sp.regrasp_sigma, TIGHT)
        sig = [0.01, max(sp.regrasp_sigma_rot, TIGHT), 0.01, rs, sp.centring_sigma, rs]
        x_new = self._new_x(self.value(self.x))
        self._factors.append(regrasp(self.x, x_new, covariance=np.diag(np.square(sig)), G_T_O=G_T_O_planned))
        # The pinch: centred between the fingers and square to the pads; z, x and the roll about y are free.
        p = max(sp.pinch_sigma, TIGHT)
        pinch_noise = noise_model(covariance=in_hand_covariance(G_T_O_planned, [p, LOOSE_ROT, p, LOOSE, p, LOOSE]))
        self._factors.append(Factor("pinch", gtsam.BetweenFactorPose3(g, x_new, G_T_O_planned, pinch_noise)))
        self.holder = taker
        self._link = ("carry", x_new, g)
        self._G_T_O_pred = W_T_G.between(self._values[x_new])

    def flush(self) -> None:
        """Hand the factors of the events since the last update to the tracker (one iSAM2 update), if any."""
        if self._factors:
            self._update()

    def finish(self) -> None:
        """The end of the sequence: the last events' factors reach the tracker (the batch smoother sees all)."""
        self.flush()

    def smooth(self):
        """``graph_batch``: every factor of the online run, optimised jointly after the run by the configuration's
        smoother (LM by default), warm-started from the online estimates.  Returns the batch estimate."""
        return self.tracker.smooth(self._smoother)

    # ---------------------------------------------------------------- internals
    def _arm(self, name: str) -> str:
        if name not in self.arms:
            from manipgraph.errors import MeasurementError

            raise MeasurementError(f"grasp event: unknown arm {name!r}; the rig's arms are {list(self.arms)}")
        return name

    def _kinematic(self, arm: str, g: int, q: np.ndarray) -> gtsam.Pose3:
        a = self.arms[arm]
        sigma_q = np.full(a.robot.n_joints, max(a.encoder_sigma, MIN_ENCODER_SIGMA))
        B_T_G, noise = kinematic_noise(a.robot, q, sigma_q)
        self._values[g] = self.base[arm].compose(B_T_G)
        self._factors.append(kinematic_base_factor(g, B(self._index[arm]), B_T_G, noise))
        return B_T_G

    def _new_x(self, value: gtsam.Pose3) -> int:
        self._n_x += 1
        self._values[X(self._n_x)] = value
        return X(self._n_x)

    def _new_g(self) -> int:
        self._n_g += 1
        return G(self._n_g)

    def _update(self) -> None:
        step = Step(self._factors, self._values, stamp=float(len(self.steps)))
        t0 = time.perf_counter()
        self._est = self.tracker.update(step)
        self.step_ms.append(1e3 * (time.perf_counter() - t0))
        self.steps.append(step)
        self._factors, self._values = [], {}
        self.base = {name: self._est.pose(B(i)) for name, i in self._index.items()}
