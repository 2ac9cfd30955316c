"""Grasp/slip, regrasp/handover and new-grasp factors: Jacobians, held-object tracking, frames of the disturbance."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import G, X

from manipgraph import se3
from manipgraph.errors import FactorError
from manipgraph.factors.motion import grasp_prior, grasp_slip, regrasp
from manipgraph.testing import check_jacobians_random

SLIP = np.array([0.01, 0.01, 0.01, 0.001, 0.001, 0.001])
KEYS = (X(0), X(1), G(0), G(1))


def _values(poses):
    v = gtsam.Values()
    for k, T in zip(KEYS, poses):
        v.insert(k, T)
    return v


def _held(rng, slip_xi):
    """Gripper poses at t, t+1 and the object held with in-hand pose H, slipping by ``slip_xi``."""
    G_t, G_next, H = (se3.random_pose(rng, sigma_t=0.5) for _ in range(3))
    return [G_t.compose(H), G_next.compose(H).compose(se3.expmap(slip_xi)), G_t, G_next]


def test_slip_jacobians_at_random_and_degenerate_configurations():
    cases = iter(["random"] * 14 + ["rigid"] * 3 + ["near_pi"] * 4 + ["tiny"] * 3)

    def build(rng):
        case = next(cases)
        if case == "random":
            poses = [se3.random_pose(rng) for _ in range(4)]
        elif case == "rigid":  # zero residual: the Log is at its identity
            poses = _held(rng, np.zeros(6))
        elif case == "near_pi":  # slip rotation of ~172°: LogmapDerivative near its singularity
            axis = rng.normal(size=3)
            poses = _held(rng, np.r_[3.0 * axis / np.linalg.norm(axis), rng.normal(0, 0.1, 3)])
        else:
            poses = _held(rng, rng.normal(0, 1e-5, 6))
        return grasp_slip(*KEYS, sigmas=SLIP).factor, _values(poses)

    assert check_jacobians_random(build, n=24, seed=3) == 24


def test_slip_residual_is_the_in_hand_motion(rng):
    xi = np.array([0.02, -0.01, 0.03, 0.004, 0.0, -0.002])
    f = grasp_slip(*KEYS, sigmas=SLIP)
    assert f.family == "grasp_slip"
    assert np.allclose(f.factor.unwhitenedError(_values(_held(rng, np.zeros(6)))), 0.0, atol=1e-12)
    assert np.allclose(f.factor.unwhitenedError(_values(_held(rng, xi))), xi, atol=1e-12)


def test_held_object_is_tracked_through_known_gripper_motion(rng):
    """Gripper poses known (tight priors), object pose only at t=0: slip factors carry it along."""
    G_T_O = se3.random_pose(rng, sigma_t=0.05)
    W_T_G = [se3.random_pose(rng, sigma_t=0.3) for _ in range(5)]
    graph, init = gtsam.NonlinearFactorGraph(), gtsam.Values()
    tight = gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)
    for t, T in enumerate(W_T_G):
        graph.add(gtsam.PriorFactorPose3(G(t), T, tight))
        init.insert(G(t), T)
        init.insert(X(t), se3.random_pose(rng, sigma_rot=0.3, sigma_t=0.1).compose(T.compose(G_T_O)))
        if t:
            graph.add(grasp_slip(X(t - 1), X(t), G(t - 1), G(t), sigmas=SLIP).factor)
    graph.add(gtsam.PriorFactorPose3(X(0), W_T_G[0].compose(G_T_O), tight))
    est = gtsam.LevenbergMarquardtOptimizer(graph, init).optimize()
    for t, T in enumerate(W_T_G):
        assert np.linalg.norm(se3.local(T.compose(G_T_O), est.atPose3(X(t)))) < 1e-6


def test_regrasp_is_an_identity_between_with_the_disturbance_covariance():
    f = regrasp(X(0), X(1), sigmas=SLIP)
    assert f.family == "regrasp" and isinstance(f.factor, gtsam.BetweenFactorPose3)
    assert f.factor.measured().equals(gtsam.Pose3(), 1e-12)
    xi = np.array([0.0, 0.02, 0.0, 0.003, 0.0, 0.0])
    v = gtsam.Values()
    v.insert(X(0), se3.expmap([0.3, 0.1, 0.2, 1.0, 2.0, 0.5]))
    v.insert(X(1), v.atPose3(X(0)).compose(se3.expmap(xi)))
    assert np.isclose(2 * f.factor.error(v), np.sum((xi / SLIP) ** 2))


def test_regrasp_disturbance_in_the_new_gripper_frame(rng):
    """A disturbance ξ_G of the new gripper moves the object by Ad(G_T_O⁻¹) ξ_G; it is whitened by Σ_G."""
    G_T_O = se3.expmap([0.4, -1.2, 0.7, 0.0, 0.03, 0.08])
    sig_G = np.array([0.05, 0.02, 0.01, 0.002, 0.004, 0.001])
    W_T_G = se3.random_pose(rng)
    f = regrasp(X(0), X(1), sigmas=sig_G, G_T_O=G_T_O)
    plain = regrasp(X(0), X(1), sigmas=sig_G)
    for xi_G in rng.normal(0, 1, (5, 6)) * sig_G:
        v = gtsam.Values()
        v.insert(X(0), W_T_G.compose(G_T_O))
        v.insert(X(1), W_T_G.compose(se3.expmap(xi_G)).compose(G_T_O))
        assert np.isclose(2 * f.factor.error(v), np.sum((xi_G / sig_G) ** 2), rtol=1e-6)
        assert not np.isclose(2 * plain.factor.error(v), np.sum((xi_G / sig_G) ** 2), rtol=1e-2)


def test_grasp_prior_whitens_the_in_hand_disturbance_in_the_gripper_frame(rng):
    """A new grasp at the planned G_T_O, disturbed by ξ_G in the gripper's frame (G⁻¹X = Exp(ξ_G) G_T_O), is
    whitened by Σ_G wherever the arm holds it; the world pose of the object before the grasp plays no part."""
    G_T_O = se3.expmap([0.4, -1.2, 0.7, 0.0, 0.03, 0.08])
    sig_G = np.array([0.05, 0.02, 0.01, 0.002, 0.004, 0.001])
    f = grasp_prior(G(1), X(1), G_T_O, sigmas=sig_G)
    assert f.family == "grasp_prior" and isinstance(f.factor, gtsam.BetweenFactorPose3)
    for xi_G in rng.normal(0, 1, (5, 6)) * sig_G:
        W_T_G = se3.random_pose(rng, sigma_t=0.5)
        v = gtsam.Values()
        v.insert(G(1), W_T_G)
        v.insert(X(1), W_T_G.compose(se3.expmap(xi_G)).compose(G_T_O))
        assert np.isclose(2 * f.factor.error(v), np.sum((xi_G / sig_G) ** 2), rtol=1e-6)
    with pytest.raises(FactorError, match="grasp_prior: G_T_O must be a finite gtsam.Pose3"):
        grasp_prior(G(1), X(1), np.eye(4), sigmas=sig_G)
    with pytest.raises(FactorError, match="same key"):
        grasp_prior(G(1), G(1), G_T_O, sigmas=sig_G)


def test_robust_kernel_is_applied():
    f = grasp_slip(*KEYS, sigmas=SLIP, robust="huber")
    assert isinstance(f.factor.noiseModel(), gtsam.noiseModel.Robust)


@pytest.mark.parametrize("build, msg", [
    (lambda: grasp_slip(X(0), X(0), G(0), G(1), sigmas=SLIP), "X_next_key and X_key are the same key x0"),
    (lambda: grasp_slip(X(0), X(1), X(1), G(1), sigmas=SLIP), "G_key and X_next_key are the same key x1"),
    (lambda: grasp_slip(X(0), X(1), G(0), 1.5, sigmas=SLIP), "G_next_key must be a GTSAM key"),
    (lambda: grasp_slip(*KEYS, sigmas=[np.nan] * 6), "grasp_slip: noise: sigmas must be finite"),
    (lambda: grasp_slip(*KEYS, sigmas=[0.1] * 5), "expected 6 sigmas, got 5"),
    (lambda: grasp_slip(*KEYS), "give exactly one of sigmas= or covariance="),
    (lambda: grasp_slip(*KEYS, covariance=np.eye(3)), r"covariance must be square \(6×6\)"),
    (lambda: regrasp(X(2), X(2), sigmas=SLIP), "X_next_key and X_key are the same key x2"),
    (lambda: regrasp(X(0), X(1), sigmas=SLIP, G_T_O=np.eye(4)), "G_T_O must be a finite gtsam.Pose3"),
    (lambda: regrasp(X(0), X(1), sigmas=SLIP, G_T_O=gtsam.Pose3(gtsam.Rot3(), np.array([0.0, np.inf, 0.0]))),
     "G_T_O must be a finite gtsam.Pose3"),
    (lambda: regrasp(X(0), X(1), covariance=-np.eye(6), G_T_O=gtsam.Pose3()), "positive definite"),
])
def test_bad_input_is_refused_naming_the_field(build, msg):
    with pytest.raises(FactorError, match=msg):
        build()
