"""Kinematic factors: Jacobians (shared checker), noise model, calibration recovery, bad input."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, G, W
from scipy.stats import chi2

from manipgraph import se3
from manipgraph.errors import FactorError, MeasurementError
from manipgraph.factors.kinematic import joint_offset_prior, kinematic_calibration_factor, kinematic_pose_factor
from manipgraph.robots.assets import robotiq_2f_85
from manipgraph.testing import check_jacobians_random
from manipgraph.units import deg, mm

SIGMA_Q = np.r_[np.full(7, 1e-4), 1e-5]  # encoder noise: rad for the arm, m for the finger


def random_q(robot, rng, margin=0.8):
    return robot.random_configuration(rng, margin)


def test_calibration_factor_jacobians_at_20_configurations(arm):
    def build(rng):
        f = kinematic_calibration_factor(G(0), W(0), B(0), arm, random_q(arm, rng), np.full(8, 1e-2)).factor
        v = gtsam.Values()
        v.insert(G(0), se3.random_pose(rng, 1.0, 0.5))
        v.insert(W(0), se3.random_pose(rng, 1.0, 0.5))
        v.insert(B(0), rng.normal(0.0, 0.05, 8))
        return f, v

    assert check_jacobians_random(build, n=20, seed=7, rtol=1e-5, atol=1e-6) == 20


def test_single_joint_gripper_factor_jacobians():
    robot = robotiq_2f_85()

    def build(rng):
        f = kinematic_calibration_factor(G(1), W(1), B(1), robot, rng.uniform(0.1, 0.7, 1), [1e-3], sigma_floor=1e-3).factor
        v = gtsam.Values()
        v.insert(G(1), se3.random_pose(rng, 0.3, 0.05))
        v.insert(W(1), se3.random_pose(rng, 0.3, 0.05))
        v.insert(B(1), rng.normal(0.0, 0.02, 1))
        return f, v

    assert check_jacobians_random(build, n=20, seed=8) == 20


def test_pose_factor_is_prior_with_propagated_covariance(arm, rng):
    q = random_q(arm, rng)
    W_T_Base = se3.random_pose(rng, 0.5, 0.5)
    f = kinematic_pose_factor(G(0), arm, q, SIGMA_Q, W_T_Base=W_T_Base)
    assert f.family == "kinematic"
    f = f.factor
    assert f.prior().equals(W_T_Base * arm.fk(q), 1e-12)
    _, cov = arm.pose_covariance(q, SIGMA_Q)
    R = f.noiseModel().R()
    np.testing.assert_allclose(np.linalg.inv(R.T @ R), cov + 1e-12 * np.eye(6), rtol=1e-6, atol=1e-16)


def test_residual_is_zero_at_truth_and_matches_joint_noise(arm, rng):
    q, b = random_q(arm, rng), rng.normal(0.0, deg(0.5), 8) * np.r_[np.ones(7), 0]
    base = se3.random_pose(rng, 0.2, 0.2)
    v = gtsam.Values()
    v.insert(G(0), base * arm.fk(q))
    v.insert(W(0), base)
    v.insert(B(0), b)
    f = kinematic_calibration_factor(G(0), W(0), B(0), arm, q + b, SIGMA_Q, b0=b).factor
    assert np.abs(f.unwhitenedError(v)).max() < 1e-12


def touch_factor(key, p_G, p_W, sigma):
    """Test-only: the tool probe point p_G touches the known world point p_W."""
    def error(this, values, H):
        p, J = se3.transform_points(values.atPose3(key), p_G[None], jacobian=True)
        if H is not None:
            H[0] = J[0]
        return p[0] - p_W
    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(3, sigma), [key], error)


def test_calibration_recovers_joint_offsets_and_base_offset(arm):
    rng = np.random.default_rng(42)
    b_true = np.r_[deg([0.8, -0.6, 0.9, 0.5, -0.7, 1.0, -0.5]), 0.0]
    base_nominal = gtsam.Pose3()
    base_true = base_nominal * se3.expmap(np.r_[0.0, 0.0, 0.0, mm([4.0, -3.0, 5.0])])
    p_G = np.array([0.08, 0.02, 0.0])  # probe 8 cm off the joint-7 axis, so that b7 is observable
    sigma_touch, sigma_base, sigma_b = mm(0.2), np.r_[np.full(3, deg(2.0)), np.full(3, 0.02)], np.r_[np.full(7, deg(2.0)), 1e-3]
    graph, init = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorPose3(W(0), base_nominal, gtsam.noiseModel.Diagonal.Sigmas(sigma_base)))
    graph.add(joint_offset_prior(B(0), sigma_b, 8).factor)
    for t in range(40):
        q_true = random_q(arm, rng, 0.7)
        q_true[7] = 0.02
        p_W = (base_true * arm.fk(q_true)).transformFrom(p_G) + rng.normal(0.0, sigma_touch, 3)
        q_meas = q_true + b_true + rng.normal(0.0, SIGMA_Q)
        graph.add(kinematic_calibration_factor(G(t), W(0), B(0), arm, q_meas, SIGMA_Q).factor)
        graph.add(touch_factor(G(t), p_G, p_W, sigma_touch))
        init.insert(G(t), base_nominal * arm.fk(q_meas))
    init.insert(W(0), base_nominal)
    init.insert(B(0), np.zeros(8))
    est = gtsam.LevenbergMarquardtOptimizer(graph, init).optimize()
    base_est, b_est = est.atPose3(W(0)), est.atVector(B(0))

    # joint 1 and the base yaw rotate about the same axis: only b1 − ψ is observable
    psi_est = se3.logmap(base_nominal.between(base_est))[2]
    assert abs((b_est[0] - psi_est) - b_true[0]) < deg(0.02)
    np.testing.assert_allclose(b_est[1:7], b_true[1:7], atol=deg(0.03))
    np.testing.assert_allclose(se3.translation(base_est), se3.translation(base_true), atol=mm(0.5))

    marg = gtsam.Marginals(graph, est)
    keys = [W(0), B(0)]
    jm = marg.jointMarginalCovariance(gtsam.KeyVector(keys))
    P = np.block([[jm.at(a, c) for c in keys] for a in keys])
    err = np.r_[base_est.localCoordinates(base_true), b_true - b_est]
    sigma = np.sqrt(np.diag(P))
    assert np.all(np.abs(err) < 3 * sigma)
    assert err @ np.linalg.solve(P, err) < chi2.ppf(0.999, err.size)
    assert sigma[6] > deg(0.5)  # b1 alone stays uncertain (the degenerate direction) ...
    assert sigma[13] == pytest.approx(1e-3, rel=1e-3)  # ... and the finger offset keeps its prior


def test_robust_kernel_is_an_option(arm):
    f = kinematic_pose_factor(G(0), arm, np.zeros(8), SIGMA_Q, robust="huber")
    assert isinstance(f.factor.noiseModel(), gtsam.noiseModel.Robust)


def test_bad_inputs_raise_before_gtsam(arm):
    q = np.zeros(8)
    with pytest.raises(MeasurementError, match="n = 8 actuated joints"):
        kinematic_calibration_factor(G(0), W(0), B(0), arm, np.zeros(7), SIGMA_Q)
    with pytest.raises(MeasurementError, match="joint 'panda_joint2' .* is nan"):
        kinematic_pose_factor(G(0), arm, np.r_[0, np.nan, np.zeros(6)], SIGMA_Q)
    with pytest.raises(FactorError, match="base_key and G_key are the same key"):
        kinematic_calibration_factor(G(0), G(0), B(0), arm, q, SIGMA_Q)
    with pytest.raises(FactorError, match="b0 must be 8 finite"):
        kinematic_calibration_factor(G(0), W(0), B(0), arm, q, SIGMA_Q, b0=np.zeros(3))
    with pytest.raises(MeasurementError, match=r"cov_q must be finite with shape \(8,\)"):
        kinematic_pose_factor(G(0), arm, q, np.full(5, 1e-3))
    with pytest.raises(FactorError, match="sigma_floor"):
        kinematic_pose_factor(G(0), arm, q, SIGMA_Q, sigma_floor=0.0)
    with pytest.raises(FactorError, match="sigma_b: sigmas must be finite and > 0"):
        joint_offset_prior(B(0), -1.0, 8)
    with pytest.raises(FactorError, match="sigma_b: expected 8 sigmas, got 3"):
        joint_offset_prior(B(0), [1e-3] * 3, 8)
    with pytest.raises(MeasurementError, match=r"q_meas: one joint reading of shape \(8,\) per factor, got shape \(2, 8\)"):
        kinematic_pose_factor(G(0), arm, np.zeros((2, 8)), SIGMA_Q)
    with pytest.raises(MeasurementError, match="joint sigmas must all be > 0"):
        kinematic_pose_factor(G(0), arm, q, -np.abs(SIGMA_Q))
    with pytest.raises(FactorError, match=r"W_T_Base \(the arm base in the world\): expected a gtsam.Pose3"):
        kinematic_pose_factor(G(0), arm, q, SIGMA_Q, W_T_Base=np.eye(4))
    f = kinematic_calibration_factor(G(0), W(0), B(0), arm, q, SIGMA_Q).factor
    v = gtsam.Values()
    v.insert(G(0), arm.fk(q))
    v.insert(W(0), gtsam.Pose3())
    v.insert(B(0), np.zeros(3))
    with pytest.raises(FactorError, match="has 3 entries, robot 'panda' has 8 joints"):
        f.error(v)


TCP = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, -0.2, 0.3), np.array([0.01, -0.02, 0.15]))  # link → tool-centre point


def test_a_tcp_offset_moves_the_prior_and_carries_its_covariance(arm, rng):
    """G = FK(q)·tcp: the prior's mean is composed with the offset, and its covariance is the tool link's carried
    to the TCP by the adjoint of tcp⁻¹ (a rigid offset in the link frame; Solà et al. eq. 55)."""
    q = random_q(arm, rng)
    plain, offset = (kinematic_pose_factor(G(0), arm, q, SIGMA_Q, tcp=t, sigma_floor=1e-9).factor for t in (None, TCP))
    assert offset.prior().equals(arm.fk(q).compose(TCP), 1e-12)
    cov = [np.linalg.inv(f.noiseModel().R().T @ f.noiseModel().R()) for f in (plain, offset)]
    Ad = se3.adjoint(TCP.inverse())
    np.testing.assert_allclose(cov[1], Ad @ (cov[0] - 1e-18 * np.eye(6)) @ Ad.T + 1e-18 * np.eye(6),
                               rtol=1e-6, atol=1e-14)


def test_calibration_factor_with_a_tcp_jacobians_and_zero_at_truth(arm):
    def build(rng):
        f = kinematic_calibration_factor(G(0), W(0), B(0), arm, random_q(arm, rng), np.full(8, 1e-2), tcp=TCP).factor
        v = gtsam.Values()
        v.insert(G(0), se3.random_pose(rng, 1.0, 0.5))
        v.insert(W(0), se3.random_pose(rng, 1.0, 0.5))
        v.insert(B(0), rng.normal(0.0, 0.05, 8))
        return f, v

    assert check_jacobians_random(build, n=20, seed=9, rtol=1e-5, atol=1e-6) == 20
    q = random_q(arm, np.random.default_rng(3))
    v = gtsam.Values()
    v.insert(G(0), arm.fk(q).compose(TCP))
    v.insert(W(0), gtsam.Pose3())
    v.insert(B(0), np.zeros(8))
    f = kinematic_calibration_factor(G(0), W(0), B(0), arm, q, SIGMA_Q, tcp=TCP).factor
    assert np.abs(f.unwhitenedError(v)).max() < 1e-12


def test_a_tcp_in_millimetres_is_refused(arm):
    with pytest.raises(FactorError, match=r"tcp.*millimetres"):
        kinematic_pose_factor(G(0), arm, np.zeros(8), SIGMA_Q, tcp=gtsam.Pose3(gtsam.Rot3(), [0.0, 0.0, 150.0]))
