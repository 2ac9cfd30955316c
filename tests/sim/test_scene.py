"""The scene simulator: closing until contact, occlusion by the gripper, slips, regrasps, joint noise."""

from pathlib import Path

import numpy as np
import pybullet_data
import pytest

from manipgraph import objects, se3
from manipgraph.errors import MeasurementError, ModelError
from manipgraph.objects import axis_angle
from manipgraph.robots import panda, robotiq_2f_85
from manipgraph.sim.scene import GraspScene


@pytest.fixture(scope="module")
def scene():
    shape = objects.from_urdf(Path(pybullet_data.getDataPath()) / "random_urdfs" / "000" / "000.urdf")
    return GraspScene(shape, robotiq_2f_85(), panda(), seed=3)


def test_fingers_close_until_both_pads_press_the_squeeze(scene):
    scene.grasp(se3.pose(axis_angle([0, 0, 1], 0.3), [0.004, 0.0, 0.14]))  # 4 mm off the closing centre
    pen = scene._penetrations(scene.G_T_O, scene.q_gripper)
    assert np.allclose(pen, scene.squeeze, atol=2e-5)  # centred: both pads press equally
    assert abs(se3.translation(scene.G_T_O)[0]) < 1e-3  # slid back onto the closing centre
    frame = scene.observe()
    assert frame.event == "grasp" and all(g is not None and (g.depth > 0).sum() > 50 for g in frame.gelsight)
    np.testing.assert_allclose(frame.W_T_O.matrix(), frame.W_T_G.compose(frame.G_T_O).matrix(), atol=1e-12)


def test_the_gripper_occludes_the_object_in_the_camera(scene):
    scene.grasp(se3.pose(t=[0.0, 0.0, 0.14]))
    target = se3.translation(scene.W_T_G.compose(scene.G_T_O))
    finger = se3.translation(scene.W_T_G.compose(scene.pads[0].B_T_S(scene.q_gripper)))
    behind_finger = se3.look_at(target + 0.6 * (finger - target) / np.linalg.norm(finger - target), target,
                                up=(0.0, 0.0, 1.0))
    scene.W_T_C = behind_finger  # looking at the object through one finger
    seen = (scene.observe().depth > 0).sum()
    links, scene._link_meshes = scene._link_meshes, {}
    try:
        unoccluded = (scene.observe().depth > 0).sum()
    finally:
        scene._link_meshes, scene.W_T_C = links, None
    assert seen < 0.9 * unoccluded  # the finger hides a fifth of the object


def test_slip_and_regrasp_move_the_object_in_the_hand(scene):
    scene.grasp(se3.pose(t=[0.0, 0.0, 0.14]))
    before = scene.G_T_O
    scene.slip(0.003, np.radians(3.0))
    delta = se3.local(before, scene.G_T_O)
    assert np.degrees(np.linalg.norm(delta[:3])) == pytest.approx(3.0, abs=0.01)
    assert 1e-3 < np.linalg.norm(delta[3:]) < 4e-3  # the slip, less what the re-centring took back
    assert scene.observe().event == "slip" and scene.observe().event == "hold"
    scene.regrasp(se3.pose(axis_angle([1, 0, 0], np.pi / 2), [0.0, 0.0, 0.15]))
    assert scene.observe().event == "regrasp"


def test_joint_readings_carry_their_noise(scene):
    scene.grasp(se3.pose(t=[0.0, 0.0, 0.14]))
    errors = np.array([scene.observe().joints.q - scene.q_arm for _ in range(40)])
    assert np.std(errors) == pytest.approx(scene.joint_sigma, rel=0.2)


def test_impossible_grasps_are_refused(scene):
    with pytest.raises(ModelError, match="does not reach"):
        scene.grasp(se3.pose(t=[0.0, 0.0, 0.40]))  # far beyond the fingertips
    fresh = GraspScene(objects.get("calibration_cube"), robotiq_2f_85(), panda(), seed=0)
    with pytest.raises(MeasurementError, match="grasp"):
        fresh.observe()


def test_a_held_object_creeps_by_the_given_sigmas_at_every_move():
    """``creep``: each move turns and shifts the in-hand pose by ξ ~ N(0, diag(creep²)) in its body frame — the
    random walk of the grasp / slip factor; without it the object stays put; a bad creep is refused."""
    shape = objects.get("calibration_cube")
    creep = np.array([1e-3, 2e-3, 3e-3, 1e-4, 2e-4, 3e-4])
    scene = GraspScene(shape, robotiq_2f_85(), panda(), seed=0, creep=creep)
    scene.grasp(se3.pose(t=[0.0, 0.0, 0.14]))
    steps = []
    for _ in range(400):
        before = scene.G_T_O
        scene.move(scene.q_arm)
        steps.append(se3.local(before, scene.G_T_O))
    ratio = np.std(steps, axis=0) / creep
    assert np.all((ratio > 0.85) & (ratio < 1.15)), ratio
    still = GraspScene(shape, robotiq_2f_85(), panda(), seed=0)
    still.grasp(se3.pose(t=[0.0, 0.0, 0.14]))
    held = still.G_T_O
    still.move(still.q_arm)
    assert still.G_T_O.equals(held, 0.0)
    with pytest.raises(ModelError, match="creep must be 6 sigmas"):
        GraspScene(shape, robotiq_2f_85(), panda(), seed=0, creep=[1e-3] * 5)


def test_a_palm_tof_module_reads_the_held_objects_distance(scene):
    """A VL6180x on the Robotiq's palm looking along the grasp axis reads the distance to the held object's
    surface (the noise-free ray cast of the same pose, within 4σ of its 1 mm noise); a beam aimed away from the
    object returns nothing; a mount on another robot is refused."""
    from manipgraph.robots.sensors import VL6180X_TOF, Mount, frame_looking_along
    from manipgraph.sim.tof import TofSensor

    scene.grasp(se3.pose(axis_angle([0, 0, 1], 0.0), [0.0, 0.0, 0.14]))
    tof = Mount("palm_tof", VL6180X_TOF, scene.gripper, "base_link",
                frame_looking_along((0.0, 0.0, 0.09), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0)))
    beams = scene.tof(tof, [[0.0, 0.0, 1.0], [0.0, 0.999, 0.0447]])
    expected = TofSensor().expected(scene.raycaster, tof.B_T_S(scene.q_gripper).between(scene.G_T_O),
                                    np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))
    assert beams.sensor == "palm_tof" and beams.returned.tolist() == [True, False]
    assert expected.returned[0] and abs(beams.range[0] - expected.range[0]) < 4e-3
    assert 0.0 < beams.range[0] < 0.09  # the object sits between the palm module and the grasp centre + 4 cm
    with pytest.raises(ModelError, match="not on the scene's gripper"):
        scene.tof(Mount("arm_tof", VL6180X_TOF, scene.arm, "panda_link8", tof.L_T_S))
    with pytest.raises(MeasurementError, match="directions_S"):
        scene.tof(tof, [0.0, 0.0, 1.0])
