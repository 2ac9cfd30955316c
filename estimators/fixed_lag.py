"""Bounded-latency tracking over a sliding time window (GTSAM fixed-lag smoothers).

Variables older than ``lag`` seconds are marginalised out, so a step costs
the same however long the sequence runs.  ``backend="incremental"`` is
``gtsam.IncrementalFixedLagSmoother`` (iSAM2 inside); ``backend="batch"`` is
``gtsam.BatchFixedLagSmoother`` (LM over the window).  ``persistent`` keys
(calibration variables) are re-stamped at every step and therefore never
leave the window.

Factors are validated as in :class:`~manipgraph.estimators.incremental.IncrementalTracker`
(keys in the window or inserted now, finite error); a factor on a variable
that was already marginalised cannot be added and is rejected and reported.

**Fallback.**  Upstream reports crashes of the incremental smoother in some
uses (docs/engine-notes.md), and an iSAM2 object is corrupt once ``update`` has
raised.  When the incremental smoother raises, the tracker therefore falls
back to the batch one for the rest of the sequence: a
``BatchFixedLagSmoother`` is rebuilt from the factors and initial values of
the kept window (what the marginalised variables contributed is lost — the
window starts afresh) and the step is retried; a factor of the step that
still fails to evaluate is rejected and reported.  ``fallback`` and the
report's ``solver["fallback"]`` say when and why.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import gtsam
import numpy as np

from manipgraph.errors import ConfigError, EstimationError, ManipgraphError, MeasurementError
from manipgraph.estimators.estimate import Estimate, Rejection, Report, residuals
from manipgraph.estimators.observability import translate
from manipgraph.factors.base import Factor
from manipgraph.graph import Step, key_name, value_kind

_GTSAM_ERRORS = (ManipgraphError, RuntimeError, ValueError, ArithmeticError)  # what an update can raise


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
            self._smoother = self._batch_smoother(float(lag))
        else:
            raise ConfigError(f"backend: must be 'incremental' or 'batch', got {backend!r}")
        self.lag, self.backend = float(lag), backend
        self.persistent = frozenset(persistent)
        self.fallback: str | None = None  # why and when the incremental smoother was replaced by the batch one
        self._kinds: dict[int, str] = {}
        self._window: dict[int, float] = {}  # key → stamp, keys still inside the smoother
        self._initial: dict[int, object] = {}  # key → initial value, keys of the window (for a fallback rebuild)
        self._recent: list[Factor] = []  # factors of the window, for the report and a fallback rebuild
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
        accepted = []
        for f in step.factors:
            reason = self._check(f, theta)
            if reason is None:
                accepted.append(f)
            else:
                self.rejected.append(Rejection(self._step, f.family, f.keys, reason))
        try:
            self._smoother.update(*self._update_args(step, accepted))
        except _GTSAM_ERRORS as exc:
            if self.backend != "incremental":
                raise translate(exc, f"fixed-lag (batch) update at step {self._step}") from None
            accepted = self._fall_back(exc, step, accepted, theta)
        used = {k for f in accepted for k in f.keys}
        self._kinds.update({k: value_kind(v) for k, v in step.values.items() if k in used})
        self._initial.update({k: v for k, v in step.values.items() if k in used})
        self._window.update(self._stamps(step, used))
        horizon = float(step.stamp) - self.lag
        self._window = {k: s for k, s in self._window.items() if s >= horizon or k in self.persistent}
        self._initial = {k: v for k, v in self._initial.items() if k in self._window}
        self._recent = [f for f in self._recent + accepted if all(k in self._window for k in f.keys)]
        self._step += 1
        self._revision += 1
        return self.estimate()

    def estimate(self) -> Estimate:
        revision, kinds = self._revision, {k: self._kinds[k] for k in self._window}
        smoother, factors = self._smoother, list(self._recent)
        backend, fallback = self.backend, self.fallback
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
            if backend == "incremental":
                return smoother.marginalCovariance(k)
            return marginals().marginalCovariance(k)

        def joint(keys: list[int]) -> np.ndarray:
            return marginals().jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix()

        def report() -> Report:
            values = smoother.calculateEstimate()
            solver = {"method": f"fixed_lag_{backend}", "lag_s": self.lag, "window": len(kinds)}
            if fallback is not None:
                solver["fallback"] = fallback
            return Report(residuals(factors, values), (), tuple(self.rejected), solver)

        return Estimate(list(kinds), kinds, value=lambda k: getattr(smoother, f"calculateEstimate{kinds[k]}")(k),
                        covariance=covariance, joint=joint, report=report, fresh=lambda: self._revision == revision)

    # ------------------------------------------------------------------ internals
    def _stamps(self, step: Step, used: set[int]) -> dict[int, float]:
        stamps = {k: float(step.stamp) for k in step.values if k in used}
        stamps.update({k: float(step.stamp) for k in self.persistent if k in self._window or k in stamps})
        return stamps

    def _update_args(self, step: Step, accepted: list[Factor]):
        """``(factors, new values, stamps)`` of one smoother update with the step's accepted factors."""
        graph = gtsam.NonlinearFactorGraph()
        for f in accepted:
            graph.add(f.factor)
        used = {k for f in accepted for k in f.keys}
        new = gtsam.Values()
        for k, v in step.values.items():
            if k in used:
                new.insert(k, v)
        return graph, new, self._stamps(step, used)

    @staticmethod
    def _batch_smoother(lag: float) -> gtsam.BatchFixedLagSmoother:
        return gtsam.BatchFixedLagSmoother(lag, gtsam.LevenbergMarquardtParams())

    def _fall_back(self, exc: BaseException, step: Step, accepted: list[Factor], theta: gtsam.Values) -> list[Factor]:
        """Replace the (now corrupt) incremental smoother by a batch one rebuilt from the kept window and
        retry the step; returns the step's factors that made it in."""
        self.backend = "batch"
        self.fallback = (f"the incremental smoother raised at step {self._step} ({_first_line(exc)}); rebuilt as a "
                         f"batch fixed-lag smoother from the {len(self._recent)} factors of the kept window "
                         "(information from variables marginalised before that is not carried over)")
        while True:
            self._smoother = self._batch_smoother(self.lag)
            graph, new, stamps = self._update_args(step, accepted)
            for f in self._recent:
                graph.add(f.factor)
            for k, v in self._initial.items():
                new.insert(k, v)
            stamps = {**self._window, **stamps}
            try:
                self._smoother.update(graph, new, stamps)
                return accepted
            except _GTSAM_ERRORS as again:
                failing = [f for f in accepted if _fails(f, theta)]
                if not failing:
                    raise translate(again, f"fixed-lag (batch fallback) update at step {self._step}") from None
                for f in failing:
                    self.rejected.append(Rejection(self._step, f.family, f.keys, "evaluation failed inside the smoother "
                                                   "update and again after the fallback to the batch smoother"))
                accepted = [f for f in accepted if f not in failing]

    def _check(self, f, theta: gtsam.Values) -> str | None:
        for k in f.keys:
            if not theta.exists(k):
                if k in self._kinds:
                    return f"{key_name(k)} has left the {self.lag} s window (marginalised); the factor arrived too late"
                return f"{key_name(k)} is neither in the window nor inserted by this step"
        if not np.isfinite(f.factor.error(theta)):
            return "non-finite error at the linearisation point (a measurement holds NaN or inf)"
        return None


def _fails(f: Factor, theta: gtsam.Values) -> bool:
    try:
        f.factor.linearize(theta)
    except _GTSAM_ERRORS:
        return True
    return False


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
