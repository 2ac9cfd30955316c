"""Estimate accessors: the in-hand pose H(t) = G(t)⁻¹ X(t) with its covariance from the joint marginal; the
whitened χ² per factor family."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import G, X

from manipgraph import se3
from manipgraph.errors import EstimationError
from manipgraph.estimators import BatchSmoother, IncrementalTracker
from manipgraph.estimators.estimate import FamilyResidual, residuals
from manipgraph.factors.base import Factor, custom_factor, noise_model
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


def _chi2_graph(t_measured):
    """Two families on X(0) = (I, [0.01, -0.02, 0.03]): a pose prior (σ 1 cm, 2 cm, 1 cm in translation) at
    ``t_measured`` under a Huber kernel, and a Python factor of residual [1, 2] with σ [0.5, 2] plus a built-in
    between factor of the same family ("probe") that holds exactly."""
    value = gtsam.Values()
    value.insert(X(0), gtsam.Pose3(gtsam.Rot3(), np.array([0.01, -0.02, 0.03])))
    value.insert(X(1), gtsam.Pose3(gtsam.Rot3(), np.array([0.01, -0.02, 0.04])))
    prior = gtsam.PriorFactorPose3(X(0), gtsam.Pose3(gtsam.Rot3(), np.asarray(t_measured)), noise_model(
        sigmas=[0.1, 0.1, 0.1, 0.01, 0.02, 0.01], robust="huber", robust_k=0.5))
    probe = custom_factor([X(0)], [6], noise_model(sigmas=[0.5, 2.0]),
                          lambda v, want_H: (np.array([1.0, 2.0]), [np.zeros((2, 6))] if want_H else None), "probe")
    between = Factor("probe", gtsam.BetweenFactorPose3(X(0), X(1), gtsam.Pose3(gtsam.Rot3(), np.array([0, 0, 0.01])),
                                                        noise_model(sigmas=[0.1], dim=6)))
    return [Factor("kinematic", prior), probe, between], value


def test_chi2_per_family_is_the_hand_computed_whitened_square():
    factors, values = _chi2_graph([0.0, 0.0, 0.0])
    r = residuals(factors, values)
    # prior: the translation error over σ, (1, −1, 3), unweighted by the Huber kernel (its Gaussian part)
    assert r["kinematic"] == FamilyResidual(factors=1, dof=6, chi2=pytest.approx(1.0 + 1.0 + 9.0, rel=1e-9),
                                            beyond_k=pytest.approx(1 / 6), robust=True)  # the 3σ row alone
    # probe: (1/0.5)² + (2/2)² = 5 from the Python factor; the between factor holds exactly
    assert r["probe"].factors == 2 and r["probe"].dof == 8
    assert r["probe"].chi2 == pytest.approx(5.0, abs=1e-9)


def test_a_corrupted_measurement_raises_its_own_familys_chi2_only():
    factors, values = _chi2_graph([0.0, 0.0, 0.0])
    bad, _ = _chi2_graph([0.0, 0.0, 0.08])  # the prior's z read 8 cm off: (0.03 − 0.08) / 0.01 = −5
    clean, corrupted = residuals(factors, values), residuals(bad, values)
    assert corrupted["kinematic"].chi2 == pytest.approx(1.0 + 1.0 + 25.0, rel=1e-9)
    assert corrupted["probe"] == clean["probe"]


def test_a_tactile_patch_mostly_down_weighted_is_flagged_though_its_chi2_per_dof_looks_fine():
    """A patch whose points straddle an edge the estimate misplaces: with per-point Huber weights its rows come
    back as √w·u, so its χ²/dof can look moderate while most points are down-weighted.  The report names the
    family; the fraction equals the share of points whose Huber weight is below 1; at the truth it is small."""
    from manipgraph.factors.tactile_patch import point_weights, tactile_patch
    from manipgraph.objects import Box
    from manipgraph.records import TactilePatch

    box = Box(0.04)
    rng = np.random.default_rng(0)
    p_O = np.column_stack([rng.uniform(-0.015, 0.015, (60, 2)), np.full(60, 0.02)]) + rng.normal(0, 1e-5, (60, 3))
    sigma = 1e-4
    f = tactile_patch(G(0), X(0), TactilePatch(p_S=p_O, sigma=sigma), box, mount=gtsam.Pose3())
    truth, off = gtsam.Values(), gtsam.Values()
    for v, dz in ((truth, 0.0), (off, 4e-4)):
        v.insert(G(0), gtsam.Pose3())
        v.insert(X(0), gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, dz])))
    at_truth, moved = residuals([f], truth)["tactile_patch"], residuals([f], off)["tactile_patch"]
    u = (0.02 - p_O[:, 2] + 4e-4) / sigma  # each point's own whitened distance to the moved face
    assert moved.beyond_k == pytest.approx(np.mean(point_weights(u, "huber", 1.345) < 1.0))
    assert moved.mostly_down and not at_truth.mostly_down and at_truth.beyond_k < 0.35
    from manipgraph.estimators.estimate import Report

    text = str(Report(residuals([f], off)))
    assert "tactile_patch: 100 % of its rows lie beyond 1.345σ" in text and "understates" in text
    plain = tactile_patch(G(0), X(0), TactilePatch(p_S=p_O, sigma=sigma), box, mount=gtsam.Pose3(), point_kernel=None)
    text = str(Report(residuals([plain], off)))  # no kernel at all: the rows count in full, nothing is down-weighted
    assert "no robust kernel is set" in text and "down-weights" not in text
