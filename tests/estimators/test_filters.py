"""EKF / UKF baselines: agree with the smoother at the last step of a near-linear Gaussian problem, lose on smoothing."""

import numpy as np
import pytest
from gtsam.symbol_shorthand import C, X

from manipgraph import se3
from manipgraph.errors import ConfigError, EstimationError
from manipgraph.estimators import BatchSmoother, FilterBaseline, Step
from manipgraph.estimators.consistency import pose_error, rmse
from manipgraph.sim.workload import tracking_problem

# Converged to the optimum (GTSAM's default tolerances stop at a 1e-5 relative change of the error).
CONVERGED = dict(check_observability=False, relative_tol=1e-10, absolute_tol=1e-12)

GAUSSIAN = dict(contacts_per_finger=0, tof_beams=0)  # priors, between and pose detections only


def run(kind, pb):
    f = FilterBaseline(kind, persistent=[C(0)])
    for step in pb.steps:
        est = f.update(step)
    return est


@pytest.mark.parametrize("kind", ["ekf", "ukf"])
def test_filter_matches_the_smoother_at_the_last_step(kind):
    pb = tracking_problem(12, 3, **GAUSSIAN)
    est = run(kind, pb)
    batch = BatchSmoother(**CONVERGED).solve(pb.graph())
    last = pb.object_keys[-1]
    sigma = np.sqrt(np.diag(batch.covariance(last)))
    assert np.all(np.abs(se3.local(batch.pose(last), est.pose(last))) < 0.05 * sigma)
    assert np.allclose(np.sqrt(np.diag(est.covariance(last))), sigma, rtol=0.02)


def test_smoother_beats_the_filters_on_the_whole_trajectory():
    """Filtered estimates of early steps never see later measurements: RMSE over all steps is larger."""
    err = {"ekf": [], "ukf": [], "batch": []}
    for trial in range(4):
        pb = tracking_problem(10, 8, noise_seed=trial, **GAUSSIAN)
        ests = {"ekf": run("ekf", pb), "ukf": run("ukf", pb), "batch": BatchSmoother(**CONVERGED).solve(pb.graph())}
        for name, est in ests.items():
            err[name] += [pose_error(pb.truth.atPose3(k), est.pose(k)) for k in pb.object_keys[:-1]]
    smooth = rmse(np.array(err["batch"])[:, 3:])
    assert rmse(np.array(err["ekf"])[:, 3:]) > 1.1 * smooth
    assert rmse(np.array(err["ukf"])[:, 3:]) > 1.1 * smooth


def test_filter_refuses_measurements_of_marginalised_variables():
    """The one bad-factor policy: rejected and reported by default, raised with on_bad_factor='raise'."""
    pb = tracking_problem(3, 1, **GAUSSIAN)
    late = Step(pb.steps[1].factors, {})
    for policy in ("reject", "raise"):
        f = FilterBaseline("ekf", persistent=[C(0)], on_bad_factor=policy)
        f.update(pb.steps[0])
        f.update(pb.steps[1])
        if policy == "raise":
            with pytest.raises(EstimationError, match="x0 has been marginalised"):
                f.update(late)
        else:
            f.update(late)
            assert {r.reason for r in f.rejected} == {
                "x0 has been marginalised (a filter holds the current step's variables only); the factor arrived too late"}
            assert f.estimate().report().rejected == tuple(f.rejected)
    with pytest.raises(ConfigError, match="kind"):
        FilterBaseline("pf")
    assert X(0) in f.estimate()  # history kept
