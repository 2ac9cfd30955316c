"""manipgraph.estimators — batch smoother, iSAM2 tracker, fixed-lag tracker, filter baselines,
marginals, observability, consistency and Cramér–Rao tools (see docs/architecture.md "Estimators").

Every estimator satisfies :class:`~manipgraph.estimators.contract.Estimator`: it takes
:class:`manipgraph.graph.Step` objects through ``update(step)`` and returns an
:class:`~manipgraph.estimators.estimate.Estimate`, and treats a bad factor by the one policy of
:mod:`manipgraph.estimators.contract` (``on_bad_factor``); the batch smoother also
``solve(graph)``s a whole :class:`manipgraph.Graph`.  Scenarios and the rig build theirs from an
:class:`~manipgraph.estimator_config.EstimatorConfig` by :func:`~manipgraph.estimators.config.get_estimator`.
docs/estimators.md has the defaults and the measurements behind them.
"""

from manipgraph.estimators.batch import BatchSmoother
from manipgraph.estimators.config import EstimatorConfig, get_estimator
from manipgraph.estimators.contract import Estimator
from manipgraph.estimators.estimate import Estimate, FamilyResidual, Rejection, Report
from manipgraph.estimators.filters import FilterBaseline
from manipgraph.estimators.fixed_lag import FixedLagTracker
from manipgraph.estimators.incremental import IncrementalTracker
from manipgraph.estimators.observability import Unobserved
from manipgraph.graph import Step

__all__ = ["Estimator", "EstimatorConfig", "get_estimator", "BatchSmoother", "IncrementalTracker", "FixedLagTracker",
           "FilterBaseline", "Estimate", "Report", "FamilyResidual", "Rejection", "Unobserved", "Step"]
