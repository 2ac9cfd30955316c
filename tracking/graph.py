"""The object-tracking graph built from measurement records — one construction for scenarios and recordings.

A recording (or a scenario trial) is a sequence of :class:`Observation` s, one
per step: a camera's object detection ``C_T_O`` with the camera's world pose
``W_T_C``, and the tactile pads' readings (proprioceptive pad pose ``W_T_S``
with its covariance, contact patch ``p_S``).  Per step ``t`` the graph gets

* the object pose ``X(t)``, initialised at ``W_T_C · C_T_O``;
* the camera extrinsic ``C(k)`` with a prior at its TF pose (first step that
  sees camera ``k`` only: the camera is one variable over the recording), or
  none for a camera whose extrinsic is known (its detections are priors on ``X(t)``);
* a vision-pose factor ``C(k) → X(t)`` with the detection's covariance (one per camera that sees the step:
  a depth camera's cloud registered by ICP is one more such view);
* per pad body ``b``: its pose ``G(·)`` with the proprioceptive prior, and per
  patch a dense tactile-patch factor against the object's SDF, with the patch's
  ``mount`` (its pose in the body's frame: identity for a pad on its own body).

By default steps are independent (no motion model between ``X(t)`` and
``X(t+1)``): each is a re-detection of the object, as in the Tiago GelSight
thesis's setup (§4.3), where every trial is one image estimate refined by one
touch.  A rig's ``motion: {model: constant_pose}`` links consecutive steps by a
random walk, ``X(t+1) = X(t) · Exp(ξ)``, ξ ~ N(0, Δt · diag(σ_rot² I₃, σ_trans² I₃))
(:func:`motion_factor`; a Wiener process on the pose, so the allowed change grows
with the time between the steps).

:func:`smooth` is the batch solve of the whole sequence; with
``initial_fit='lateral_surface'`` it first fits every patch to the cylinder's
side wall alone (:func:`lateral_surface`) and then solves on the full object
from there — a patch near the rim lies closer to a cap than to the side wall
from the image pose, and the full SDF would pull it onto the cap (the thesis's
90° failure, §4.3.3).  :class:`OnlineTracker` is the online estimator's update per
step (for a detection recording the fixed-lag smoother with every camera extrinsic kept in its window —
``DETECTION_ESTIMATOR`` — unless the estimator configuration names another), the step's new
variables initialised the same way; :func:`estimate` is whichever of the two the
configuration's kind names.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Literal

import gtsam
import numpy as np
from gtsam.symbol_shorthand import C, G, X

from manipgraph.errors import MeasurementError
from manipgraph.estimator_config import BATCH_KINDS, EstimatorConfig
from manipgraph.estimators import BatchSmoother
from manipgraph.estimators.config import batch_smoother, get_estimator
from manipgraph.estimators.estimate import Estimate, Rejection
from manipgraph.factor import Factor
from manipgraph.factors import noise_model, tactile_patch, vision_pose, vision_pose_known
from manipgraph.factors.vision import VISION_POSE
from manipgraph.graph import Graph, Step
from manipgraph.io.rig import DETECTION_ESTIMATOR, MotionSpec
from manipgraph.records import PoseDetection, TactilePatch

InitialFit = Literal["none", "lateral_surface"]
LATERAL_HEIGHT = 1.0  # m: height of the lateral-surface model (no cap within reach of any patch)
POLISH_ITERATIONS = 10  # Gauss–Newton iterations that end a batch solve (see smooth)


@dataclass(frozen=True)
class Touch:
    """One pad reading: the proprioceptive pose ``W_T_S`` of body ``body`` with its body-frame covariance, and the
    contact patch with its per-point kernel; ``mount`` places the patch's sensor in the body's frame."""

    W_T_S: gtsam.Pose3
    covariance: np.ndarray
    patch: TactilePatch
    body: int = 0
    mount: gtsam.Pose3 = field(default_factory=gtsam.Pose3)
    point_kernel: str | None = "huber"
    point_k: float = 1.345


@dataclass(frozen=True)
class View:
    """A further pose measurement of the step: ``detection`` ``C_T_O`` by camera ``camera`` at ``W_T_C`` (a
    depth camera's cloud registered by ICP, say), with the camera prior's σ (None: the extrinsic is known), the
    factor's robust kernel (None: Gaussian) and the χ² gate's false-rejection probability (None: no gate)."""

    camera: int
    W_T_C: gtsam.Pose3
    detection: PoseDetection
    camera_sigma: float | None = 1e-6
    robust: str | None = None
    robust_k: float = 1.345
    gate: float | None = None


@dataclass(frozen=True)
class Observation:
    """What one step measures: a detection ``C_T_O`` by camera ``camera`` at world pose ``W_T_C`` (a prior of
    σ ``camera_sigma`` m/rad; None: the extrinsic is known, no camera variable; ``robust``, ``robust_k``,
    ``gate`` as for a :class:`View`), further ``views`` of other cameras, and the touches of the step.

    ``rejected``: the views the online gate left out (0: the detection, ``i``: ``views[i - 1]``), so the batch
    solve leaves them out too; ``initial``: where ``X(t)`` starts when the detection is one of them."""

    stamp: float
    W_T_C: gtsam.Pose3
    detection: PoseDetection
    touches: tuple[Touch, ...] = ()
    camera: int = 0
    camera_sigma: float | None = 1e-6
    views: tuple[View, ...] = ()
    robust: str | None = None
    robust_k: float = 1.345
    gate: float | None = None
    rejected: tuple[int, ...] = ()
    initial: gtsam.Pose3 | None = None

    def all_views(self) -> tuple[View, ...]:
        """The detection as view 0, then ``views``."""
        return (View(self.camera, self.W_T_C, self.detection, self.camera_sigma, self.robust, self.robust_k,
                     self.gate), *self.views)


MOTION = "constant_pose"  # the family of the motion model's factors


def motion_factor(t: int, dt: float, motion: MotionSpec) -> Factor:
    """The random-walk factor between ``X(t-1)`` and ``X(t)`` stamped ``dt`` seconds apart."""
    if not dt > 0:
        raise MeasurementError(f"motion: step {t} is stamped {dt:.9f} s after the previous one; a motion model "
                               "needs increasing step stamps")
    sig = np.sqrt(dt) * np.array([motion.sigma_rot] * 3 + [motion.sigma_trans] * 3)
    return Factor(MOTION, gtsam.BetweenFactorPose3(X(t - 1), X(t), gtsam.Pose3(), noise_model(sigmas=sig)))


def step(t: int, obs: Observation, model, *, cameras_seen: set[int], bodies: list[int],
         motion: MotionSpec | None = None, previous: float | None = None) -> Step:
    """The factors and new values of step ``t`` (see the module docstring).

    ``cameras_seen`` (camera indices with a variable already) and ``bodies`` (a one-element counter of the ``G``
    keys used so far) carry the sequence's state; both are updated.  With a ``motion`` model other than 'none'
    and the ``previous`` step's stamp, the step is linked to step ``t − 1``.
    """
    values: dict[int, object] = {}
    factors: list = []
    if motion is not None and motion.model != "none" and previous is not None:
        factors.append(motion_factor(t, obs.stamp - previous, motion))
    values[X(t)] = obs.W_T_C.compose(obs.detection.C_T_O) if obs.initial is None else obs.initial
    for i, view in enumerate(obs.all_views()):
        if i in obs.rejected:
            continue
        if view.camera_sigma is None:
            factors.append(vision_pose_known(X(t), view.W_T_C, view.detection, robust=view.robust,
                                             robust_k=view.robust_k))
            continue
        cam = C(view.camera)
        if view.camera not in cameras_seen:
            values[cam] = view.W_T_C
            factors.append(gtsam.PriorFactorPose3(cam, view.W_T_C, noise_model(sigmas=[view.camera_sigma], dim=6)))
            cameras_seen.add(view.camera)
        factors.append(vision_pose(cam, X(t), view.detection, robust=view.robust, robust_k=view.robust_k))
    keys: dict[int, int] = {}
    for touch in obs.touches:
        if touch.body not in keys:
            keys[touch.body] = G(bodies[0])
            bodies[0] += 1
            values[keys[touch.body]] = touch.W_T_S
            factors.append(gtsam.PriorFactorPose3(keys[touch.body], touch.W_T_S,
                                                  noise_model(covariance=touch.covariance)))
        factors.append(tactile_patch(keys[touch.body], X(t), touch.patch, model, mount=touch.mount,
                                     point_kernel=touch.point_kernel, point_k=touch.point_k))
    return Step(factors, values, stamp=obs.stamp)


def build(model, observations: Sequence[Observation], motion: MotionSpec | None = None) -> Graph:
    """The graph of a whole sequence against ``model``."""
    graph = Graph(model)
    seen: set[int] = set()
    bodies = [0]
    for t, obs in enumerate(observations):
        graph.add_step(step(t, obs, model, cameras_seen=seen, bodies=bodies, motion=motion,
                            previous=observations[t - 1].stamp if t else None))
    return graph


@lru_cache(maxsize=4)
def lateral_surface(model):
    """A cylinder model's lateral surface alone: its radius, :data:`LATERAL_HEIGHT` tall."""
    from manipgraph.errors import ConfigError
    from manipgraph.objects import Cylinder

    axis = model.symmetry.axis
    if not isinstance(model, Cylinder) and (axis is None or abs(abs(float(axis[2])) - 1.0) > 1e-9):
        raise ConfigError(f"initial_fit: 'lateral_surface' needs a cylinder object (a primitive, or a mesh declared "
                          f"continuous about z), {model.name!r} is a {type(model).__name__}; use initial_fit 'none'")
    radius = model.radius if isinstance(model, Cylinder) else 0.5 * float(model.extent[0])
    return Cylinder(radius, LATERAL_HEIGHT, name=f"{model.name}_lateral")


def smooth(model, observations: Sequence[Observation], *, estimator: EstimatorConfig = DETECTION_ESTIMATOR,
           initial_fit: InitialFit = "none", polish: int = POLISH_ITERATIONS,
           motion: MotionSpec | None = None) -> Estimate:
    """Batch estimate of every step (``X(t)``, ``C(k)``, ``G(·)``) from the whole sequence, by the batch smoother
    of ``estimator`` (:func:`manipgraph.estimators.config.batch_smoother`).

    The solve ends with ``polish`` Gauss–Newton iterations from the solver's result.  A trust-region solver
    stops on the change of the error, which floating point resolves only to ~1e-14 of its value: in a
    direction only the image observes (σ 0.06 rad) that leaves the pose undetermined at ~1e-8 rad, so a
    recording of the trial (poses through quaternions) and the trial itself stop apart by nanoradians.
    Gauss–Newton's fixed point is where the gradient vanishes, which is
    resolved to round-off (the per-point IRLS weights make the iteration converge linearly, hence 10
    iterations); after it both agree to round-off.
    """
    smoother = batch_smoother(estimator)
    start = None
    if initial_fit == "lateral_surface":
        start = smoother.solve(build(lateral_surface(model), observations, motion)).values()
    graph = build(model, observations, motion)
    solved = smoother.solve(graph, initial=start)
    if polish == 0:
        return solved
    gn = gtsam.GaussNewtonOptimizer(graph.factor_graph(), solved.values(), gtsam.GaussNewtonParams())
    for _ in range(polish - 1):  # iterate() unconditionally: GTSAM's own loop stops once the error stops falling
        gn.iterate()
    return BatchSmoother("gauss_newton", max_iterations=1).solve(graph, initial=gn.values())


def estimate(model, observations: Sequence[Observation], *, estimator: EstimatorConfig = DETECTION_ESTIMATOR,
             initial_fit: InitialFit = "none", motion: MotionSpec | None = None, cameras: int = 1) -> Estimate:
    """The sequence as ``estimator`` sees it: a batch kind smooths it (:func:`smooth`), an online kind tracks it
    step by step (:class:`OnlineTracker`) and gives its estimate after the last step."""
    if estimator.kind in BATCH_KINDS:
        return smooth(model, observations, estimator=estimator, initial_fit=initial_fit, motion=motion)
    online = OnlineTracker(model, estimator=estimator, initial_fit=initial_fit, motion=motion, cameras=cameras)
    for obs in observations:
        last, _ = online.update(obs)
    return last


def gate(obs: Observation, W_T_X: gtsam.Pose3, cov_X: np.ndarray) -> tuple[Observation, list[str]]:
    """The χ² gate of each view of ``obs`` against the prediction ``W_T_X`` (body-frame covariance ``cov_X``).

    A view measures ``z = W_T_C · C_T_O``; its innovation ``e = Log(W_T_X⁻¹ z)`` has, to first order, the
    covariance ``S = Σ_X + Σ_z + Ad(C_T_O⁻¹) Σ_C Ad(C_T_O⁻¹)ᵀ`` (the camera's prior σ bounds its uncertainty);
    a view with ``eᵀ S⁻¹ e`` above the χ²(6) quantile of ``1 − gate`` is rejected.  Returns the observation with
    ``rejected`` set (and, when the detection is rejected, ``initial`` at the prediction) and one reason per
    rejected view."""
    from scipy.stats import chi2

    rejected, reasons = [], []
    for i, view in enumerate(obs.all_views()):
        if view.gate is None:
            continue
        C_T_O = view.detection.C_T_O
        e = gtsam.Pose3.Logmap(W_T_X.between(view.W_T_C.compose(C_T_O)))
        S = cov_X + view.detection.covariance
        if view.camera_sigma is not None:
            Ad = np.asarray(C_T_O.inverse().AdjointMap())
            S = S + view.camera_sigma ** 2 * Ad @ Ad.T
        d2, limit = float(e @ np.linalg.solve(S, e)), float(chi2.isf(view.gate, 6))
        if d2 > limit:
            rejected.append(i)
            reasons.append(f"camera {view.camera}: χ² {d2:.4g} against the prediction beyond the gate {limit:.4g} "
                           f"(χ²(6) at p = {view.gate:g}; {1e3 * np.linalg.norm(e[3:]):.1f} mm, "
                           f"{1e3 * np.linalg.norm(e[:3]):.1f} mrad off)")
    if not rejected:
        return obs, reasons
    return replace(obs, rejected=tuple(rejected), initial=W_T_X if 0 in rejected else None), reasons


class OnlineTracker:
    """The online estimator of ``estimator`` (iSAM2 by default) over the same steps, one update per step: the
    estimate a robot would have had at each step.

    With ``initial_fit`` the step's new variables start from the batch solve of that step alone on the
    lateral surface (as :func:`smooth` starts the whole sequence).  The extrinsics ``C(0)`` … ``C(cameras − 1)``
    are variables of the whole sequence (a fixed-lag window or a filter keeps them).  With a motion model, each
    view with a ``gate`` is tested against the step's prediction (:func:`gate`: the previous estimate, its
    covariance grown by the random walk's over the time between the steps); :attr:`rejected` lists what the gate
    left out and :meth:`update` returns the observation as the graph got it (for the batch solve)."""

    def __init__(self, model, *, estimator: EstimatorConfig = DETECTION_ESTIMATOR, initial_fit: InitialFit = "none",
                 motion: MotionSpec | None = None, cameras: int = 1):
        self.model, self.initial_fit, self.motion = model, initial_fit, motion
        self._previous: float | None = None
        self._fit = batch_smoother(estimator)
        self.tracker = get_estimator(estimator, persistent=[C(k) for k in range(cameras)])
        self._seen: set[int] = set()
        self._bodies = [0]
        self._estimate: Estimate | None = None
        self._last: tuple[gtsam.Pose3, np.ndarray] | None = None
        self.rejected: list[Rejection] = []
        self.steps = 0

    def _gated(self, obs: Observation) -> Observation:
        if self._estimate is None or self.motion is None or self.motion.model == "none":
            return obs
        if all(v.gate is None for v in obs.all_views()):
            return obs
        dt = obs.stamp - self._previous
        Q = dt * np.diag([self.motion.sigma_rot ** 2] * 3 + [self.motion.sigma_trans ** 2] * 3)
        W_T_X, cov = self.last()
        gated, reasons = gate(obs, W_T_X, cov + Q)
        self.rejected += [Rejection(self.steps, VISION_POSE, (X(self.steps),), r) for r in reasons]
        return gated

    def update(self, obs: Observation) -> tuple[Estimate, Observation]:
        obs = self._gated(obs)
        s = step(self.steps, obs, self.model, cameras_seen=self._seen, bodies=self._bodies, motion=self.motion,
                 previous=self._previous)
        self._previous = obs.stamp
        if self.initial_fit == "lateral_surface" and (len(obs.rejected) <= len(obs.views) or obs.touches):
            alone = Graph(lateral_surface(self.model))
            alone.add_step(step(self.steps, obs, lateral_surface(self.model), cameras_seen=set(),
                                bodies=[self._bodies[0] - len({t.body for t in obs.touches})]))
            fitted = self._fit.solve(alone)
            s = Step(s.factors, {k: fitted.value(k) for k in s.values}, stamp=s.stamp)
        self.steps += 1
        self._estimate, self._last = self.tracker.update(s), None
        return self._estimate, obs

    def last(self) -> tuple[gtsam.Pose3, np.ndarray]:
        """The latest step's online pose and marginal covariance (computed once per step: the caller's output
        and the next step's gate share it)."""
        if self._last is None:
            t = X(self.steps - 1)
            self._last = (self._estimate.pose(t), self._estimate.covariance(t))
        return self._last
