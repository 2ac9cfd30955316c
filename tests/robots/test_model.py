"""Forward kinematics, Jacobians, joint-noise propagation and input checks of RobotModel."""

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import gtsam
import numpy as np
import pybullet as pb
import pybullet_data
import pytest
import torch

from manipgraph import se3
from manipgraph.errors import ConfigError, MeasurementError, ModelError
from manipgraph.robots.assets import (
    PANDA_URDF,
    PR2_GRIPPER_MIMIC,
    PR2_GRIPPER_URDF,
    ROBOTIQ_2F85_URDF,
    panda,
    pr2_gripper,
    robotiq_2f_85,
)
from manipgraph.robots.hands import four_finger_hand
from manipgraph.robots.model import RobotModel
from manipgraph.robots.urdf import Mimic

BACKENDS = ("compiled", "torch")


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


# ---------------------------------------------------------------- exact float64 reference
# Read from the URDF text here, independently of manipgraph.robots.urdf: every joint's origin as
# Rz(yaw) Ry(pitch) Rx(roll) with its xyz, the motion about / along the unit axis, mimic joints as
# multiplier · driver + offset; FK the plain product along the root → link path, the body Jacobian
# column of joint j the adjoint of (joint frame → link)⁻¹ applied to its unit twist.

def _rot(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _homogeneous(R, p):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


class ReferenceTree:
    def __init__(self, path, extra_mimics=()):
        text = re.sub(r"(</?|\s)drake:", r"\1drake_", Path(path).read_text())  # undeclared namespace prefix
        root = ET.fromstring(text)
        self.joints = {}
        for e in root.findall("joint"):
            o = e.find("origin")
            xyz = [float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()]
            r, p, y = [float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()]
            R = _rot([0, 0, 1], y) @ _rot([0, 1, 0], p) @ _rot([1, 0, 0], r)
            axis = e.find("axis")
            m = e.find("mimic")
            self.joints[e.find("child").get("link")] = dict(
                name=e.get("name"), type=e.get("type"), parent=e.find("parent").get("link"),
                origin=_homogeneous(R, xyz),
                axis=np.array([float(v) for v in (axis.get("xyz") if axis is not None else "1 0 0").split()]),
                mimic=None if m is None else (m.get("joint"), float(m.get("multiplier", 1)), float(m.get("offset", 0))))
        for joint, driver, mult, off in extra_mimics:
            next(j for j in self.joints.values() if j["name"] == joint)["mimic"] = (driver, mult, off)

    def value(self, joint, q):  # q: name → actuated value
        if joint["mimic"] is None:
            return q[joint["name"]]
        driver, mult, off = joint["mimic"]
        return mult * self.value(next(j for j in self.joints.values() if j["name"] == driver), q) + off

    def path(self, link):
        out = []
        while link in self.joints:
            out.insert(0, self.joints[link])
            link = self.joints[link]["parent"]
        return out

    def fk_and_jacobian(self, q, link, actuated):
        T, frames = np.eye(4), []
        for j in self.path(link):
            T = T @ j["origin"]
            if j["type"] != "fixed":
                a = j["axis"] / np.linalg.norm(j["axis"])
                x = self.value(j, q)
                T = T @ (_homogeneous(_rot(a, x), np.zeros(3)) if j["type"] != "prismatic"
                         else _homogeneous(np.eye(3), a * x))
                frames.append((j, T.copy(), a))
        J = np.zeros((6, len(actuated)))
        for j, T_j, a in frames:
            L_T_j = np.linalg.inv(T) @ T_j
            R, p = L_T_j[:3, :3], L_T_j[:3, 3]
            P = np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])
            Ad = np.block([[R, np.zeros((3, 3))], [P @ R, R]])  # [ω; v]
            twist = np.r_[a, 0, 0, 0] if j["type"] != "prismatic" else np.r_[0, 0, 0, a]
            driver, mult = (j["name"], 1.0) if j["mimic"] is None else j["mimic"][:2]
            J[:, actuated.index(driver)] += mult * Ad @ twist
        return T, J


PYBULLET = Path(pybullet_data.getDataPath())
REFERENCE_ROBOTS = {  # name: (URDF, extra mimics, links checked)
    "panda": (PANDA_URDF, (), ("panda_grasptarget", "panda_link4", "panda_leftfinger", "panda_rightfinger")),
    "pr2_gripper": (PR2_GRIPPER_URDF, tuple((m.joint, m.driver, m.multiplier, m.offset) for m in PR2_GRIPPER_MIMIC),
                    ("left_tip", "right_tip")),
    "robotiq_2f_85": (ROBOTIQ_2F85_URDF, (), ("left_inner_finger_pad", "right_inner_finger_pad", "right_outer_finger")),
    "xarm6_with_gripper": (PYBULLET / "xarm" / "xarm6_with_gripper.urdf", (),
                           ("link6", "left_finger", "right_finger", "right_inner_knuckle")),
    "kuka_iiwa": (PYBULLET / "kuka_iiwa" / "model.urdf", (), ("lbr_iiwa_link_7", "lbr_iiwa_link_3")),
}
_MODELS = {}


def reference_model(name, backend):
    if (name, backend) not in _MODELS:
        path, extra, _ = REFERENCE_ROBOTS[name]
        _MODELS[name, backend] = RobotModel.from_urdf(path, tool_link=REFERENCE_ROBOTS[name][2][0], backend=backend,
                                                      extra_mimics=tuple(Mimic(*m) for m in extra))
    return _MODELS[name, backend]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("name", list(REFERENCE_ROBOTS))
def test_fk_and_jacobian_equal_the_float64_reference(name, backend, rng):
    path, extra, links = REFERENCE_ROBOTS[name]
    robot, ref = reference_model(name, backend), ReferenceTree(path, extra)
    assert robot.backend == backend
    Q = np.stack([robot.random_configuration(rng) for _ in range(4)])
    for link in links:
        batch = robot.fk_matrices(Q, link)
        T_b, J_b = robot.jacobian_batch(Q, link)
        for k, q in enumerate(Q):
            T_ref, J_ref = ref.fk_and_jacobian(dict(zip(robot.joint_names, q)), link, list(robot.joint_names))
            np.testing.assert_allclose(robot.fk(q, link).matrix(), T_ref, rtol=0, atol=1e-12)
            np.testing.assert_allclose(batch[k], T_ref, rtol=0, atol=1e-12)
            np.testing.assert_allclose(T_b[k], T_ref, rtol=0, atol=1e-12)
            np.testing.assert_allclose(J_b[k], J_ref, rtol=0, atol=1e-12)


def test_panda_joint_origins_are_exact_on_both_backends():
    # The URDF's 0.333 m to joint 2: float32 would make it 0.3330000042915344.
    for backend in BACKENDS:
        T = reference_model("panda", backend).fk_matrices(np.zeros(8), "panda_link1", check_limits=False)[0]
        assert T[2, 3] == 0.333


def test_fk_links_with_the_root_and_repeats(arm, rng):
    Q = np.stack([random_q(arm, rng) for _ in range(3)])
    out = arm.fk_links(Q, ["panda_link0", "panda_hand", "panda_link0"])
    assert list(out) == ["panda_link0", "panda_hand"]
    np.testing.assert_array_equal(out["panda_link0"], np.broadcast_to(np.eye(4), (3, 4, 4)))
    np.testing.assert_allclose(out["panda_hand"], arm.fk_matrices(Q, "panda_hand"), atol=1e-15)
    T, J = arm.jacobian(Q[0], "panda_link0")
    assert T.equals(gtsam.Pose3(), 0.0) and not J.any()


@pytest.mark.parametrize("backend", BACKENDS)
def test_bad_joints_raise_on_both_backends(backend):
    robot = reference_model("panda", backend)
    with pytest.raises(MeasurementError, match="joint 'panda_joint2' .* is inf"):
        robot.jacobian(np.r_[0, np.inf, 0, -1, 0, 1, 0, 0])
    with pytest.raises(MeasurementError, match=r"joint 'panda_joint4' .* = 0.5 is outside its limits"):
        robot.fk_matrices(np.tile(np.r_[0, 0, 0, 0.5, 0, 1, 0, 0], (3, 1)))
    assert robot.fk_matrices(np.r_[0, 0, 0, 0.5, 0, 1, 0, 0], check_limits=False).shape == (1, 4, 4)


def test_backend_choice_is_checked():
    description = panda().description
    with pytest.raises(ConfigError, match="backend: unknown 'numpy'"):
        RobotModel(description, tool_link="panda_hand", backend="numpy")
    with pytest.raises(ConfigError, match="runs on the CPU"):
        RobotModel(description, tool_link="panda_hand", backend="compiled", device="cuda")
    assert RobotModel(description, tool_link="panda_hand").backend == "compiled"
