"""Bounded-latency tracking over a sliding time window (GTSAM fixed-lag smoothers).

Variables older than ``lag`` seconds are marginalised out, so a step costs
the same however long the sequence runs (docs/estimators.md: flat to 10,000
steps of the rubiks-like workload, where a full iSAM2 grows).  The whole
history stays smoothable: :meth:`FixedLagTracker.smooth` solves every accepted
factor of the sequence as one batch problem on demand, started from the
tracker's own estimates.  ``backend="incremental"`` is
``gtsam.IncrementalFixedLagSmoother`` (iSAM2 inside); ``backend="batch"`` is
``gtsam.BatchFixedLagSmoother`` (LM over the window).  ``persistent`` keys
(calibration variables) are re-stamped at every step and therefore never
leave the window.

Factors are admitted by the estimators' one bad-factor policy
(:mod:`manipgraph.estimators.contract`): keys in the window or inserted now,
values of the type the factor expects, an evaluation that neither raises nor
is non-finite; a factor on a variable that was already marginalised cannot be
added.  Stamps must not go backwards: a step older than the last one would
marginalise variables the window still needs, and is refused.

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

from collections import ChainMap
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import gtsam
import numpy as np

from manipgraph.errors import ConfigError, MeasurementError
from manipgraph.estimators.batch import BatchSmoother, smooth_history
from manipgraph.estimators.contract import (
    FIXED_LAG_RELINEARIZE_SIGMA,
    UPDATE_ERRORS,
    Admission,
    BadFactorPolicy,
    calculate_estimate,
    check_step,
    whitened_shift,
)
from manipgraph.estimators.estimate import Estimate, Rejection, Report, residuals
from manipgraph.estimators.observability import translate
from manipgraph.factor import Factor
from manipgraph.graph import Step, value_at, value_kind

COMPACT_SLOTS_PER_FACTOR = 50  # slots per live factor of the window before the smoother is rebuilt (_compact)


class FixedLagTracker:
    """A fixed-lag smoother with the estimators' ``update(step)`` / ``estimate()`` interface."""

    def __init__(self, lag: float, *, backend: Literal["incremental", "batch"] = "incremental",
                 persistent: Sequence[int] = (), relinearize_threshold: float = 1e-3,
                 relinearize_sigma: float = FIXED_LAG_RELINEARIZE_SIGMA,
                 linearize_python: Literal["tracker", "gtsam"] = "tracker",
                 on_bad_factor: BadFactorPolicy = "reject"):
        """``relinearize_threshold`` is GTSAM's for the built-in factors.  With the incremental backend a Python
        factor enters as its linearisation (``gtsam.LinearContainerFactor``, moved to first order in C++) and is
        linearised again by the tracker once its variables have moved by more than ``relinearize_sigma`` σ of
        what it observes (:func:`~manipgraph.estimators.contract.whitened_shift`): inside the smoother every
        update would re-evaluate every Python factor of the window (several times the cost of a step,
        docs/estimators.md); ``linearize_python="gtsam"`` leaves them inside it."""
        if linearize_python not in ("tracker", "gtsam"):
            raise ConfigError(f"linearize_python: must be 'tracker' or 'gtsam', got {linearize_python!r}")
        if not (np.isfinite(relinearize_sigma) and relinearize_sigma >= 0):
            raise ConfigError(f"relinearize_sigma: must be a number ≥ 0, got {relinearize_sigma!r}")
        if not (np.isfinite(lag) and lag > 0):
            raise ConfigError(f"lag: must be a positive number of seconds, got {lag!r}")
        if backend == "incremental":
            params = gtsam.ISAM2Params()
            params.setRelinearizeThreshold(relinearize_threshold)
            params.relinearizeSkip = 1
            self._params = params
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
        self._admission = Admission(on_bad_factor)  # the bad-factor policy (manipgraph.estimators.contract)
        self.rejected: list[Rejection] = self._admission.rejected
        self._last_stamp: float | None = None
        self._history: list[Factor] = []  # every accepted factor, for smooth()
        self._history_initial: dict[int, object] = {}  # every variable's initial value
        self._left: dict[int, object] = {}  # marginalised key → its estimate when it left the window
        self._sigma = float(relinearize_sigma)
        self._proxy = linearize_python == "tracker"
        self._linearised: dict[int, _Proxy] = {}  # slot in the smoother → a Python factor held as its linearisation
        self._step = 0
        self._revision = 0
        self._slots = 0  # factor slots of the incremental smoother, live or emptied by marginalisation

    def update(self, step: Step) -> Estimate:
        step = check_step(step, "FixedLagTracker.update")
        if step.stamp is None:
            raise MeasurementError("stamp: a fixed-lag tracker needs Step(stamp=seconds) for every step")
        if self._last_stamp is not None and float(step.stamp) < self._last_stamp:
            raise MeasurementError(f"stamp: {float(step.stamp)} s is older than the previous step's "
                                   f"{self._last_stamp} s; "
                                   "a fixed-lag tracker takes steps in time order (nothing of this step was added)")
        Admission.new_values(step, lambda k: k in self._kinds)
        theta = gtsam.Values()
        for k, v in step.values.items():
            theta.insert(k, v)
        for k in {k for f in step.factors for k in f.keys}:
            if k in self._window and not theta.exists(k):
                theta.insert(k, calculate_estimate(self._smoother, k, self._kinds[k]))
        kinds = ChainMap({k: value_kind(v) for k, v in step.values.items()}, self._kinds)  # no copy of the history
        accepted = []
        for f in step.factors:
            reason = Admission.unknown_key(f, theta.exists, lambda k: k in self._kinds,
                                           f" (it left the {self.lag} s window)")
            if reason is None and not (self._proxied() and isinstance(f.factor, gtsam.CustomFactor)):
                reason = Admission.evaluate(f, theta, kinds)  # a Python factor is checked once, by its linearisation
            if self._admission.verdict(self._step, f, reason):
                accepted.append(f)
        horizon = float(step.stamp) - self.lag
        for k, stamp in self._window.items():  # leaving the window with this update: keep their last estimate
            if stamp < horizon and k not in self.persistent:
                self._left[k] = calculate_estimate(self._smoother, k, self._kinds[k])
        proxied = self._proxied()
        entries = [self._insertion(f, theta, kinds) if proxied else f.factor for f in accepted]
        keep = [(f, e) for f, e in zip(accepted, entries)
                if not isinstance(e, str) or self._admission.verdict(self._step, f, e)]
        accepted = [f for f, _ in keep]
        swaps = self._moved(kinds) if proxied else []
        items = [e for _, e in keep] + [p for _, p in swaps]
        try:
            graph, new, stamps = self._update_args(step, accepted, [e.inserted if isinstance(e, _Proxy) else e
                                                                    for e in items])
            self._smoother.update(graph, new, stamps, [slot for slot, _ in swaps])
            if proxied:
                self._hold(items, [slot for slot, _ in swaps])
            if self.backend == "incremental":
                self._slots += graph.size()
        except UPDATE_ERRORS as exc:
            if self.backend != "incremental":
                raise translate(exc, f"fixed-lag (batch) update at step {self._step}") from None
            self._linearised.clear()
            accepted = self._fall_back(exc, step, accepted, theta)
        used = {k for f in accepted for k in f.keys}
        self._kinds.update({k: value_kind(v) for k, v in step.values.items() if k in used})
        self._initial.update({k: v for k, v in step.values.items() if k in used})
        self._window.update(self._stamps(step, used))
        self._history += accepted
        self._history_initial.update({k: v for k, v in step.values.items() if k in used})
        self._window = {k: s for k, s in self._window.items() if s >= horizon or k in self.persistent}
        self._initial = {k: v for k, v in self._initial.items() if k in self._window}
        self._recent = [f for f in self._recent + accepted if all(k in self._window for k in f.keys)]
        self._linearised = {i: p for i, p in self._linearised.items() if all(k in self._window for k in p.factor.keys)}
        if self.backend == "incremental" and self._slots > COMPACT_SLOTS_PER_FACTOR * max(len(self._recent), 1):
            self._compact()
        self._step += 1
        self._revision += 1
        self._last_stamp = float(step.stamp)
        return self.estimate()

    def smooth(self, smoother: BatchSmoother | None = None) -> Estimate:
        """The full smoother on demand: every accepted factor of the sequence solved as one batch problem
        (``smoother``, default :class:`BatchSmoother()`), started from the tracker's estimates — the window's
        current ones and, for a marginalised variable, its estimate when it left the window.  The tracker
        itself is unchanged; this costs one batch solve of the whole history."""
        start = {k: calculate_estimate(self._smoother, k, self._kinds[k]) if k in self._window else self._left[k]
                 for k in self._history_initial}
        return smooth_history(self._history, self._history_initial, start, smoother)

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

        return Estimate(list(kinds), kinds, value=lambda k: calculate_estimate(smoother, k, kinds[k]),
                        covariance=covariance, joint=joint, report=report, fresh=lambda: self._revision == revision)

    # ------------------------------------------------------------------ internals
    def _stamps(self, step: Step, used: set[int]) -> dict[int, float]:
        stamps = {k: float(step.stamp) for k in step.values if k in used}
        stamps.update({k: float(step.stamp) for k in self.persistent if k in self._window or k in stamps})
        return stamps

    def _proxied(self) -> bool:
        """Whether the tracker linearises the Python factors (incremental backend, ``linearize_python="tracker"``)."""
        return self._proxy and self.backend == "incremental"

    def _insertion(self, f: Factor, theta: gtsam.Values, kinds: dict[int, str]):
        """What the incremental smoother gets for ``f``: a built-in factor itself, a Python factor as its checked
        linearisation at ``theta`` (:class:`_Proxy`), or the reason that linearisation failed."""
        if not isinstance(f.factor, gtsam.CustomFactor):
            return f.factor
        point = gtsam.Values()
        for k in f.keys:
            point.insert(k, value_at(theta, k, kinds[k]))
        linear, A, reason = Admission.linearize(f, point)
        return reason if reason is not None else _Proxy.at(f, linear, A, point, kinds)

    def _moved(self, kinds: dict[int, str]) -> list[tuple[int, _Proxy]]:
        """``(slot, fresh linearisation)`` of each held Python factor whose variables have moved by more than
        ``relinearize_sigma`` of its own σ since it was linearised."""
        out = []
        for slot, p in self._linearised.items():
            current = tuple(calculate_estimate(self._smoother, k, kinds[k]) for k in p.factor.keys)
            if whitened_shift(p.A, p.linpoint, current) <= self._sigma:
                continue
            point = gtsam.Values()
            for k, v in zip(p.factor.keys, current):
                point.insert(k, v)
            linear, A, reason = Admission.linearize(p.factor, point)
            if reason is None:
                out.append((slot, _Proxy.at(p.factor, linear, A, point, kinds)))
            else:  # keeps its last linearisation; reported (or raised) by the policy
                self._admission.verdict(self._step, p.factor, f"relinearisation failed, kept its last "
                                                              f"linearisation: {reason}")
        return out

    def _hold(self, items: list, removed: list[int]) -> None:
        """Record the smoother slots of the Python factors' linearisations just inserted."""
        for slot in removed:
            self._linearised.pop(slot)
        for e, slot in zip(items, self._smoother.getISAM2Result().getNewFactorsIndices()):
            if isinstance(e, _Proxy):
                self._linearised[slot] = e

    def _update_args(self, step: Step, accepted: list[Factor], inserted: list | None = None):
        """``(factors, new values, stamps)`` of one smoother update with the step's accepted factors (or what is
        ``inserted`` for them)."""
        graph = gtsam.NonlinearFactorGraph()
        for g in ([f.factor for f in accepted] if inserted is None else inserted):
            graph.add(g)
        used = {k for f in accepted for k in f.keys}
        new = gtsam.Values()
        for k, v in step.values.items():
            if k in used:
                new.insert(k, v)
        return graph, new, self._stamps(step, used)

    def _compact(self) -> None:
        """Rebuild the incremental smoother from the factors it still holds.

        iSAM2 never reuses the slot of a factor it has marginalised away, and parts of its update walk every
        slot, so without this a step's cost grows with the length of the sequence (measured in
        docs/estimators.md).  The held factors — the window's own and the
        linear priors that marginalisation left on it — are inserted into a fresh smoother at the old one's
        linearisation point with the old stamps: the same linear system, so the same estimate, in a compact
        slot array.  Each rebuild eliminates one window; it runs once the slots outnumber the window's
        factors ``COMPACT_SLOTS_PER_FACTOR`` to one, so its cost per step stays bounded."""
        held, graph, slots = self._smoother.getFactors(), gtsam.NonlinearFactorGraph(), []
        for i in range(held.size()):
            if held.exists(i):
                graph.add(held.at(i))
                slots.append(i)
        fresh = gtsam.IncrementalFixedLagSmoother(self.lag, self._params)
        fresh.update(graph, self._smoother.getLinearizationPoint(), self._smoother.timestamps())
        moved = dict(zip(slots, fresh.getISAM2Result().getNewFactorsIndices()))
        self._linearised = {moved[slot]: p for slot, p in self._linearised.items()}
        self._smoother, self._slots = fresh, graph.size()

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
            except UPDATE_ERRORS as again:
                failing = [f for f in accepted if Admission.evaluate(f, theta, self._kinds) is not None]
                if not failing:
                    raise translate(again, f"fixed-lag (batch fallback) update at step {self._step}") from None
                for f in failing:
                    self._admission.verdict(self._step, f, "evaluation failed inside the smoother update and again "
                                                           "after the fallback to the batch smoother")
                accepted = [f for f in accepted if f not in failing]


@dataclass(frozen=True)
class _Proxy:
    """A Python factor held by the smoother as its linearisation at ``linpoint`` (whitened Jacobian ``A``)."""

    factor: Factor
    inserted: gtsam.LinearContainerFactor
    linpoint: tuple
    A: np.ndarray

    @staticmethod
    def at(f: Factor, linear: gtsam.GaussianFactor, A: np.ndarray, point: gtsam.Values,
           kinds: dict[int, str]) -> _Proxy:
        linpoint = tuple(value_at(point, k, kinds[k]) for k in f.keys)
        return _Proxy(f, gtsam.LinearContainerFactor(linear, point), linpoint, A)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
