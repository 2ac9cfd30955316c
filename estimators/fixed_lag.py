"""Bounded-latency tracking over a sliding time window (GTSAM fixed-lag smoothers).

Variables older than ``lag`` seconds are marginalised out, so a step costs
the same however long the sequence runs.  ``backend="incremental"`` is
``gtsam.IncrementalFixedLagSmoother`` (iSAM2 inside); ``backend="batch"`` is
``gtsam.BatchFixedLagSmoother`` (LM over the window), the fallback where the
incremental one misbehaves (ENGINE_NOTES: upstream reports crashes of the
incremental smoother in some uses; both are tested here under the rubiks-like
workload).  ``persistent`` keys (calibration variables) are re-stamped at
every step and therefore never leave the window.

Factors are validated as in :class:`~manipgraph.estimators.incremental.IncrementalTracker`
(keys in the window or inserted now, finite error); a factor on a variable
that was already marginalised cannot be added and is rejected and reported.
"""

from __future__ import annotations

from typing import Literal, Sequence

import gtsam
import numpy as np

from manipgraph.errors import ConfigError, EstimationError, MeasurementError
from manipgraph.estimators.estimate import Estimate, Rejection, Report, residuals
from manipgraph.estimators.observability import translate
from manipgraph.graph import Step, key_name, value_kind


class FixedLagTracker:
    """A fixed-lag smoother with the estimators' ``update(step)`` / ``estimate()`` interface."""

    def __init__(self, lag: float, *, backend: Literal["incremental", "batch"] = "incremental",
                 persistent: Sequence[int] = (), relinearize_threshold: float = 1e-3):
        if not (np.isfinite(lag) and lag > 0):
            raise ConfigError(f"lag: must be a positive number of seconds, got {lag!r}")
        if backend == "incremental":
            params = gtsam.ISAM2Params()
            params.setRelinearizeThreshold(relinearize_threshold)
            params.relinearizeSkip = 1
            self._smoother = gtsam.IncrementalFixedLagSmoother(float(lag), params)
        elif backend == "batch":
            self._smoother = gtsam.BatchFixedLagSmoother(float(lag), gtsam.LevenbergMarquardtParams())
        else:
            raise ConfigError(f"backend: must be 'incremental' or 'batch', got {backend!r}")
        self.lag, self.backend = float(lag), backend
        self.persistent = frozenset(persistent)
        self._kinds: dict[int, str] = {}
        self._window: dict[int, float] = {}  # key → stamp, keys still inside the smoother
        self._recent: list = []  # factors of the window, for the report
        self.rejected: list[Rejection] = []
        self._step = 0
        self._revision = 0

    def update(self, step: Step) -> Estimate:
        if step.stamp is None:
            raise MeasurementError("stamp: a fixed-lag tracker needs Step(stamp=seconds) for every step")
        theta = gtsam.Values()
        for k, v in step.values.items():
            if k in self._kinds:
                raise EstimationError(f"{key_name(k)} was inserted before; a step inserts only new variables")
            theta.insert(k, v)
        for k in {k for f in step.factors for k in f.keys}:
            if k in self._window and not theta.exists(k):
                theta.insert(k, getattr(self._smoother, f"calculateEstimate{self._kinds[k]}")(k))
        graph, accepted = gtsam.NonlinearFactorGraph(), []
        for f in step.factors:
            reason = self._check(f, theta)
            if reason is None:
                graph.add(f.factor)
                accepted.append(f)
            else:
                self.rejected.append(Rejection(self._step, f.family, f.keys, reason))
        new = gtsam.Values()
        used = {k for f in accepted for k in f.keys}
        for k, v in step.values.items():
            if k in used:
                new.insert(k, v)
        stamps = {k: float(step.stamp) for k in step.values if k in used}
        stamps.update({k: float(step.stamp) for k in self.persistent if k in self._window or k in stamps})
        try:
            self._smoother.update(graph, new, stamps)
        except RuntimeError as exc:
            raise translate(exc, f"fixed-lag ({self.backend}) update at step {self._step}; "
                                 "try FixedLagTracker(backend='batch')") from None
        self._kinds.update({k: value_kind(v) for k, v in step.values.items() if k in used})
        self._window.update(stamps)
        horizon = float(step.stamp) - self.lag
        self._window = {k: s for k, s in self._window.items() if s >= horizon or k in self.persistent}
        self._recent = [f for f in self._recent + accepted if all(k in self._window for k in f.keys)]
        self._step += 1
        self._revision += 1
        return self.estimate()

    def estimate(self) -> Estimate:
        revision, kinds = self._revision, {k: self._kinds[k] for k in self._window}
        smoother, factors = self._smoother, list(self._recent)
        cache: dict[str, object] = {}

        def marginals() -> gtsam.Marginals:
            if "m" not in cache:
                g, held = gtsam.NonlinearFactorGraph(), smoother.getFactors()
                for i in range(held.size()):
                    if held.exists(i):  # removed (marginalised) factors leave empty slots
                        g.add(held.at(i))
                cache["m"] = gtsam.Marginals(g, smoother.calculateEstimate())
            return cache["m"]

        def covariance(k: int) -> np.ndarray:
            if self.backend == "incremental":
                return smoother.marginalCovariance(k)
            return marginals().marginalCovariance(k)

        def joint(keys: list[int]) -> np.ndarray:
            return marginals().jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix()

        def report() -> Report:
            values = smoother.calculateEstimate()
            return Report(residuals(factors, values), (), tuple(self.rejected),
                          {"method": f"fixed_lag_{self.backend}", "lag_s": self.lag, "window": len(kinds)})

        return Estimate(list(kinds), kinds, value=lambda k: getattr(smoother, f"calculateEstimate{kinds[k]}")(k),
                        covariance=covariance, joint=joint, report=report, fresh=lambda: self._revision == revision)

    def _check(self, f, theta: gtsam.Values) -> str | None:
        for k in f.keys:
            if not theta.exists(k):
                if k in self._kinds:
                    return f"{key_name(k)} has left the {self.lag} s window (marginalised); the factor arrived too late"
                return f"{key_name(k)} is neither in the window nor inserted by this step"
        if not np.isfinite(f.factor.error(theta)):
            return "non-finite error at the linearisation point (a measurement holds NaN or inf)"
        return None
