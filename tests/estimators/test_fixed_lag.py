"""Fixed-lag tracker, both GTSAM backends, under the rubiks-like workload."""

import numpy as np
import pytest
from gtsam.symbol_shorthand import C, X

from manipgraph import se3
from manipgraph.errors import ConfigError, EstimationError, MeasurementError
from manipgraph.estimators import BatchSmoother, FixedLagTracker, Step
from manipgraph.estimators.workload import tracking_problem


@pytest.fixture(scope="module")
def problem():
    return tracking_problem(16, 6, contacts_per_finger=3, tof_beams=2)


@pytest.fixture(scope="module")
def batch(problem):
    return BatchSmoother(check_observability=False).solve(problem.graph())


@pytest.mark.parametrize("backend,tol", [("batch", 1e-4), ("incremental", 1e-3)])
def test_latest_pose_matches_the_full_smoother(problem, batch, backend, tol):
    """With all information about the newest pose inside the window, the fixed-lag answer equals the full one."""
    tracker = FixedLagTracker(4.0, backend=backend, persistent=[C(0)])
    for step in problem.steps:
        est = tracker.update(step)
    last = problem.object_keys[-1]
    sigma = np.sqrt(np.diag(batch.covariance(last)))
    assert np.all(np.abs(se3.local(batch.pose(last), est.pose(last))) < tol + 0.02 * sigma)
    assert np.allclose(np.sqrt(np.diag(est.covariance(last))), sigma, rtol=0.02)
    assert X(0) not in est and C(0) in est  # marginalised out; calibration persists
    assert est.report().solver["window"] <= 2 * 6 + 1
    with pytest.raises(EstimationError, match="not a variable"):
        est.pose(X(0))


def test_late_factor_is_rejected(problem):
    tracker = FixedLagTracker(2.0, backend="batch", persistent=[C(0)])
    for step in problem.steps[:8]:
        tracker.update(step)
    late = problem.steps[1].factors[0]  # regrasp x0 → x1, long marginalised
    tracker.update(Step([late] + list(problem.steps[8].factors), problem.steps[8].values, problem.steps[8].stamp))
    (r,) = tracker.rejected
    assert r.family == "regrasp" and "left the 2.0 s window" in r.reason


def test_configuration_is_validated(problem):
    with pytest.raises(ConfigError, match="backend"):
        FixedLagTracker(1.0, backend="kalman")
    with pytest.raises(ConfigError, match="lag"):
        FixedLagTracker(0.0)
    with pytest.raises(MeasurementError, match="stamp"):
        FixedLagTracker(1.0).update(Step(problem.steps[0].factors, problem.steps[0].values))
