"""Online tracking with iSAM2 (Kaess et al., "iSAM2: Incremental smoothing and mapping using the Bayes tree").

One :meth:`IncrementalTracker.update` per manipulation step or sensor frame.
Every factor is validated in Python before it reaches ``ISAM2.update`` — its
keys exist or are being inserted, its error is finite at the linearisation
point, its whitened Jacobian has one row per residual and one column per
tangent dimension and is finite — and a factor that fails is rejected and
reported (:class:`~manipgraph.estimators.estimate.Rejection`) while the step
goes on without it.

An iSAM2 object is corrupt after an exception inside ``update``
(ENGINE_NOTES).  The tracker therefore keeps every accepted factor and every
initial value; if GTSAM raises anyway it rebuilds a fresh iSAM2 from them and
retries the step: after an "Indeterminate linear system" the step's
variables are checked for unobserved directions, which get a weak prior and
are reported, a factor whose
evaluation now fails is rejected.  The tracker keeps running either way.
"""

from __future__ import annotations

import gtsam
import numpy as np

from manipgraph.errors import ConfigError, EstimationError
from manipgraph.estimators.estimate import Estimate, Rejection, Report, residuals
from manipgraph.estimators.observability import (Unobserved, find_unobserved, indeterminate_key, tangent_dim,
                                                 translate, weak_prior)
from manipgraph.factors.base import Factor
from manipgraph.graph import Step, key_name, value_at, value_kind


class IncrementalTracker:
    """iSAM2 over a growing graph; ``update(step)`` per step, ``estimate()`` any time."""

    def __init__(self, *, relinearize_threshold: float = 0.01, relinearize_skip: int = 1,
                 wildfire_threshold: float = 0.001):
        """``relinearize_threshold`` / ``wildfire_threshold`` 0 make every update exact Gauss–Newton
        (then :meth:`refine` converges to the batch solution)."""
        if not (np.isfinite(relinearize_threshold) and relinearize_threshold >= 0):
            raise ConfigError(f"relinearize_threshold: must be ≥ 0, got {relinearize_threshold}")
        if not (isinstance(relinearize_skip, int) and relinearize_skip >= 1):
            raise ConfigError(f"relinearize_skip: must be an int ≥ 1, got {relinearize_skip!r}")
        self._params = gtsam.ISAM2Params()
        self._params.setRelinearizeThreshold(relinearize_threshold)
        self._params.relinearizeSkip = relinearize_skip
        gn = gtsam.ISAM2GaussNewtonParams()
        gn.setWildfireThreshold(wildfire_threshold)
        self._params.setOptimizationParams(gn)
        self._isam = gtsam.ISAM2(self._params)
        self._factors: list[Factor] = []  # accepted, in iSAM2 order (weak priors included)
        self._initial = gtsam.Values()  # initial value of every inserted variable
        self._kinds: dict[int, str] = {}
        self.rejected: list[Rejection] = []
        self.unobserved: list[Unobserved] = []
        self.rebuilds = 0
        self._step = 0
        self._revision = 0

    # ------------------------------------------------------------------ interface
    def update(self, step: Step) -> Estimate:
        """Validate and add one step's factors and new variables; returns the current estimate."""
        new_values = gtsam.Values()
        for key, value in step.values.items():
            if self._initial.exists(key):
                raise EstimationError(f"{key_name(key)} is already a variable of the tracker; a step inserts only new variables")
            new_values.insert(key, value)
        pending = {k: value_kind(v) for k, v in step.values.items()}
        theta = self._validation_point(step)
        accepted = [f for f in step.factors if self._accept(f, theta, pending)]
        used = {k for f in accepted for k in f.keys}
        for key in list(step.values):
            if key not in used:  # iSAM2 refuses values no factor uses: drop them with the reason
                new_values.erase(key)
                self.rejected.append(Rejection(self._step, "value", (key,), "no accepted factor uses this variable"))
        self._add(accepted, new_values, {k: kind for k, kind in pending.items() if k in used})
        self._step += 1
        return self.estimate()

    def refine(self, iterations: int = 10, tol: float = 1e-10) -> Estimate:
        """Relinearise everything and iterate until the update changes no variable by more than ``tol``."""
        for _ in range(iterations):
            self._isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), [], None, None, None, True)
            delta = np.asarray(self._isam.getDelta().vector())
            if delta.size == 0 or float(np.max(np.abs(delta))) < tol:
                break
        self._revision += 1
        return self.estimate()

    def estimate(self) -> Estimate:
        revision = self._revision
        isam, kinds = self._isam, self._kinds  # held, not copied: a stale estimate refuses to answer

        def report() -> Report:
            values = isam.calculateEstimate()
            return Report(residuals(self._factors, values), tuple(self.unobserved), tuple(self.rejected),
                          {"method": "isam2", "steps": self._step, "rebuilds": self.rebuilds})

        return Estimate(kinds, kinds,
                        value=lambda k: getattr(isam, f"calculateEstimate{kinds[k]}")(k),
                        covariance=lambda k: isam.marginalCovariance(k),
                        joint=lambda keys: isam.jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix(),
                        report=report, fresh=lambda: self._revision == revision)

    # ------------------------------------------------------------------ internals
    def _validation_point(self, step: Step) -> gtsam.Values:
        """The step's new values plus the current estimate of the tracked keys its factors use
        (only those: the cost of a step must not grow with the length of the sequence)."""
        theta = gtsam.Values()
        for k, v in step.values.items():
            theta.insert(k, v)
        for k in {k for f in step.factors for k in f.keys}:
            if k in self._kinds and not theta.exists(k):
                theta.insert(k, getattr(self._isam, f"calculateEstimate{self._kinds[k]}")(k))
        return theta

    def _current_point(self, new_values: gtsam.Values) -> gtsam.Values:
        theta = gtsam.Values(self._isam.getLinearizationPoint()) if self._factors else gtsam.Values()
        theta.insert(new_values)
        return theta

    def _accept(self, f: Factor, theta: gtsam.Values, pending: dict[int, str]) -> bool:
        reason = self._check(f, theta, pending)
        if reason is not None:
            self.rejected.append(Rejection(self._step, f.family, f.keys, reason))
        return reason is None

    def _check(self, f: Factor, theta: gtsam.Values, pending: dict[int, str]) -> str | None:
        missing = [k for k in f.keys if not theta.exists(k)]
        if missing:
            return f"{key_name(missing[0])} is neither a tracked variable nor inserted by this step"
        try:
            err = f.factor.error(theta)
            if not np.isfinite(err):
                return "non-finite error at the linearisation point (a measurement holds NaN or inf)"
            A, b = f.factor.linearize(theta).jacobian()
        except (RuntimeError, ValueError, ArithmeticError) as exc:
            return f"evaluation failed: {exc}"
        cols = 0
        for k in f.keys:
            kind = pending.get(k) or self._kinds[k]
            cols += tangent_dim(kind, theta.atVector(k) if kind == "Vector" else None)
        if A.shape != (f.factor.dim(), cols):
            return f"whitened Jacobian has shape {A.shape}, expected ({f.factor.dim()}, {cols})"
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            return "non-finite Jacobian or residual at the linearisation point"
        return None

    def _add(self, factors: list[Factor], new_values: gtsam.Values, kinds: dict[int, str]) -> None:
        for attempt in range(3):
            graph = gtsam.NonlinearFactorGraph()
            for f in factors:
                graph.add(f.factor)
            try:
                self._isam.update(graph, new_values)
                break
            except (RuntimeError, ValueError, ArithmeticError) as exc:
                self._rebuild()
                factors = self._recover(exc, factors, new_values, kinds, attempt)
        else:  # three rebuilds did not get the step in: the tracker keeps its pre-step state
            self.rejected += [Rejection(self._step, f.family, f.keys, "iSAM2 kept failing on this step") for f in factors]
            return
        self._factors += factors
        self._initial.insert(new_values)
        self._kinds.update(kinds)
        self._revision += 1

    def _recover(self, exc, factors, new_values, kinds, attempt) -> list[Factor]:
        """After a rebuild: what to retry the step with."""
        key = indeterminate_key(exc)
        if key is not None and attempt < 2:
            # The key GTSAM names depends on its elimination order; look at the whole step.
            theta = self._current_point(new_values)
            graph = gtsam.NonlinearFactorGraph()
            for f in self._factors + factors:
                graph.add(f.factor)
            all_kinds = {**self._kinds, **kinds}
            found = find_unobserved(graph, theta, all_kinds, keys=sorted(set(kinds) | {key}))
            if not found:
                raise translate(exc, f"iSAM2 update at step {self._step}") from None
            self.unobserved += found
            return factors + [Factor("weak_prior", weak_prior(u.key, all_kinds[u.key], value_at(theta, u.key, all_kinds[u.key])))
                              for u in found]
        theta = self._current_point(new_values)
        keep = []
        for f in factors:
            try:
                f.factor.linearize(theta)
                keep.append(f)
            except (RuntimeError, ValueError, ArithmeticError) as fexc:
                self.rejected.append(Rejection(self._step, f.family, f.keys, f"GTSAM raised inside update: {fexc}"))
        if len(keep) == len(factors) and attempt == 2:
            raise translate(exc, f"iSAM2 update at step {self._step}") from None
        return keep

    def _rebuild(self) -> None:
        """A fresh iSAM2 from the kept factors and initial values (the old object is corrupt)."""
        self.rebuilds += 1
        self._isam = gtsam.ISAM2(self._params)
        if self._factors:
            graph = gtsam.NonlinearFactorGraph()
            for f in self._factors:
                graph.add(f.factor)
            self._isam.update(graph, self._initial)
            self.refine()
