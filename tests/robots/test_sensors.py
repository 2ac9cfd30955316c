"""Sensor mounts, sensor layouts of the seed hands and the two-arm Rubik's cell."""

from pathlib import Path

import gtsam
import numpy as np
import pytest

from manipgraph import se3
from manipgraph.errors import ModelError
from manipgraph.robots.assets import pr2_gripper, robotiq_2f_85
from manipgraph.robots.cell import HOME_STANDOFF, rubiks_cell
from manipgraph.robots.hands import (
    baxter_gripper,
    baxter_ir_array,
    four_finger_contacts,
    four_finger_hand,
    pr2_fingertip_tof,
    robotiq_inhand_sensors,
)
from manipgraph.robots.sensors import GELSIGHT, KINECT_V1, VL6180X_TOF, ContactSensor, Mount, RangeSensor


def beam(mount, q):
    return se3.rotation(mount.B_T_S(q))[:, 2]


def test_range_and_camera_models_are_si():
    assert (VL6180X_TOF.min_range, VL6180X_TOF.max_range, VL6180X_TOF.sigma_range) == (0.01, 0.1, 0.001)
    np.testing.assert_allclose(KINECT_V1.K, [[525, 0, 319.5], [0, 525, 239.5], [0, 0, 1]])
    assert GELSIGHT.image_shape == (240, 320)


def test_pr2_fingertip_has_six_tof_modules_tip_sides_pad():
    gripper = pr2_gripper()
    mounts = pr2_fingertip_tof(gripper)
    assert [m.name for m in mounts] == ["tof_tip", "tof_side_pz_0", "tof_side_pz_1", "tof_side_nz_0",
                                        "tof_side_nz_1", "tof_pad"]
    q = [0.0]  # closed: the pad faces the right fingertip
    p_right = se3.translation(gripper.fk(q, "right_tip"))
    pad = mounts[-1].B_T_S(q)
    assert np.dot(beam(mounts[-1], q), p_right - se3.translation(pad)) > 0
    np.testing.assert_allclose(beam(mounts[0], q), [1, 0, 0], atol=1e-9)  # tip looks along the finger
    assert np.dot(beam(mounts[1], q), beam(mounts[3], q)) == pytest.approx(-1.0)  # opposite sides


def test_baxter_ir_array_seven_per_finger_plus_tips_facing_each_other():
    gripper = baxter_gripper()
    mounts = baxter_ir_array(gripper)
    assert len(mounts) == 16 and gripper.joint_names == ("l_finger_joint",)
    q = [0.02]
    left = [m for m in mounts if m.name.startswith("ir_l") and "tip" not in m.name]
    right = [m for m in mounts if m.name.startswith("ir_r") and "tip" not in m.name]
    assert len(left) == len(right) == 7
    for ml, mr in zip(left, right):
        p_l, p_r = se3.translation(ml.B_T_S(q)), se3.translation(mr.B_T_S(q))
        assert np.linalg.norm(p_r - p_l) == pytest.approx(0.010 + 2 * 0.02)  # closed gap + 2 × opening
        d = (p_r - p_l) / np.linalg.norm(p_r - p_l)
        np.testing.assert_allclose(beam(ml, q), d, atol=1e-12)
        np.testing.assert_allclose(beam(mr, q), -d, atol=1e-12)


def test_four_finger_hand_has_thirteen_contacts_and_closes_inwards():
    hand = four_finger_hand()
    mounts = four_finger_contacts(hand)
    assert len(mounts) == 13 and hand.n_joints == 4
    open_q, closed_q = np.zeros(4), np.full(4, 0.8)
    for m in mounts[1:]:
        r_open = np.linalg.norm(se3.translation(m.B_T_S(open_q))[:2])
        r_closed = np.linalg.norm(se3.translation(m.B_T_S(closed_q))[:2])
        assert r_closed < r_open  # flexion moves every phalanx towards the palm axis
        p = se3.translation(m.B_T_S(open_q))
        assert np.dot(beam(m, open_q)[:2], -p[:2]) > 0  # sensor normals face the palm axis


def test_robotiq_cameras_see_grasp_centre_and_gelsights_face_each_other():
    robot = robotiq_2f_85()
    cams = [m for m in robotiq_inhand_sensors(robot) if m.name.startswith("palm_camera")]
    pads = [m for m in robotiq_inhand_sensors(robot) if m.name.startswith("gelsight")]
    q = [0.4]
    for cam in cams:
        p_C = cam.B_T_S(q).transformTo(np.array([0.0, 0.0, 0.14]))
        u = cam.sensor.K @ (p_C / p_C[2])
        np.testing.assert_allclose(u[:2], [cam.sensor.cx, cam.sensor.cy], atol=1e-6)
    p_l, p_r = (se3.translation(m.B_T_S(q)) for m in pads)
    np.testing.assert_allclose(beam(pads[0], q), (p_r - p_l) / np.linalg.norm(p_r - p_l), atol=1e-3)
    np.testing.assert_allclose(beam(pads[1], q), (p_l - p_r) / np.linalg.norm(p_r - p_l), atol=1e-3)


def test_mount_world_pose_and_jacobian(rng):
    gripper = pr2_gripper()
    mount = pr2_fingertip_tof(gripper)[0]
    W_T_B = se3.random_pose(rng, 1.0, 1.0)
    q = np.array([0.3])
    W_T_S = mount.W_T_S(q, W_T_B)
    assert W_T_S.equals(W_T_B * gripper.fk(q, "left_tip") * mount.L_T_S, 1e-12)
    T, J = mount.jacobian(q)
    h = 1e-6
    J_fd = (T.localCoordinates(mount.B_T_S(q + h)) - T.localCoordinates(mount.B_T_S(q - h))) / (2 * h)
    np.testing.assert_allclose(J[:, 0], J_fd, atol=1e-8)


def test_bad_mounts():
    with pytest.raises(ModelError, match="link 'no_such_link' is not in robot"):
        Mount("x", VL6180X_TOF, pr2_gripper(), "no_such_link", gtsam.Pose3())
    with pytest.raises(ModelError, match="must be 'world'"):
        Mount("x", RangeSensor("ir", 0.0, 1.0, 0.1), None, "palm", gtsam.Pose3())
    world = Mount("cam", KINECT_V1, None, "world", gtsam.Pose3())
    with pytest.raises(ModelError, match="fixed in the world"):
        world.jacobian(np.zeros(1))


def test_rubiks_cell_home_grippers_face_each_other_around_the_cube():
    cell = rubiks_cell()
    G_l, G_r = (arm.W_T_G(arm.q_home) for arm in cell.arms)
    for G in (G_l, G_r):
        np.testing.assert_allclose(np.linalg.norm(se3.translation(G) - cell.W_p_cube_home), HOME_STANDOFF, atol=1e-8)
    z_l, z_r = se3.rotation(G_l)[:, 2], se3.rotation(G_r)[:, 2]
    np.testing.assert_allclose(z_l, -z_r, atol=1e-8)
    np.testing.assert_allclose(se3.rotation(G_l)[:, 2], (cell.W_p_cube_home - se3.translation(G_l)) / HOME_STANDOFF,
                               atol=1e-8)
    # the fingertip ToF tip beam of each closed gripper points at the cube, 15 mm past the grasp centre
    for arm, G in zip(cell.arms, (G_l, G_r)):
        tip = next(m for m in arm.sensors if m.name == "tof_tip")
        W_T_S = G * arm.G_T_S(tip, [0.0])
        to_cube = cell.W_p_cube_home - se3.translation(W_T_S)
        assert np.dot(se3.rotation(W_T_S)[:, 2], to_cube) / np.linalg.norm(to_cube) > 0.99
    C = cell.head_camera.W_T_S()
    p_C = C.transformTo(cell.W_p_cube_home)
    np.testing.assert_allclose(p_C[:2], 0.0, atol=1e-9)
    assert p_C[2] > 0
    # a base calibration change moves the gripper rigidly
    delta = gtsam.Pose3(gtsam.Rot3(), np.array([0.003, 0.0, 0.0]))
    moved = cell.left.W_T_G(cell.left.q_home, cell.left.W_T_B * delta)
    assert np.linalg.norm(se3.translation(moved) - se3.translation(G_l)) == pytest.approx(0.003)


def test_a_mounts_pose_in_the_tool_frame_follows_the_fingers_not_the_arm():
    """The xArm6 gripper of pybullet's data: a pad on the left finger (L_T_S 26 mm in, 45 mm out) seen from the
    gripper base link.  The arm's joints do not move it; closing the gripper (drive_joint, with five mimic joints)
    brings it towards the gripper's axis; a pad on the tool link itself is just its L_T_S."""
    import pybullet_data

    from manipgraph.robots.model import RobotModel

    robot = RobotModel.from_urdf(Path(pybullet_data.getDataPath()) / "xarm" / "xarm6_with_gripper.urdf",
                                 tool_link="xarm_gripper_base_link")
    L_T_S = se3.pose(np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]), [0.0, -0.026, 0.045])  # +z inwards
    pad = Mount("left pad", ContactSensor(0.015, 0.02), robot, "left_finger", L_T_S)
    rng = np.random.default_rng(4)
    open_, closed = np.r_[robot.random_configuration(rng)[:6], 0.1], np.r_[robot.random_configuration(rng)[:6], 0.8]
    moved_arm = np.r_[robot.random_configuration(rng)[:6], 0.1]
    assert pad.G_T_S(open_).equals(pad.G_T_S(moved_arm), 1e-9)
    y_open, y_closed = pad.G_T_S(open_).translation()[1], pad.G_T_S(closed).translation()[1]
    assert 0.0 < y_closed < y_open  # the left pad closes towards the axis
    np.testing.assert_allclose(pad.G_T_S(closed).rotation().matrix()[:, 2], [0.0, -1.0, 0.0], atol=1e-6)  # faces it
    tcp = gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, 0.158]))
    assert np.allclose(pad.G_T_S(closed, tcp=tcp).translation(), pad.G_T_S(closed).translation() - [0, 0, 0.158])
    on_tool = Mount("wrist", ContactSensor(0.015, 0.02), robot, "xarm_gripper_base_link", L_T_S)
    assert on_tool.G_T_S(closed).equals(L_T_S, 1e-9)
