"""The core conventions, each checked against gtsam itself."""

import gtsam
import numpy as np
import pytest

from manipgraph import se3
from manipgraph.errors import MeasurementError


def _random_poses(rng, n=10):
    return [se3.random_pose(rng, sigma_rot=1.0, sigma_t=0.5) for _ in range(n)]


def test_tangent_order_is_rotation_first(rng):
    xi = np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0])
    T = se3.expmap(xi)
    assert np.allclose(se3.translation(T), 0.0)
    assert np.isclose(se3.rotation_angle(se3.rotation(T)), 0.3)


def test_retract_is_right_perturbation_and_local_inverts_it(rng):
    for T in _random_poses(rng):
        xi = rng.normal(size=6) * 0.2
        assert se3.retract(T, xi).equals(T.retract(xi), 1e-12)
        assert se3.retract(T, xi).equals(T.compose(gtsam.Pose3.Expmap(xi)), 1e-12)
        assert np.allclose(se3.local(T, se3.retract(T, xi)), xi, atol=1e-9)
        assert np.allclose(se3.local(T, se3.retract(T, xi)), T.localCoordinates(T.retract(xi)), atol=1e-9)


def test_point_jacobian_matches_gtsam_transform_from(rng):
    for T in _random_poses(rng):
        p = rng.normal(size=(4, 3))
        q, J = se3.transform_points(T, p, jacobian=True)
        for i in range(4):
            H = np.zeros((3, 6), order="F")
            qi = T.transformFrom(p[i], H)
            assert np.allclose(q[i], qi)
            assert np.allclose(J[i], H, atol=1e-12)


def test_inverse_point_jacobian_matches_gtsam_transform_to(rng):
    for T in _random_poses(rng):
        p = rng.normal(size=(4, 3))
        q, J = se3.inverse_transform_points(T, p, jacobian=True)
        for i in range(4):
            H = np.zeros((3, 6), order="F")
            qi = T.transformTo(p[i], H)
            assert np.allclose(q[i], qi)
            assert np.allclose(J[i], H, atol=1e-12)


def test_relative_points_jacobians_by_central_differences(rng):
    h = 1e-6
    for W_T_A, W_T_B in zip(_random_poses(rng, 5), _random_poses(rng, 5)):
        p_A = rng.normal(size=(3, 3)) * 0.1
        p_B, J_A, J_B = se3.relative_points(W_T_A, W_T_B, p_A, jacobian=True)
        assert np.allclose(p_B, se3.inverse_transform_points(W_T_B, se3.transform_points(W_T_A, p_A)))
        for k in range(6):
            e = np.zeros(6)
            e[k] = h
            dA = (se3.relative_points(W_T_A.retract(e), W_T_B, p_A) - se3.relative_points(W_T_A.retract(-e), W_T_B, p_A)) / (2 * h)
            dB = (se3.relative_points(W_T_A, W_T_B.retract(e), p_A) - se3.relative_points(W_T_A, W_T_B.retract(-e), p_A)) / (2 * h)
            assert np.allclose(J_A[:, :, k], dA, atol=1e-7)
            assert np.allclose(J_B[:, :, k], dB, atol=1e-7)


def test_rotate_vectors_jacobian(rng):
    T = se3.random_pose(rng)
    n = rng.normal(size=(3, 3))
    m, J = se3.rotate_vectors(T, n, jacobian=True)
    h = 1e-6
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        d = (se3.rotate_vectors(T.retract(e), n) - se3.rotate_vectors(T.retract(-e), n)) / (2 * h)
        assert np.allclose(J[:, :, k], d, atol=1e-7)
    assert np.allclose(m, n @ se3.rotation(T).T)


def test_adjoint_moves_perturbation_from_right_to_left(rng):
    for T in _random_poses(rng):
        xi = rng.normal(size=6) * 0.1
        right = T.compose(gtsam.Pose3.Expmap(xi))
        left = gtsam.Pose3.Expmap(se3.adjoint(T) @ xi).compose(T)
        assert right.equals(left, 1e-9)


def test_covariance_body_world_round_trip_and_monte_carlo(rng):
    T = se3.random_pose(rng, sigma_t=0.3)
    A = rng.normal(size=(6, 6)) * 0.05
    P_body = A @ A.T + 1e-4 * np.eye(6)
    P_world = se3.cov_body_to_world(T, P_body)
    assert np.allclose(se3.cov_world_to_body(T, P_world), P_body, atol=1e-12)
    # Monte Carlo: samples T·Exp(ξ_b) expressed as Exp(ξ_w)·T have covariance P_world.
    xs = rng.multivariate_normal(np.zeros(6), P_body * 1e-2, size=4000)
    xw = np.array([gtsam.Pose3.Logmap(T.compose(gtsam.Pose3.Expmap(x)).compose(T.inverse())) for x in xs])
    assert np.allclose(np.cov(xw.T), P_world * 1e-2, atol=0.1 * np.abs(P_world * 1e-2).max())


def test_position_covariance_world_is_rotated_translation_block(rng):
    T = se3.random_pose(rng)
    P = np.diag([1e-4, 1e-4, 1e-4, 1e-6, 4e-6, 9e-6])
    R = se3.rotation(T)
    assert np.allclose(se3.position_covariance_world(T, P), R @ np.diag([1e-6, 4e-6, 9e-6]) @ R.T)


def test_skew_is_cross_product(rng):
    a, b = rng.normal(size=(2, 3))
    assert np.allclose(se3.skew(a) @ b, np.cross(a, b))
    batch = rng.normal(size=(5, 3))
    assert np.allclose(np.einsum("nij,j->ni", se3.skew(batch), b), np.cross(batch, b))


def test_pose_rejects_bad_input():
    with pytest.raises(MeasurementError, match=r"R: expected shape \(3, 3\)"):
        se3.pose(np.eye(4), np.zeros(3))
    with pytest.raises(MeasurementError, match="not orthonormal"):
        se3.pose(2 * np.eye(3), np.zeros(3))
    with pytest.raises(MeasurementError, match="NaN"):
        se3.pose(np.eye(3), [0.0, np.nan, 0.0])
    with pytest.raises(MeasurementError, match=r"cov_body must be a 6×6"):
        se3.cov_body_to_world(gtsam.Pose3(), np.eye(3))
    with pytest.raises(MeasurementError, match=r"xi: expected shape \(6,\)"):
        se3.expmap(np.zeros(3))


def test_ros_covariance_round_trip_and_order(rng):
    """ROS [v; θ] about the parent's axes ↔ the library's body-frame [ω; v]: a pure reorder without a pose, an
    exact round trip with one, and σ of the position along the parent's z lands on the body axis that points
    along it."""
    A = rng.normal(size=(6, 6))
    cov_ros = A @ A.T
    plain = se3.cov_from_ros(cov_ros.ravel())
    assert np.allclose(plain[3:, 3:], cov_ros[:3, :3]) and np.allclose(plain[:3, :3], cov_ros[3:, 3:])
    assert np.allclose(plain[:3, 3:], cov_ros[3:, :3])
    T = se3.random_pose(rng)
    assert np.allclose(se3.cov_to_ros(se3.cov_from_ros(cov_ros, T), T), cov_ros)
    # depth σ along the camera's optical axis, object rotated 90° about x: body y axis points along camera −z
    C_T_O = se3.pose(gtsam.Rot3.Rx(np.pi / 2).matrix(), [0.0, 0.0, 0.5])
    body = se3.cov_camera_to_body(C_T_O, np.diag([1e-4] * 3 + [1e-6, 1e-6, 1e-2]))
    assert np.isclose(body[4, 4], 1e-2) and np.isclose(body[5, 5], 1e-6)


def test_camera_covariance_matches_sampled_perturbations(rng):
    """Σ_body from :func:`se3.cov_camera_to_body` is the covariance of ``Log(T̂⁻¹ T)`` for T drawn about C's axes
    (``R = Exp(δθ) R̂``, ``t = t̂ + δt``), to sampling error."""
    C_T_O = se3.random_pose(rng, sigma_t=0.3)
    cov_C = np.diag([1e-4, 4e-4, 1e-4, 1e-6, 1e-6, 1e-4])
    draws = rng.multivariate_normal(np.zeros(6), cov_C, 20000)
    R, t = se3.rotation(C_T_O), se3.translation(C_T_O)
    xi = np.array([se3.local(C_T_O, se3.pose(gtsam.Rot3.Expmap(d[:3]).matrix() @ R, t + d[3:])) for d in draws])
    assert np.allclose(np.cov(xi.T), se3.cov_camera_to_body(C_T_O, cov_C), atol=1e-5, rtol=0.05)  # ~3 sampling σ of a 4e-4 variance


def test_expmap_refuses_a_rotation_vector_in_degrees():
    with pytest.raises(MeasurementError, match=r"xi: rotation angle .*units\.deg"):
        se3.expmap([0.0, 90.0, 0.0, 0.0, 0.0, 0.0])
    assert np.allclose(se3.rotation(se3.expmap([0.0, np.pi / 2, 0, 0, 0, 0])), gtsam.Rot3.Ry(np.pi / 2).matrix())
