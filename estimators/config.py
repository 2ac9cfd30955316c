"""The one factory of estimators: an :class:`~manipgraph.estimator_config.EstimatorConfig` → an estimator.

Every scenario and ``manipgraph track`` build their estimators here, so one spelling selects the estimator
everywhere (``--set estimator.kind=fixed_lag``, a rig's ``estimator: {kind: fixed_lag}``):

* :func:`get_estimator` — the estimator ``config.kind`` names, with its section's settings;
* :func:`batch_smoother` — the batch smoother of a whole-history solve (``config.batch_method``);
* :func:`solve` — a whole :class:`~manipgraph.graph.Graph` by the configured estimator: a batch kind solves it,
  an online kind takes it as one step (its online answer to everything measured at once).

The schema and its defaults are in :mod:`manipgraph.estimator_config` (the core: the rig file uses it).
"""

from __future__ import annotations

from collections.abc import Sequence

import gtsam

from manipgraph.errors import ConfigError
from manipgraph.estimator_config import BATCH_KINDS, KINDS, EstimatorConfig
from manipgraph.estimators.batch import BatchSmoother
from manipgraph.estimators.contract import Estimator
from manipgraph.estimators.estimate import Estimate
from manipgraph.estimators.filters import FilterBaseline
from manipgraph.estimators.fixed_lag import FixedLagTracker
from manipgraph.estimators.incremental import IncrementalTracker
from manipgraph.graph import Graph, Step, value_at

__all__ = ["EstimatorConfig", "KINDS", "BATCH_KINDS", "get_estimator", "batch_smoother", "solve"]


def batch_smoother(config: EstimatorConfig, max_iterations: int | None = None) -> BatchSmoother:
    """The batch smoother of ``config.batch_method`` with the ``batch`` section's settings (``max_iterations``:
    another budget, e.g. for screening starts)."""
    b = config.batch
    return BatchSmoother(config.batch_method, max_iterations=max_iterations or b.max_iterations,
                         relative_tol=b.relative_tol,
                         absolute_tol=b.absolute_tol, check_observability=b.check_observability,
                         known_inliers=b.known_inliers, gnc_inlier_probability=b.gnc_inlier_probability,
                         on_bad_factor=config.on_bad_factor)


def get_estimator(config: EstimatorConfig, *, persistent: Sequence[int] = ()) -> Estimator:
    """The estimator ``config.kind`` names.  ``persistent``: the variables of the whole sequence (calibration
    variables such as a camera extrinsic ``C(0)`` or an arm base ``B(i)``) that a fixed-lag window or a filter
    keeps for good; a batch smoother and iSAM2 keep every variable anyway."""
    if not isinstance(config, EstimatorConfig):
        raise ConfigError(f"estimator: expected an EstimatorConfig, got {type(config).__name__}")
    if config.kind in BATCH_KINDS:
        return batch_smoother(config)
    if config.kind == "isam2":
        s = config.isam2
        return IncrementalTracker(relinearize_threshold=s.relinearize_threshold, relinearize_skip=s.relinearize_skip,
                                  python_relinearize_skip=s.python_relinearize_skip,
                                  wildfire_threshold=s.wildfire_threshold,
                                  partial_relinearization_check=s.partial_relinearization_check,
                                  linearize_python=config.linearize_python, relinearize_sigma=s.relinearize_sigma,
                                  on_bad_factor=config.on_bad_factor, step_iterations=s.step_iterations)
    if config.kind == "fixed_lag":
        s = config.fixed_lag
        return FixedLagTracker(s.lag, backend=s.backend, persistent=persistent,
                               relinearize_threshold=s.relinearize_threshold, relinearize_sigma=s.relinearize_sigma,
                               linearize_python=config.linearize_python, on_bad_factor=config.on_bad_factor)
    return FilterBaseline(config.kind, persistent=persistent, new_sigma_scale=config.filter.new_sigma_scale,
                          on_bad_factor=config.on_bad_factor)


def solve(config: EstimatorConfig, graph: Graph, initial: gtsam.Values | None = None, *,
          max_iterations: int | None = None) -> Estimate:
    """``graph`` estimated by ``config``'s estimator from its initial values (or ``initial``): a batch kind
    optimises it (``max_iterations``: another budget than the configuration's); an online kind takes all of it
    as one step stamped 0 s and returns its estimate after that update — what the tracker or filter makes of
    the whole measurement at once."""
    if config.kind in BATCH_KINDS:
        return batch_smoother(config, max_iterations).solve(graph, initial)
    start = graph.initial() if initial is None else initial
    kinds = graph.kinds()
    step = Step(graph.factors, {k: value_at(start, k, kinds[k]) for k in graph.keys()}, stamp=0.0)
    return get_estimator(config, persistent=graph.keys()).update(step)
