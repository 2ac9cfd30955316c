"""Forward kinematics, Jacobians, joint-noise propagation and input checks of RobotModel."""

import gtsam
import numpy as np
import pybullet as pb
import pytest
import torch

from manipgraph import se3
from manipgraph.errors import MeasurementError, ModelError
from manipgraph.robots.assets import PANDA_URDF, panda, pr2_gripper, robotiq_2f_85
from manipgraph.robots.hands import four_finger_hand


def random_q(robot, rng, margin=0.9):
    return robot.random_configuration(rng, margin)


def fd_jacobian(robot, q, link=None, h=1e-6):
    T0 = robot.fk(q, link)
    cols = []
    for j in range(robot.n_joints):
        e = np.zeros(robot.n_joints)
        e[j] = h
        cols.append((T0.localCoordinates(robot.fk(q + e, link)) - T0.localCoordinates(robot.fk(q - e, link))) / (2 * h))
    return np.stack(cols, axis=1)


def test_panda_tool_point_at_zero(arm):
    assert arm.joint_names[-1] == "panda_finger_joint1" and arm.n_joints == 8
    T = arm.fk(np.zeros(8))
    np.testing.assert_allclose(se3.translation(T), [0.088, 0.0, 0.821], atol=1e-6)
    np.testing.assert_allclose(se3.rotation(T) @ [0, 0, 1], [0, 0, -1], atol=1e-6)  # tool z points down


@pytest.mark.parametrize("make, links", [
    (panda, ("panda_grasptarget", "panda_link4", "panda_rightfinger")),
    (robotiq_2f_85, ("left_inner_finger_pad", "right_inner_finger_pad")),
    (pr2_gripper, ("left_tip", "right_tip")),
    (four_finger_hand, ("f0_distal", "f3_middle")),
])
def test_jacobian_matches_central_differences(make, links, rng):
    robot = make()
    for _ in range(4):
        q = random_q(robot, rng)
        for link in links:
            _, J = robot.jacobian(q, link)
            assert J.shape == (6, robot.n_joints)
            np.testing.assert_allclose(J, fd_jacobian(robot, q, link), atol=1e-7)


def test_jacobian_with_frame_offset_matches_central_differences(arm, rng):
    L_T_X = se3.random_pose(rng, 0.5, 0.1)
    q = random_q(arm, rng)
    T, J = arm.jacobian(q, "panda_link6", L_T_X)
    assert T.equals(arm.fk(q, "panda_link6").compose(L_T_X), 1e-12)
    h, cols = 1e-6, []
    for j in range(8):
        e = np.zeros(8)
        e[j] = h
        cols.append((T.localCoordinates(arm.fk(q + e, "panda_link6") * L_T_X)
                     - T.localCoordinates(arm.fk(q - e, "panda_link6") * L_T_X)) / (2 * h))
    np.testing.assert_allclose(J, np.stack(cols, 1), atol=1e-7)


def test_fk_and_jacobian_match_pybullet(arm, rng):
    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(PANDA_URDF), useFixedBase=True, physicsClientId=cid)
        info = [pb.getJointInfo(body, i, physicsClientId=cid) for i in range(pb.getNumJoints(body, physicsClientId=cid))]
        joint_index = {i[1].decode(): i[0] for i in info}
        link_index = {i[12].decode(): i[0] for i in info}
        movable = [i[0] for i in info if i[2] != pb.JOINT_FIXED]
        for _ in range(5):
            q = random_q(arm, rng)
            for name, value in arm.all_joint_values(q).items():  # mimic finger set explicitly: pybullet has none
                pb.resetJointState(body, joint_index[name], float(value[0]), physicsClientId=cid)
            for link in ("panda_grasptarget", "panda_link5"):
                li = link_index[link]
                state = pb.getLinkState(body, li, computeForwardKinematics=True, physicsClientId=cid)
                T, J = arm.jacobian(q, link)
                np.testing.assert_allclose(se3.translation(T), state[4], atol=1e-6)
                R_pb = np.array(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)
                np.testing.assert_allclose(se3.rotation(T), R_pb, atol=1e-6)
                pos = [pb.getJointState(body, i, physicsClientId=cid)[0] for i in movable]
                zeros = [0.0] * len(pos)
                # localPosition is taken in the URDF link frame (measured: not around the inertial frame)
                Jv, Jw = pb.calculateJacobian(body, li, [0.0, 0.0, 0.0], pos, zeros, zeros, physicsClientId=cid)
                R = se3.rotation(T)
                J_pb = np.vstack([R.T @ np.array(Jw), R.T @ np.array(Jv)])  # world [v; ω] → body [ω; v]
                # pybullet columns: 7 arm joints, finger1, finger2 (= mimic of finger1 here)
                np.testing.assert_allclose(J, J_pb[:, :8] + np.outer(J_pb[:, 8], np.eye(9)[7, :8]), atol=1e-6)
    finally:
        pb.disconnect(cid)


def test_batch_equals_single_calls(arm, rng):
    Q = np.stack([random_q(arm, rng) for _ in range(6)])
    mats = arm.fk_matrices(Q, "panda_link7")
    T_b, J_b = arm.jacobian_batch(Q)
    for k, q in enumerate(Q):
        np.testing.assert_allclose(mats[k], arm.fk(q, "panda_link7").matrix(), atol=1e-14)
        T, J = arm.jacobian(q)
        np.testing.assert_allclose(T_b[k], T.matrix(), atol=1e-14)
        np.testing.assert_allclose(J_b[k], J, atol=1e-14)


def test_fk_links_equals_one_fk_per_link(rng):
    hand = four_finger_hand()
    Q = np.stack([hand.random_configuration(rng) for _ in range(5)])
    links = ["palm", "f0_proximal", "f2_distal", "f3_middle"]
    together = hand.fk_links(Q, links)
    assert list(together) == links
    for link in links:
        np.testing.assert_allclose(together[link], hand.fk_matrices(Q, link), atol=1e-12)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_gpu_matches_cpu(arm, rng):
    Q = np.stack([random_q(arm, rng) for _ in range(64)])
    gpu = panda(device="cuda")
    np.testing.assert_allclose(gpu.fk_matrices(Q), arm.fk_matrices(Q), atol=1e-12)
    np.testing.assert_allclose(gpu.jacobian_batch(Q)[1], arm.jacobian_batch(Q)[1], atol=1e-12)


def test_robotiq_mimic_closes_both_fingers_symmetrically():
    robot = robotiq_2f_85()
    assert robot.joint_names == ("finger_joint",)
    gaps = []
    for q in np.linspace(0.0, 0.8, 5):
        p_l = se3.translation(robot.fk([q], "left_inner_finger_pad"))
        p_r = se3.translation(robot.fk([q], "right_inner_finger_pad"))
        np.testing.assert_allclose(p_l * [-1, -1, 1], p_r, atol=1e-6)  # mirror images through the z axis
        gaps.append(p_r[0] - p_l[0])
    assert np.all(np.diff(gaps) < -0.005) and gaps[0] > 0.085 and gaps[-1] < 0.01
    values = robot.all_joint_values([0.5])
    assert values["left_inner_finger_joint"][0] == pytest.approx(-0.5) and values["right_inner_knuckle_joint"][0] == 0.5
    _, J = robot.jacobian([0.5], "left_inner_finger_pad")
    assert J.shape == (6, 1) and np.linalg.norm(J) > 0.01  # chained through five mimic joints


@pytest.mark.parametrize("correlated", [False, True])
def test_pose_covariance_matches_monte_carlo(arm, rng, correlated):
    q = random_q(arm, rng, 0.7)
    sig = np.full(8, 2e-3)
    cov_q = np.diag(sig ** 2)
    if correlated:
        A = rng.normal(size=(8, 8))
        cov_q = 0.5 * cov_q + 0.5 * (A @ A.T) * (2e-3) ** 2 / 8
    T0, cov = arm.pose_covariance(q, cov_q)
    samples = rng.multivariate_normal(q, cov_q, 20000)
    xi = np.array([T0.localCoordinates(T) for T in arm.fk_batch(samples, check_limits=False)])
    cov_mc = np.cov(xi.T)
    assert np.linalg.norm(cov_mc - cov) / np.linalg.norm(cov) < 0.04
    if not correlated:
        _, cov_sig = arm.pose_covariance(q, sig)  # sigmas form
        np.testing.assert_allclose(cov_sig, cov)


def test_inverse_kinematics_round_trip(arm, rng):
    q_true = random_q(arm, rng, 0.5)
    q0 = q_true + rng.normal(0, 0.1, 8)
    q = arm.inverse_kinematics(arm.fk(q_true), q0)
    assert arm.fk(q).equals(arm.fk(q_true), 1e-9)
    far = gtsam.Pose3(gtsam.Rot3(), np.array([3.0, 0, 0]))
    with pytest.raises(ModelError, match="did not converge"):
        arm.inverse_kinematics(far, q0, max_iter=30)


@pytest.mark.parametrize("q, match", [
    (np.zeros(7), r"shape \(1, 7\).*n = 8 actuated joints"),
    (np.r_[0, 0, np.nan, 0, 0, 0, 0, 0], "joint 'panda_joint3' .* is nan"),
    (np.r_[0, 0, 0, 0.5, 0, 0, 0, 0], r"joint 'panda_joint4' .* = 0.5 is outside its limits \[-3.1416, 0\]"),
    (np.r_[0, 0, 0, 0, 0, 0, 0, 0.05], "joint 'panda_finger_joint1'"),
])
def test_bad_joint_vectors_name_the_joint(arm, q, match):
    with pytest.raises(MeasurementError, match=match):
        arm.fk(q)


def test_unknown_link_and_bad_covariance(arm):
    with pytest.raises(ModelError, match="link 'panda_link9' is not in robot 'panda'"):
        arm.fk(np.zeros(8), "panda_link9")
    with pytest.raises(MeasurementError, match=r"cov_q .*shape \(3,\)"):
        arm.pose_covariance(np.zeros(8), np.ones(3))
    with pytest.raises(MeasurementError, match="use the \\*_batch methods"):
        arm.fk(np.zeros((2, 8)))
