"""Batch smoothing of a whole sequence: Levenberg–Marquardt, Gauss–Newton, Dogleg, or GNC.

The offline estimator of docs/architecture.md "Estimators": every factor of the graph is
optimised jointly, which is the smoothing baseline the online trackers and
the filters are compared against.  ``method="gnc"`` is graduated
non-convexity (Yang et al., "Graduated Non-Convexity for Robust Spatial
Perception", the schedule of ``gtsam.GncLMOptimizer``) with a truncated-least-squares
loss, for outlier-robust solves; families named in ``known_inliers`` (e.g.
kinematics) are never down-weighted.

Before optimising, the problem's observability is checked
(:mod:`manipgraph.estimators.observability`): an under-constrained variable
is either reported and held by a weak prior (``on_unobserved="prior"``) or
refused (``"raise"``) — never left to drift (LM) or to fail with a bare GTSAM
message (the others).

:meth:`BatchSmoother.update` gives the batch smoother the online interface:
each step re-solves the whole graph warm-started from the previous solution
(the baseline of the iSAM2 latency benchmark).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import gtsam
import numpy as np
import scipy.stats

from manipgraph.errors import ConfigError, EstimationError
from manipgraph.estimators.estimate import Estimate, Report, marginals_joint, residuals
from manipgraph.estimators.observability import Unobserved, find_unobserved, tangent_dim, translate, weak_prior
from manipgraph.graph import Graph, Step, value_at, whitened_chi2

Method = Literal["lm", "gauss_newton", "dogleg", "gnc"]
_METHODS = ("lm", "gauss_newton", "dogleg", "gnc")


class BatchSmoother:
    """Optimise a whole :class:`~manipgraph.graph.Graph` at once."""

    def __init__(self, method: Method = "lm", *, max_iterations: int = 100, relative_tol: float = 1e-10,
                 absolute_tol: float = 1e-12, on_unobserved: Literal["prior", "raise"] = "prior",
                 check_observability: bool = True, known_inliers: Sequence[str] = (),
                 gnc_inlier_probability: float = 0.99):
        if method not in _METHODS:
            raise ConfigError(f"method: unknown {method!r}; choose one of {_METHODS}")
        if on_unobserved not in ("prior", "raise"):
            raise ConfigError(f"on_unobserved: must be 'prior' or 'raise', got {on_unobserved!r}")
        if not (isinstance(max_iterations, int) and max_iterations > 0):
            raise ConfigError(f"max_iterations: must be a positive int, got {max_iterations!r}")
        if not 0.0 < gnc_inlier_probability < 1.0:
            raise ConfigError(f"gnc_inlier_probability: must lie in (0, 1), got {gnc_inlier_probability}")
        self.method = method
        self.max_iterations = max_iterations
        self.relative_tol, self.absolute_tol = float(relative_tol), float(absolute_tol)
        self.on_unobserved = on_unobserved
        self.check_observability = check_observability
        self.known_inliers = frozenset(known_inliers)
        self.gnc_inlier_probability = float(gnc_inlier_probability)
        self._graph: Graph | None = None
        self._last: Estimate | None = None
        self._solution: gtsam.Values | None = None
        self._revision = 0

    # ------------------------------------------------------------------ offline
    def solve(self, graph: Graph, initial: gtsam.Values | None = None) -> Estimate:
        """Optimise ``graph`` from its initial values (or ``initial``); returns the estimate."""
        self._revision += 1
        revision = self._revision
        values = graph.initial() if initial is None else initial
        graph.validate(values)
        kinds = graph.kinds()
        nl = graph.factor_graph()
        unobserved: tuple[Unobserved, ...] = ()
        if self.check_observability:
            unobserved = tuple(find_unobserved(nl, values, kinds))
            if unobserved and self.on_unobserved == "raise":
                raise EstimationError("; ".join(Unobserved(u.key, u.directions, u.labels, "add a measurement or a prior").message
                                                for u in unobserved))
        solve_graph = gtsam.NonlinearFactorGraph(nl)
        for u in unobserved:
            solve_graph.add(weak_prior(u.key, kinds[u.key], value_at(values, u.key, kinds[u.key])))
        result, solver = self._optimize(solve_graph, values, graph)
        self._graph, self._solution = graph, result
        cache: dict[str, gtsam.Marginals] = {}

        def marginals() -> gtsam.Marginals:
            if "m" not in cache:
                try:
                    cache["m"] = gtsam.Marginals(solve_graph, result)
                except RuntimeError as exc:
                    raise translate(exc, "marginal covariances") from None
            return cache["m"]

        factors = graph.factors
        estimate = Estimate(
            kinds, kinds,
            value=lambda k: value_at(result, k, kinds[k]),
            covariance=lambda k: marginals().marginalCovariance(k),
            joint=lambda keys: marginals_joint(marginals(), keys),
            report=lambda: Report(residuals(factors, result), unobserved, (), solver),
            fresh=lambda: self._revision == revision,
        )
        self._last = estimate
        return estimate

    # ------------------------------------------------------------------ online interface
    def update(self, step: Step) -> Estimate:
        """Add one step to the graph last solved (or a new one) and re-solve it all, warm-started
        from the previous solution."""
        if self._graph is None:
            self._graph = Graph()
        self._graph.add_step(step)
        initial = self._graph.initial()
        if self._solution is not None:
            kinds = self._graph.kinds()
            for k in self._solution.keys():
                initial.update(k, value_at(self._solution, k, kinds[k]))
        return self.solve(self._graph, initial)

    def estimate(self) -> Estimate:
        if self._last is None:
            raise EstimationError("no estimate yet: call solve(graph) or update(step) first")
        return self._last

    # ------------------------------------------------------------------ internals
    def _optimize(self, nl: gtsam.NonlinearFactorGraph, values: gtsam.Values, graph: Graph):
        initial_error = nl.error(values)
        try:
            if self.method == "gnc":
                return self._gnc(nl, values, graph, initial_error)
            if self.method == "lm":
                params = gtsam.LevenbergMarquardtParams()
                make = gtsam.LevenbergMarquardtOptimizer
            elif self.method == "gauss_newton":
                params = gtsam.GaussNewtonParams()
                make = gtsam.GaussNewtonOptimizer
            else:
                params = gtsam.DoglegParams()
                make = gtsam.DoglegOptimizer
            self._configure(params)
            opt = make(nl, values, params)
            result = opt.optimize()
        except RuntimeError as exc:
            raise translate(exc, f"batch {self.method} solve") from None
        final = nl.error(result)
        if not np.isfinite(final):
            raise EstimationError(f"batch {self.method} solve diverged (non-finite error); check the initial values and measurements")
        return result, {"method": self.method, "iterations": int(opt.iterations()),
                        "initial_error": float(initial_error), "final_error": float(final)}

    def _gnc(self, nl, values, graph: Graph, initial_error: float):
        """Graduated non-convexity with a truncated-least-squares loss (Yang et al. 2020, Alg. 1).

        ``gtsam.GncLMOptimizer`` clones every factor to reweight it, which a
        CustomFactor refuses; the same schedule is run here instead, with each
        candidate factor's whitened system scaled by √wᵢ (:func:`_weighted`).
        """
        kinds = graph.kinds()
        dims = {k: tangent_dim(kinds[k], value_at(values, k, kinds[k])) for k in kinds}
        n_user = len(graph)
        candidates = [i for i, f in enumerate(graph.factors) if f.family not in self.known_inliers]
        base = [nl.at(i) for i in range(nl.size())]
        cbar2 = {i: float(scipy.stats.chi2.ppf(self.gnc_inlier_probability, base[i].dim())) for i in candidates}
        weights = {i: 1.0 for i in candidates}
        current = self._lm(nl, values)
        r2 = {i: whitened_chi2(base[i], current) for i in candidates}
        worst = max((r2[i] / cbar2[i] for i in candidates), default=0.0)
        mu = 1.0 / (2.0 * worst - 1.0) if worst > 1.0 else np.inf
        iterations = 0
        while np.isfinite(mu) and iterations < self.max_iterations:
            iterations += 1
            for i in candidates:
                lo, hi = mu / (mu + 1.0) * cbar2[i], (mu + 1.0) / mu * cbar2[i]
                weights[i] = 1.0 if r2[i] <= lo else 0.0 if r2[i] >= hi else \
                    float(np.sqrt(cbar2[i] * mu * (mu + 1.0) / r2[i]) - mu)
            weighted = gtsam.NonlinearFactorGraph()
            for i, f in enumerate(base):
                w = weights.get(i, 1.0)
                if w == 1.0:
                    weighted.add(f)
                elif w > 0.0:
                    weighted.add(_weighted(f, w, dims))
            current = self._lm(weighted, current)
            r2 = {i: whitened_chi2(base[i], current) for i in candidates}
            if all(w in (0.0, 1.0) for w in weights.values()) and mu > 1e4:
                break
            mu *= 1.4
        outliers: dict[str, int] = {}
        for i, w in weights.items():
            if i < n_user and w < 0.5:
                fam = graph.factors[i].family
                outliers[fam] = outliers.get(fam, 0) + 1
        return current, {"method": "gnc", "iterations": iterations, "initial_error": float(initial_error),
                         "final_error": float(nl.error(current)), "outliers": outliers}

    def _lm(self, nl, values):
        params = gtsam.LevenbergMarquardtParams()
        self._configure(params)
        return gtsam.LevenbergMarquardtOptimizer(nl, values, params).optimize()

    def _configure(self, params) -> None:
        params.setMaxIterations(self.max_iterations)
        params.setRelativeErrorTol(self.relative_tol)
        params.setAbsoluteErrorTol(self.absolute_tol)


def _weighted(factor: gtsam.NonlinearFactor, w: float, dims: dict[int, int]) -> gtsam.CustomFactor:
    """``factor`` with its whitened residual and Jacobian scaled by √w (unit noise)."""
    keys = list(factor.keys())
    sw = float(np.sqrt(w))
    splits = np.cumsum([dims[k] for k in keys])[:-1]

    def callback(this, values, H):
        if H is None:
            return sw * np.asarray(factor.whitenedError(values), dtype=float)
        A, b = factor.linearize(values).jacobian()
        for j, block in enumerate(np.split(A, splits, axis=1)):
            H[j] = sw * block
        return -sw * b

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(factor.dim()), keys, callback)
