"""Batch smoothing of a whole sequence: Levenberg–Marquardt, Gauss–Newton, Dogleg, or GNC.

The offline estimator of docs/architecture.md "Estimators": every factor of the graph is
optimised jointly, which is the smoothing baseline the online trackers and
the filters are compared against.  ``method="gnc"`` is graduated
non-convexity (Yang et al., "Graduated Non-Convexity for Robust Spatial
Perception", RA-L 2020) with a truncated-least-squares loss and the schedule of
``gtsam.GncLMOptimizer``: the first surrogate's convexity ``μ₀`` comes from the
residuals at the *initial values* (a start that does not trust the outliers:
the non-robust optimum has already bent the trajectory towards them), weights
from the current solution, ``μ ← 1.4 μ`` until the weights are binary or the
cost stops changing, every surrogate solved from the initial values.  When GNC
stops on the cost with weights not yet binary, one more LM solve over the
inliers (weight ≥ 0.5) from the initial values gives the estimate: the inliers'
own optimum, which is what the last surrogate already is once the weights are
binary.
Factors named in ``known_inliers`` — by family or by their index in the graph
(``graph.add`` returns it) — are never down-weighted; by default the gauge
anchor and the odometry chain of a pose graph (``"anchor"``, ``"odometry"``,
:mod:`manipgraph.io.g2o`), the measurements robust pose-graph benchmarks
customarily trust: without them false loop closures can outvote the chain.
A built-in factor is reweighted in C++
(``cloneWithNewNoiseModel``, as GTSAM's GNC does); a Python factor, which GTSAM
cannot clone, through a whitened wrapper.

Default tolerances are GTSAM's own (``LevenbergMarquardtParams``: relative and
absolute error change 1e-5): tighter ones cost three times the iterations on
the public pose graphs for a change in the fifth digit (docs/estimators.md).

Before optimising, the problem's observability is checked
(:mod:`manipgraph.estimators.observability`, relative to the problem's own
information): an under-constrained variable is either reported and held by a
weak prior in its unobserved directions only (``on_unobserved="prior"``) or
refused (``"raise"``) — never left to drift (LM) or to fail with a bare GTSAM
message (the others).  ``report().solver["final_error"]`` is the graph's own
error (:meth:`manipgraph.graph.Graph.error`), without the added priors.

Bad factors follow the estimators' one policy (:mod:`manipgraph.estimators.contract`).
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
from manipgraph.estimators.contract import Admission, BadFactorPolicy, check_step
from manipgraph.estimators.estimate import (
    Estimate,
    Rejection,
    Report,
    cost_bound,
    cost_warning,
    degrees_of_freedom,
    diagnoses,
    marginals_joint,
    residuals,
)
from manipgraph.estimators.observability import Unobserved, directional_prior, find_unobserved, tangent_dim, translate
from manipgraph.factor import Factor
from manipgraph.graph import Graph, Step, key_name, value_at, whitened_chi2

Method = Literal["lm", "gauss_newton", "dogleg", "gnc"]
_METHODS = ("lm", "gauss_newton", "dogleg", "gnc")
GNC_MU_MIN = 1e-6  # floor of the first μ (GncOptimizer::initializeMu)
GNC_MU_STEP = 1.4  # gtsam.GncParams' default μ factor per outer iteration
GNC_COST_TOL = 1e-5  # relative change of the weighted cost that ends GNC (GncParams.relativeCostTol)
GNC_WEIGHTS_TOL = 1e-4  # weights within this of 0 or 1 count as binary (GncParams.weightsTol)
GNC_KNOWN_INLIERS = ("anchor", "odometry")  # families never down-weighted unless known_inliers says otherwise


class BatchSmoother:
    """Optimise a whole :class:`~manipgraph.graph.Graph` at once."""

    def __init__(self, method: Method = "lm", *, max_iterations: int = 100, relative_tol: float = 1e-5,
                 absolute_tol: float = 1e-5, on_unobserved: Literal["prior", "raise"] = "prior",
                 check_observability: bool = True, known_inliers: Sequence[str | int] = GNC_KNOWN_INLIERS,
                 gnc_inlier_probability: float = 0.99, on_bad_factor: BadFactorPolicy = "reject"):
        if method not in _METHODS:
            raise ConfigError(f"method: unknown {method!r}; choose one of {_METHODS}")
        if on_unobserved not in ("prior", "raise"):
            raise ConfigError(f"on_unobserved: must be 'prior' or 'raise', got {on_unobserved!r}")
        if isinstance(max_iterations, bool) or not (isinstance(max_iterations, int) and max_iterations > 0):
            raise ConfigError(f"max_iterations: must be a positive int, got {max_iterations!r}")
        for name, tol in (("relative_tol", relative_tol), ("absolute_tol", absolute_tol)):
            if not (isinstance(tol, (int, float)) and np.isfinite(tol) and tol >= 0):
                raise ConfigError(f"{name}: must be a finite number ≥ 0, got {tol!r}")
        if not 0.0 < gnc_inlier_probability < 1.0:
            raise ConfigError(f"gnc_inlier_probability: must lie in (0, 1), got {gnc_inlier_probability}")
        if isinstance(known_inliers, (str, int)) or any(isinstance(k, bool) or not isinstance(k, (str, int))
                                                        for k in known_inliers):
            raise ConfigError(f"known_inliers: a list of family names and/or factor indices, got {known_inliers!r}")
        self.method = method
        self.max_iterations = max_iterations
        self.relative_tol, self.absolute_tol = float(relative_tol), float(absolute_tol)
        self.on_unobserved = on_unobserved
        self.check_observability = check_observability
        self.known_inliers = frozenset(known_inliers)
        self.gnc_inlier_probability = float(gnc_inlier_probability)
        self._admission = Admission(on_bad_factor)  # the bad-factor policy (manipgraph.estimators.contract)
        self.rejected: list[Rejection] = self._admission.rejected
        self._graph: Graph | None = None
        self._last: Estimate | None = None
        self._solution: gtsam.Values | None = None
        self._revision = 0
        self._step = 0  # steps taken through update()
        self._arrived: dict[int, int] = {}  # factor index → the step it arrived with (0: a graph solved at once)

    # ------------------------------------------------------------------ offline
    def solve(self, graph: Graph, initial: gtsam.Values | None = None) -> Estimate:
        """Optimise ``graph`` from its initial values (or ``initial``); returns the estimate.  Factors that
        cannot be evaluated there are rejected and reported, or raise (``on_bad_factor``)."""
        if not isinstance(graph, Graph):
            raise EstimationError(f"BatchSmoother.solve: expected a manipgraph.Graph, got {type(graph).__name__}")
        if initial is not None and not isinstance(initial, gtsam.Values):
            raise EstimationError("BatchSmoother.solve: initial must be a gtsam.Values or None, "
                                  f"got {type(initial).__name__}")
        for i, k in graph.without_values()[:1]:  # a graph built by hand is refused; a step's factor is rejected
            f = graph.factors[i]
            raise EstimationError(f"factor {i} ({f.family}) on {[key_name(j) for j in f.keys]} uses {key_name(k)}, "
                                  f"which has no initial value; insert one with graph.insert({key_name(k)}, …)")
        if graph is not self._graph:
            self._arrived.clear()
        self._revision += 1
        revision = self._revision
        values = graph.initial() if initial is None else initial
        kinds = graph.kinds()
        del self.rejected[:]  # a solve judges the whole graph afresh
        indices = [i for i, f in enumerate(graph.factors) if self._admission.verdict(
            self._arrived.setdefault(i, self._step), f,
            Admission.unknown_key(f, values.exists) or Admission.evaluate(f, values, kinds))]
        factors = [graph.factors[i] for i in indices]
        nl = gtsam.NonlinearFactorGraph()
        for f in factors:
            nl.add(f.factor)
        used = {k for f in factors for k in f.keys}
        kinds = {k: kind for k, kind in kinds.items() if k in used}
        unobserved: tuple[Unobserved, ...] = ()
        if self.check_observability and kinds:
            unobserved = tuple(find_unobserved(nl, values, kinds))
            if unobserved and self.on_unobserved == "raise":
                raise EstimationError("; ".join(u.with_action("add a measurement or a prior").message
                                                for u in unobserved))
        solve_graph = gtsam.NonlinearFactorGraph(nl)
        for u in unobserved:
            solve_graph.add(directional_prior(u, kinds[u.key], value_at(values, u.key, kinds[u.key])))
        result, solver = self._optimize(solve_graph, values, nl, factors, indices)
        if unobserved:
            solver["prior_error"] = float(solve_graph.error(result) - solver["final_error"])
        self._graph, self._solution = graph, result
        cache: dict[str, gtsam.Marginals] = {}

        def marginals() -> gtsam.Marginals:
            if "m" not in cache:
                try:
                    cache["m"] = gtsam.Marginals(solve_graph, result)
                except RuntimeError as exc:
                    raise translate(exc, "marginal covariances") from None
            return cache["m"]

        rejected = tuple(self.rejected)
        warnings = self._warnings(solver, degrees_of_freedom(factors, kinds, result, unobserved))
        estimate = Estimate(
            kinds, kinds,
            value=lambda k: value_at(result, k, kinds[k]),
            covariance=lambda k: marginals().marginalCovariance(k),
            joint=lambda keys: marginals_joint(marginals(), keys),
            report=lambda: Report(residuals(factors, result), unobserved, rejected, solver,
                                  warnings + diagnoses(factors, result)),
            fresh=lambda: self._revision == revision,
        )
        self._last = estimate
        return estimate

    # ------------------------------------------------------------------ online interface
    def update(self, step: Step) -> Estimate:
        """Add one step to the graph last solved (or a new one) and re-solve it all, warm-started
        from the previous solution."""
        step = check_step(step, "BatchSmoother.update")
        if self._graph is None:
            self._graph = Graph()
        known = self._graph.kinds()
        Admission.new_values(step, known.__contains__)
        self._graph.add_step(step)
        initial = self._graph.initial()
        if self._solution is not None:
            kinds = self._graph.kinds()
            for k in self._solution.keys():
                initial.update(k, value_at(self._solution, k, kinds[k]))
        try:
            return self.solve(self._graph, initial)
        finally:
            self._step += 1

    def estimate(self) -> Estimate:
        if self._last is None:
            raise EstimationError("no estimate yet: call solve(graph) or update(step) first")
        return self._last

    def smooth(self, smoother: BatchSmoother | None = None) -> Estimate:
        """The estimate of every factor so far solved jointly: the current solution (a batch smoother is one),
        or the graph re-solved by ``smoother`` from it."""
        last = self.estimate()
        return last if smoother is None else smoother.solve(self._graph, self._solution)

    # ------------------------------------------------------------------ internals
    def _optimize(self, solve_graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, nl: gtsam.NonlinearFactorGraph,
                  factors: list[Factor], indices: list[int]):
        """Optimise ``solve_graph`` (the graph's factors ``nl`` plus any weak priors); errors reported are ``nl``'s."""
        initial_error = nl.error(values)
        try:
            if self.method == "gnc":
                result, solver = self._gnc(solve_graph, values, factors, indices)
            else:
                params, make = {"lm": (gtsam.LevenbergMarquardtParams, gtsam.LevenbergMarquardtOptimizer),
                                "gauss_newton": (gtsam.GaussNewtonParams, gtsam.GaussNewtonOptimizer),
                                "dogleg": (gtsam.DoglegParams, gtsam.DoglegOptimizer)}[self.method]
                params = params()
                self._configure(params)
                opt = make(solve_graph, values, params)
                result = opt.optimize()
                solver = {"method": self.method, "iterations": int(opt.iterations())}
        except RuntimeError as exc:
            raise translate(exc, f"batch {self.method} solve", self._indeterminate_remedy()) from None
        final = nl.error(result)
        if not np.isfinite(final):
            raise EstimationError(f"batch {self.method} solve diverged (non-finite error); check the initial values "
                                  "and measurements")
        return result, {**solver, "initial_error": float(initial_error), "final_error": float(final)}

    def _indeterminate_remedy(self) -> str:
        """What to do when GTSAM finds the system indeterminate, naming only options not already set."""
        if not self.check_observability:
            return ("leave check_observability=True (the default): unobserved directions then get a weak prior "
                    "and are named in the report")
        if self.on_unobserved == "raise":
            return "add a measurement or a prior on it, or pass on_unobserved='prior' to hold it by a weak one"
        where = ("the start was checked and its unobserved directions held by weak priors, so the system became "
                 f"indeterminate at an iterate of {self.method}")
        lm = "" if self.method == "lm" else "use method='lm' (its damped steps stay where the system is determined) or "
        return f"{where}; {lm}start from values closer to the solution"

    def _warnings(self, solver: dict, dof: int) -> tuple[str, ...]:
        """What the solve did wrong, each with what to do: an error that rose, no progress from a start whose
        cost is far above its degrees of freedom, the iteration limit reached, a final cost far above them."""
        initial, final, n = solver["initial_error"], solver["final_error"], solver["iterations"]
        bound = cost_bound(dof)
        other = "" if self.method == "lm" else "use method='lm' (its steps are damped until the error falls) or "
        out = []
        if final > initial * (1.0 + 1e-9) + 1e-12:
            out.append(f"{self.method} raised the graph's error from {initial:.4g} to {final:.4g} and stopped there: "
                       f"it diverged from this start; {other}start from values closer to the solution")
        elif final >= initial * (1.0 - self.relative_tol) and 2.0 * final > bound:
            out.append(f"{self.method} made no progress ({n} iterations, error {initial:.4g} → {final:.4g}) although "
                       f"the whitened cost {2.0 * final:.4g} is far above its {dof} degrees of freedom: the start sits "
                       f"where the linearised steps do not lower the cost; {other}start from values closer to the "
                       "solution (another hypothesis of the pose)")
        if n >= self.max_iterations:
            out.append(f"{self.method} stopped at the iteration limit (max_iterations={self.max_iterations}) before "
                       f"converging; raise max_iterations")
        far = None if out else cost_warning(2.0 * final, dof, "try another start")
        return tuple(out) + ((far,) if far else ())

    def _gnc(self, nl: gtsam.NonlinearFactorGraph, values: gtsam.Values, factors: list[Factor], indices: list[int]):
        """Graduated non-convexity with a truncated-least-squares loss (Yang et al. 2020, Alg. 1; the schedule
        of ``gtsam.GncLMOptimizer``).  ``nl`` holds ``factors`` first (graph indices ``indices``), then any
        weak priors, which are never candidates."""
        dims = {k: tangent_dim(kind, value_at(values, k, kind)) for k, kind in
                ((k, _kind(values, k)) for k in values.keys())}
        candidates = [j for j, f in enumerate(factors)
                      if f.family not in self.known_inliers and indices[j] not in self.known_inliers]
        base = [nl.at(i) for i in range(nl.size())]
        cbar2 = {i: float(scipy.stats.chi2.ppf(self.gnc_inlier_probability, base[i].dim())) for i in candidates}
        # μ₀ from the residuals at the initial values (GncOptimizer::initializeMu, floored at 1e-6), weights from
        # the current solution, and every surrogate solved from the initial values again (GncOptimizer::optimize):
        # a warm start from the non-robust optimum, already bent towards the outliers, rejects true loop closures,
        # and so do short warm-started descents on all of sphere2500
        worst = max((whitened_chi2(base[i], values) / cbar2[i] for i in candidates), default=0.0)
        mu = max(1.0 / (2.0 * worst - 1.0), GNC_MU_MIN) if worst > 1.0 else np.inf
        current = self._lm(nl, values)
        weights = {i: 1.0 for i in candidates}
        iterations, previous, binary = 0, np.inf, True
        while np.isfinite(mu) and iterations < self.max_iterations:
            iterations += 1
            r2 = {i: whitened_chi2(base[i], current) for i in candidates}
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
            current = self._lm(weighted, values)
            cost = weighted.error(current)
            binary = all(min(w, 1.0 - w) < GNC_WEIGHTS_TOL for w in weights.values())
            if binary or abs(previous - cost) <= GNC_COST_TOL * max(cost, np.finfo(float).tiny):
                break
            previous = cost
            mu *= GNC_MU_STEP
        if not binary:
            inliers = gtsam.NonlinearFactorGraph()
            for i, f in enumerate(base):
                if weights.get(i, 1.0) >= 0.5:
                    inliers.add(f)
            current = self._lm(inliers, values)
        flagged = sorted(indices[i] for i, w in weights.items() if w < 0.5)
        outliers: dict[str, int] = {}
        for i, w in weights.items():
            if w < 0.5:
                outliers[factors[i].family] = outliers.get(factors[i].family, 0) + 1
        return current, {"method": "gnc", "iterations": iterations, "outliers": outliers, "outlier_factors": flagged}

    def _lm(self, nl, values):
        params = gtsam.LevenbergMarquardtParams()
        self._configure(params)
        return gtsam.LevenbergMarquardtOptimizer(nl, values, params).optimize()

    def _configure(self, params) -> None:
        params.setMaxIterations(self.max_iterations)
        params.setRelativeErrorTol(self.relative_tol)
        params.setAbsoluteErrorTol(self.absolute_tol)


def _kind(values: gtsam.Values, key: int) -> str:
    """The value kind of ``key`` in ``values`` (only the dimension matters here)."""
    for kind in ("Pose3", "Pose2", "Rot3", "Double"):
        try:
            getattr(values, f"at{kind}")(key)
            return kind
        except RuntimeError:
            continue
    return "Vector"


def _weighted(factor: gtsam.NonlinearFactor, w: float, dims: dict[int, int]) -> gtsam.NonlinearFactor:
    """``factor`` with its information scaled by ``w``: a C++ clone with the scaled Gaussian noise model where
    GTSAM can clone it (``GncOptimizer::makeWeightedGraph``), else its whitened residual and Jacobian scaled by
    √w in a wrapper (unit noise)."""
    model = factor.noiseModel() if isinstance(factor, gtsam.NoiseModelFactor) else None
    if isinstance(model, gtsam.noiseModel.Gaussian) and not isinstance(factor, gtsam.CustomFactor):
        return factor.cloneWithNewNoiseModel(gtsam.noiseModel.Gaussian.Information(w * model.information()))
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


def smooth_history(factors: Sequence[Factor], initial: dict[int, object], start: dict[int, object],
                   smoother: BatchSmoother | None) -> Estimate:
    """Every accepted factor of an online estimator solved as one batch problem (``smoother``, default
    :class:`BatchSmoother()`), its variables inserted with their ``initial`` values and started from ``start``
    (the estimator's own estimates): the ``smooth()`` of the online estimators."""
    graph = Graph()
    for k, v in initial.items():
        graph.insert(k, v)
    for f in factors:
        graph.add(f)
    begin = graph.initial()
    for k, v in start.items():
        begin.update(k, v)
    return (BatchSmoother() if smoother is None else smoother).solve(graph, begin)
