"""Estimate accessors: the in-hand pose H(t) = G(t)⁻¹ X(t) with its covariance from the joint marginal."""

import numpy as np
import pytest
from gtsam.symbol_shorthand import G, X

from manipgraph import se3
from manipgraph.errors import EstimationError
from manipgraph.estimators import BatchSmoother, IncrementalTracker
from manipgraph.sim.workload import O_T_G, tracking_problem


@pytest.fixture(scope="module")
def problem():
    return tracking_problem(6, 4, contacts_per_finger=3, tof_beams=2)


def _numerical_map(W_T_G, W_T_O, h=1e-6):
    """d log(H₀⁻¹ H(ξ)) / d[ξ_G; ξ_X] by central differences on the manifold."""
    H0 = W_T_G.between(W_T_O)
    J = np.zeros((6, 12))
    for j in range(12):
        d = np.zeros(12)
        d[j] = h
        plus = W_T_G.compose(se3.expmap(d[:6])).between(W_T_O.compose(se3.expmap(d[6:])))
        minus = W_T_G.compose(se3.expmap(-d[:6])).between(W_T_O.compose(se3.expmap(-d[6:])))
        J[:, j] = (se3.local(H0, plus) - se3.local(H0, minus)) / (2 * h)
    return J


def _tracked(problem):
    tracker = IncrementalTracker()
    for step in problem.steps:
        tracker.update(step)
    return tracker.estimate()


@pytest.mark.parametrize("solve", [lambda pb: BatchSmoother().solve(pb.graph()), _tracked])
def test_in_hand_pose_and_covariance_from_the_joint_marginal(problem, solve):
    est = solve(problem)
    t = 5
    G_T_O, cov = est.in_hand(G(t), X(t))
    assert np.allclose(G_T_O.matrix(), est.pose(G(t)).between(est.pose(X(t))).matrix())
    J = _numerical_map(est.pose(G(t)), est.pose(X(t)))
    expected = J @ est.joint_covariance([G(t), X(t)]) @ J.T
    assert np.allclose(cov, expected, rtol=1e-5, atol=1e-14)
    # the joint marginal matters: ignoring the G–X correlation overstates the in-hand uncertainty here
    blocks = J[:, :6] @ est.covariance(G(t)) @ J[:, :6].T + J[:, 6:] @ est.covariance(X(t)) @ J[:, 6:].T
    assert np.trace(cov) < np.trace(blocks)
    # and the estimate sits near the nominal grasp the workload was simulated with
    assert np.linalg.norm(se3.local(O_T_G.inverse(), G_T_O)[3:]) < 0.01


def test_in_hand_refuses_non_pose_keys(problem):
    est = BatchSmoother().solve(problem.graph())
    with pytest.raises(EstimationError, match="x99 is not a variable"):
        est.in_hand(G(0), X(99))
