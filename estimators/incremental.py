"""Online tracking with iSAM2 (Kaess et al., "iSAM2: Incremental smoothing and mapping using the Bayes tree").

One :meth:`IncrementalTracker.update` per manipulation step or sensor frame.

**Validation.**  Every factor is checked in Python before it reaches
``ISAM2.update``, once, by the estimators' one bad-factor policy
(:mod:`manipgraph.estimators.contract`): its keys exist or are inserted by
the step, its values have the type it expects, a Python factor
(``gtsam.CustomFactor``) linearises at the step's linearisation point to a
finite whitened system with one Jacobian column per tangent dimension, a
built-in factor's error is finite there.  A factor that fails is rejected
and reported (:class:`~manipgraph.estimators.estimate.Rejection`) while the
step goes on without it, or raises with ``on_bad_factor="raise"``.

**Python factors are linearised by the tracker** (``linearize_python="tracker"``).
pybind11 hands a CustomFactor's callback a *copy* of the Values it is
evaluated at, and iSAM2 evaluates factors at its whole linearisation point:
every (re)linearisation of a Python factor inside iSAM2 copies every variable
of the sequence, and the per-step cost grows with its length (the row
"Python factors by the tracker" of ``benchmarks/bench_estimators.py`` measures the
difference).  The tracker therefore gives iSAM2 each
Python factor as a ``gtsam.LinearContainerFactor`` — the factor's whitened
linearisation, evaluated on a Values that holds only its own keys — which
iSAM2 moves to first order in C++.  After every update the tracker looks at
the Python factors on the variables iSAM2 just re-eliminated or relinearised
(``ISAM2Result.getMarkedKeys``); those whose variables have moved by more
than ``relinearize_sigma`` of the factor's own σ from where they were
linearised (:func:`~manipgraph.estimators.contract.whitened_shift`: the move
weighed by the information the factor carries, per variable and direction —
a tactile patch that resolves 20 µm is relinearised after a few µm, a loose
factor after millimetres) are linearised again at the current estimate and swapped in with the next update (every
``python_relinearize_skip`` updates; iSAM2 checks its built-in factors every
``relinearize_skip``).  :meth:`refine` swaps at once and iterates.
``linearize_python="gtsam"`` leaves the CustomFactors inside iSAM2 (plain
iSAM2; its per-step cost grows with the sequence).

**Cost.**  The Python side of a step is O(1): the estimate is read only for
the keys a step touches (``calculateEstimate<Kind>(key)``), nothing of the
sequence is copied, and a factor is evaluated once at validation plus once
per relinearisation.  What still grows is inside GTSAM 4.3's
``ISAM2::update``: the temporary Bayes tree of the re-eliminated top is
destroyed by a breadth-first walk that also visits every orphaned subtree
below it (``BayesTree::~BayesTree``, GTSAM PR 1441), i.e. the whole tree, at
every update (under ``perf`` the largest single symbol at several thousand
steps), and a relinearisation of an old variable re-eliminates the path from
it to the root, so the median step and the relinearising updates (every
``relinearize_skip``-th) grow with the sequence; a pure-GTSAM pose chain shows
the same growth (measured in ``benchmarks/bench_estimators.py`` and
``docs/estimators.md``).  For bounded latency over long
sequences use :class:`~manipgraph.estimators.fixed_lag.FixedLagTracker`.

**Failures.**  An iSAM2 object is corrupt after an exception inside
``update`` (docs/engine-notes.md).  The tracker therefore keeps every accepted factor
and every initial value; if GTSAM raises anyway it rebuilds a fresh iSAM2
from them and retries the step: after an "Indeterminate linear system" the
step's variables are checked for unobserved directions, which get a weak
prior and are reported; a factor whose evaluation now fails is rejected.  A
Python factor whose relinearisation fails is removed and reported.  The
tracker keeps running either way.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import gtsam
import numpy as np

from manipgraph.errors import ConfigError
from manipgraph.estimators.batch import BatchSmoother, smooth_history
from manipgraph.estimators.contract import (
    RELINEARIZE_SIGMA,
    UPDATE_ERRORS,
    Admission,
    BadFactorPolicy,
    calculate_estimate,
    check_step,
    whitened_shift,
)
from manipgraph.estimators.estimate import (
    Estimate,
    Rejection,
    Report,
    cost_warning,
    degrees_of_freedom,
    diagnoses,
    residuals,
)
from manipgraph.estimators.observability import Unobserved, find_unobserved, indeterminate_key, translate, weak_prior
from manipgraph.factor import Factor
from manipgraph.graph import Step, value_at, value_kind


@dataclass
class _Held:
    """An accepted factor: as the user gave it, and what iSAM2 holds for it."""

    factor: Factor
    inserted: gtsam.NonlinearFactor  # the factor itself, or its linearisation (a LinearContainerFactor)
    linpoint: tuple | None = None  # values of its keys where ``inserted`` was linearised; None: iSAM2 linearises it
    A: np.ndarray | None = None  # whitened Jacobian of that linearisation
    slot: int = -1  # index among iSAM2's factors


class _Points:
    """Values of a few keys, each small ``gtsam.Values`` built once per key set (an ``insert`` is slow from
    Python: pybind11 tries its overloads in turn)."""

    def __init__(self, value_of: Callable[[int], object]):
        self._value_of = value_of
        self._values: dict[int, object] = {}
        self._sets: dict[tuple[int, ...], gtsam.Values] = {}

    def value(self, key: int):
        if key not in self._values:
            self._values[key] = self._value_of(key)
        return self._values[key]

    def of(self, keys: tuple[int, ...]) -> gtsam.Values:
        if keys not in self._sets:
            values = gtsam.Values()
            for k in keys:
                values.insert(k, self.value(k))
            self._sets[keys] = values
        return self._sets[keys]


def _threshold_pair(value) -> np.ndarray:
    """``relinearize_threshold`` as ``[rotation, translation]``."""
    try:
        t = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        t = np.full(3, np.nan)
    if t.ndim > 1 or t.size not in (1, 2) or not np.all(np.isfinite(t) & (t >= 0)):
        raise ConfigError("relinearize_threshold: must be a value ≥ 0 or a (rotation rad, translation m) pair "
                          f"of them, got {value!r}")
    return np.broadcast_to(t.ravel(), (2,))


class IncrementalTracker:
    """iSAM2 over a growing graph; ``update(step)`` per step, ``estimate()`` any time."""

    def __init__(self, *, relinearize_threshold: float | tuple[float, float] = (0.05, 0.01), relinearize_skip: int = 10,
                 python_relinearize_skip: int = 1, wildfire_threshold: float = 0.001,
                 partial_relinearization_check: bool = True, linearize_python: Literal["tracker", "gtsam"] = "tracker",
                 relinearize_sigma: float = RELINEARIZE_SIGMA, on_bad_factor: BadFactorPolicy = "reject",
                 step_iterations: int = 3):
        """``relinearize_sigma`` (default 0.1) is how far, in σ of what a Python factor observes, its variables
        may move before the tracker linearises it again (module docstring); 0 relinearises every factor iSAM2
        marked.  ``relinearize_threshold`` is iSAM2's own for the built-in factors (one value for every tangent
        component or a ``(rotation rad, translation m)`` pair, of which iSAM2 takes the smaller).
        ``relinearize_skip`` is the number of updates between iSAM2's own relinearisation checks
        (``ISAM2Params.relinearizeSkip``; GTSAM's default 10, as in the iSAM2 paper's experiments): a check
        relinearises every built-in factor on a variable beyond the threshold and re-eliminates the tree from
        there to the root, so checking at every update multiplies iSAM2's share of a step.
        ``python_relinearize_skip`` is the same period for the tracker's check of its linearised
        Python factors (default every update: it looks only at the variables iSAM2 just touched, and a
        check that waits 10 updates gathers them into one step that costs several plain ones).
        ``relinearize_sigma`` / ``relinearize_threshold`` / ``wildfire_threshold`` 0 make every update exact
        Gauss–Newton (then :meth:`refine` converges to the batch solution; with the defaults it ends within
        a small fraction of σ of it, the wildfire threshold's partial back-substitution; docs/estimators.md).
        ``partial_relinearization_check`` (default on) looks for
        variables to relinearise only from the root of the Bayes tree down while they exceed the threshold
        (``ISAM2Params.enablePartialRelinearizationCheck``) instead of over all of them: the full check visits
        every variable of the sequence (a cost that grows with its length); the partial
        one can miss a variable below a clique that did not move, which the next check or :meth:`refine`
        (threshold 0: every clique) picks up.  ``step_iterations`` is how many more iSAM2 updates a step may
        take while its check finds Python factors to linearise again: each swaps them in at once (one more
        Gauss–Newton step) instead of at the next step, so the estimate returned after a slip, a regrasp or
        the first step is already the converged one (a step whose factors stayed linear takes none).  The
        default 3 is what the in-hand Monte Carlo needs for honest online covariances
        (``docs/inhand-monte-carlo.md`` measures both); 0 leaves the swaps for the
        next step, as plain iSAM2 does."""
        threshold = _threshold_pair(relinearize_threshold)
        sigma_ok = isinstance(relinearize_sigma, (int, float)) and np.isfinite(relinearize_sigma)
        if not (sigma_ok and relinearize_sigma >= 0):
            raise ConfigError(f"relinearize_sigma: must be a number ≥ 0, got {relinearize_sigma!r}")
        skips = (("relinearize_skip", relinearize_skip), ("python_relinearize_skip", python_relinearize_skip))
        for name, skip in skips:
            if isinstance(skip, bool) or not (isinstance(skip, int) and skip >= 1):
                raise ConfigError(f"{name}: must be an int ≥ 1, got {skip!r}")
        if linearize_python not in ("tracker", "gtsam"):
            raise ConfigError(f"linearize_python: must be 'tracker' or 'gtsam', got {linearize_python!r}")
        self._params = gtsam.ISAM2Params()
        self._params.setRelinearizeThreshold(float(threshold.min()))
        self._params.relinearizeSkip = relinearize_skip
        self._params.enablePartialRelinearizationCheck = bool(partial_relinearization_check)
        gn = gtsam.ISAM2GaussNewtonParams()
        gn.setWildfireThreshold(wildfire_threshold)
        self._params.setOptimizationParams(gn)
        if not (isinstance(step_iterations, (int, np.integer)) and step_iterations >= 0):
            raise ConfigError(f"step_iterations: must be an int ≥ 0, got {step_iterations!r}")
        self._sigma, self._skip = float(relinearize_sigma), python_relinearize_skip
        self._step_iterations = int(step_iterations)
        self._proxy = linearize_python == "tracker"
        self._isam = gtsam.ISAM2(self._params)
        self._held: dict[int, _Held] = {}  # accepted factors (weak priors included), in insertion order
        self._next_id = 0
        self._by_key: dict[int, set[int]] = {}  # key → ids of the held linearised Python factors on it
        # relinearised factors, swapped in at the next update
        self._swaps: dict[int, tuple[gtsam.NonlinearFactor, tuple, np.ndarray]] = {}
        self._drops: set[int] = set()  # failed to relinearise: removed with the next update
        self._marked: set[int] = set()  # keys iSAM2 marked since the last relinearisation check
        self._initial = gtsam.Values()  # initial value of every inserted variable
        self._kinds: dict[int, str] = {}
        self._admission = Admission(on_bad_factor)  # the bad-factor policy (manipgraph.estimators.contract)
        self.rejected: list[Rejection] = self._admission.rejected
        self.unobserved: list[Unobserved] = []
        self.rebuilds = 0  # fresh iSAM2 objects built after a failed update (see Failures above)
        self.relinearized_variables = 0  # variables iSAM2 relinearised, over all updates
        self.relinearized_factors = 0  # linearised Python factors the tracker linearised again
        self._step = 0
        self._updates = 0
        self._revision = 0

    # ------------------------------------------------------------------ interface
    def update(self, step: Step) -> Estimate:
        """Validate and add one step's factors and new variables; returns the current estimate."""
        step = check_step(step, "IncrementalTracker.update")
        Admission.new_values(step, self._initial.exists)
        new_values = gtsam.Values()
        for key, value in step.values.items():
            new_values.insert(key, value)
        pending = {k: value_kind(v) for k, v in step.values.items()}
        points = _Points(lambda k: step.values[k] if k in step.values else self._estimate_of(k))
        accepted = []
        for f in step.factors:
            held = self._admit(f, points, step.values)
            if held is not None:
                accepted.append(held)
        used = {k for h in accepted for k in h.factor.keys}
        for key in step.values:
            if key not in used:  # iSAM2 refuses values no factor uses: drop them with the reason
                new_values.erase(key)
                self.rejected.append(Rejection(self._step, "value", (key,), "no accepted factor uses this variable"))
        self._add(accepted, new_values, {k: kind for k, kind in pending.items() if k in used})
        self._step += 1
        return self.estimate()

    def refine(self, iterations: int = 10, tol: float = 1e-10) -> Estimate:
        """Relinearise every Python factor that moved by more than ``tol`` σ (whitened) and every built-in one,
        and iterate until the update changes no variable by more than ``tol``."""
        for _ in range(iterations):
            estimate = self._isam.calculateEstimate()
            stale = self._relinearize(self._proxies(), tol, estimate)
            self._run_update([], gtsam.Values(), force_relinearize=True)
            delta = np.asarray(self._isam.getDelta().vector())
            if not stale and (delta.size == 0 or float(np.max(np.abs(delta))) < tol):
                break
        self._marked.clear()  # every linearised Python factor was just checked
        self._revision += 1
        return self.estimate()

    def smooth(self, smoother: BatchSmoother | None = None) -> Estimate:
        """Every accepted factor so far solved as one batch problem (``smoother``, default :class:`BatchSmoother()`),
        started from the tracker's estimates; the tracker itself is unchanged (:meth:`refine` iterates iSAM2
        itself instead)."""
        start = {k: self._estimate_of(k) for k in self._kinds}
        initial = {k: value_at(self._initial, k, kind) for k, kind in self._kinds.items()}
        return smooth_history([h.factor for h in self._held.values()], initial, start, smoother)

    def estimate(self) -> Estimate:
        revision = self._revision
        isam, kinds = self._isam, self._kinds  # held, not copied: a stale estimate refuses to answer

        def report() -> Report:
            values = isam.calculateEstimate()
            families = residuals([h.factor for h in self._held.values()], values)
            measured = [h.factor for h in self._held.values() if h.factor.family != "weak_prior"]
            more = "" if self._step_iterations >= 10 else f", or raise step_iterations (now {self._step_iterations})"
            far = cost_warning(sum(r.chi2 for fam, r in families.items() if fam != "weak_prior"),
                               degrees_of_freedom(measured, kinds, values, self.unobserved),
                               f"call tracker.refine() to iterate to convergence{more}")
            return Report(families, tuple(self.unobserved),
                          tuple(self.rejected), {"method": "isam2", "steps": self._step, "rebuilds": self.rebuilds,
                                                 "relinearized_variables": self.relinearized_variables,
                                                 "relinearized_factors": self.relinearized_factors,
                                                 "linearize_python": "tracker" if self._proxy else "gtsam"},
                          ((far,) if far else ()) + diagnoses([h.factor for h in self._held.values()], values))

        return Estimate(kinds, kinds,
                        value=lambda k: calculate_estimate(isam, k, kinds[k]),
                        covariance=lambda k: isam.marginalCovariance(k),
                        joint=lambda keys: isam.jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix(),
                        report=report, fresh=lambda: self._revision == revision)

    # ------------------------------------------------------------------ validation
    def _estimate_of(self, key: int):
        """The current estimate of one tracked variable (O(1): never the whole estimate)."""
        return calculate_estimate(self._isam, key, self._kinds[key])

    def _admit(self, f: Factor, points: _Points, new: dict) -> _Held | None:
        """The factor ready for iSAM2, or None (rejected, with the reason recorded); ``points`` holds the
        step's new values and the current estimate of the tracked keys."""
        reason = Admission.unknown_key(f, lambda k: k in new or k in self._kinds)
        if reason is not None:
            return self._reject(f, reason)
        point = points.of(f.keys)
        kinds = {k: value_kind(new[k]) if k in new else self._kinds[k] for k in f.keys}
        if not isinstance(f.factor, gtsam.CustomFactor):
            reason = Admission.evaluate(f, point, kinds)
            return self._reject(f, reason) if reason is not None else _Held(f, f.factor)
        linear, A, reason = Admission.linearize(f, point)  # evaluated once: its residual and Jacobian are checked
        if reason is not None:
            return self._reject(f, reason)
        if self._proxy:
            return _Held(f, gtsam.LinearContainerFactor(linear, point), tuple(points.value(k) for k in f.keys), A)
        return _Held(f, f.factor)

    def _reject(self, f: Factor, reason: str) -> None:
        self._admission.verdict(self._step, f, reason)

    # ------------------------------------------------------------------ iSAM2
    def _add(self, accepted: list[_Held], new_values: gtsam.Values, kinds: dict[int, str]) -> None:
        for attempt in range(3):
            try:
                self._run_update(accepted, new_values)
                break
            except UPDATE_ERRORS as exc:
                self._rebuild()
                accepted = self._recover(exc, accepted, new_values, kinds, attempt)
        else:  # three rebuilds did not get the step in: the tracker keeps its pre-step state
            for h in accepted:
                self._reject(h.factor, "iSAM2 kept failing on this step")
            return
        self._initial.insert(new_values)
        self._kinds.update(kinds)
        self._revision += 1
        if self._proxy and self._updates % self._skip == 0:
            for iteration in range(self._step_iterations + 1):
                queued = self._relinearize({i for k in self._marked for i in self._by_key.get(k, ())}, self._sigma)
                self._marked.clear()
                if not queued or iteration == self._step_iterations:
                    break
                try:  # the fresh linearisations in now: one more Gauss–Newton step of this update
                    self._run_update([], gtsam.Values())
                except UPDATE_ERRORS:
                    self._rebuild()
                    break

    def _run_update(self, accepted: list[_Held], new_values: gtsam.Values, *, force_relinearize: bool = False) -> None:
        """One ``ISAM2.update`` with the step's factors and the pending swaps and removals; the tracker's
        bookkeeping changes only once it has succeeded."""
        swaps = list(self._swaps.items())
        graph = gtsam.NonlinearFactorGraph()
        for h in accepted:
            graph.add(h.inserted)
        for _, (factor, _, _) in swaps:
            graph.add(factor)
        remove = [self._held[i].slot for i, _ in swaps] + [self._held[i].slot for i in self._drops]
        result = self._isam.update(graph, new_values, remove, None, None, None, force_relinearize)
        slots = result.getNewFactorsIndices()
        for h, slot in zip(accepted, slots):
            h.slot = slot
            self._hold(h)
        for (i, (factor, point, A)), slot in zip(swaps, slots[len(accepted):]):
            self._held[i].inserted, self._held[i].linpoint, self._held[i].A, self._held[i].slot = factor, point, A, slot
        for i in self._drops:
            self._release(i)
        self._swaps.clear()
        self._drops.clear()
        self._updates += 1
        self.relinearized_variables += result.getVariablesRelinearized()
        if self._proxy:
            self._marked.update(result.getMarkedKeys())

    def _hold(self, h: _Held) -> None:
        i, self._next_id = self._next_id, self._next_id + 1
        self._held[i] = h
        if h.linpoint is not None:
            for k in h.factor.keys:
                self._by_key.setdefault(k, set()).add(i)

    def _release(self, i: int) -> None:
        h = self._held.pop(i)
        for k in h.factor.keys if h.linpoint is not None else ():
            self._by_key[k].discard(i)

    def _proxies(self) -> set[int]:
        return {i for i, h in self._held.items() if h.linpoint is not None}

    def _relinearize(self, ids, sigma: float, estimate: gtsam.Values | None = None) -> int:
        """Queue a fresh linearisation of each linearised Python factor in ``ids`` whose variables have moved by
        more than ``sigma`` of its own σ since it was linearised (:func:`whitened_shift`); returns how many."""
        points = _Points(self._estimate_of if estimate is None else lambda k: value_at(estimate, k, self._kinds[k]))
        queued = 0
        for i in ids:
            h = self._held[i]
            linpoint, A = self._swaps[i][1:] if i in self._swaps else (h.linpoint, h.A)
            at = tuple(points.value(k) for k in h.factor.keys)
            if sigma > 0 and whitened_shift(A, linpoint, at) <= sigma:
                continue  # (sigma 0: every factor iSAM2 marked is linearised again — exact Gauss–Newton)
            point = points.of(h.factor.keys)
            linear, A, reason = Admission.linearize(h.factor, point)
            if reason is None:
                self._swaps[i] = (gtsam.LinearContainerFactor(linear, point), at, A)
            else:
                self._swaps.pop(i, None)
                self._drops.add(i)
                self._reject(h.factor, f"relinearisation failed, factor removed: {reason}")
            queued += 1
        self.relinearized_factors += queued
        return queued

    def _current_point(self, new_values: gtsam.Values) -> gtsam.Values:
        theta = gtsam.Values(self._isam.getLinearizationPoint()) if self._held else gtsam.Values()
        theta.insert(new_values)
        return theta

    def _recover(self, exc, accepted: list[_Held], new_values, kinds, attempt) -> list[_Held]:
        """After a rebuild: what to retry the step with."""
        key = indeterminate_key(exc)
        if key is not None and attempt < 2:
            # The key GTSAM names depends on its elimination order; look at the whole step.
            theta = self._current_point(new_values)
            graph = gtsam.NonlinearFactorGraph()
            for h in list(self._held.values()) + accepted:
                graph.add(h.inserted)
            all_kinds = {**self._kinds, **kinds}
            found = find_unobserved(graph, theta, all_kinds, keys=sorted(set(kinds) | {key}))
            if not found:
                raise translate(exc, f"iSAM2 update at step {self._step}") from None
            self.unobserved += found
            priors = [Factor("weak_prior", weak_prior(u.key, all_kinds[u.key],
                                                      value_at(theta, u.key, all_kinds[u.key])))
                      for u in found]
            return accepted + [_Held(f, f.factor) for f in priors]
        theta = self._current_point(new_values)
        keep = []
        for h in accepted:
            try:
                h.factor.factor.linearize(theta)
                keep.append(h)
            except UPDATE_ERRORS as fexc:
                self._reject(h.factor, f"GTSAM raised inside update: {fexc}")
        if len(keep) == len(accepted) and attempt == 2:
            raise translate(exc, f"iSAM2 update at step {self._step}") from None
        return keep

    def _rebuild(self) -> None:
        """A fresh iSAM2 from the kept factors and initial values (the old object is corrupt)."""
        self.rebuilds += 1
        self._isam = gtsam.ISAM2(self._params)
        for i, (factor, point, A) in self._swaps.items():
            self._held[i].inserted, self._held[i].linpoint, self._held[i].A = factor, point, A
        for i in self._drops:
            self._release(i)
        self._swaps.clear()
        self._drops.clear()
        if self._held:
            graph = gtsam.NonlinearFactorGraph()
            for h in self._held.values():
                graph.add(h.inserted)
            slots = self._isam.update(graph, self._initial).getNewFactorsIndices()
            for h, slot in zip(self._held.values(), slots):
                h.slot = slot
            self.refine()
