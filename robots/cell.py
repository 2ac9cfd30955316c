"""The two-arm cell of the Rubik's-cube scenario (the pre-touch Rubik's cube thesis, ch. 3), as a parametric model.

Seed 004 solves the cube with a PR2: one gripper holds the cube, the other
turns a face, the cube is handed over between them, and both arms return to a
"home" pose between manipulations.  No PR2 arm URDF ships offline, so each arm
is the **Franka Panda 7-DoF chain** (the PR2 arm is 7-DoF too) carrying a
**PR2 gripper** (pybullet's ``pr2_gripper.urdf``) whose grasp centre is put on
``panda_grasptarget``.  The Panda's own finger joint stays in the joint vector
(it moves nothing on the tool chain: its Jacobian column is zero).

Frames (all in metres):

* ``W`` — cell frame: origin on the mounting plane midway between the arm
  bases, z up, x towards the head camera's side.
* ``Bk`` — base of arm k (``left``: (0, +0.55, 0), yaw −90°, facing −y;
  ``right``: (0, −0.55, 0), yaw +90°).  ``W_T_Bk`` is a calibration variable;
  the values here are nominal.
* ``G`` — gripper (grasp) frame = ``panda_grasptarget``: z the approach
  direction, y the PR2 fingers' closing direction.  ``G_T_P`` places the PR2
  gripper's ``gripper_pole`` so that the fingertip-pad centre (0.305, 0, 0) m
  of the pole frame falls on G's origin, the fingers along +z.
* Home: each gripper 60 mm from the cube centre (0, 0, 0.60) m, approaching it
  horizontally; joint values by inverse kinematics.
* Head camera: a Kinect 0.6 m in front of and 0.35 m above the cube, looking at it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from manipgraph import se3
from manipgraph.robots.assets import panda, pr2_gripper
from manipgraph.robots.hands import pr2_fingertip_tof
from manipgraph.robots.model import RobotModel
from manipgraph.robots.sensors import KINECT_V1, Mount, frame_looking_along

CUBE_HOME_W = np.array([0.0, 0.0, 0.60])
HOME_STANDOFF = 0.060  # m, gripper origin to cube centre at home
BASE_HALF_SPACING = 0.55  # m
PR2_PAD_CENTRE_P = 0.305  # m along the pole: finger joints at 0.2 + fingertip pad centre at 0.105
# Start of the home IK (tool pointing forward); found once by hand, any nearby value converges.
_IK_START = np.array([0.0, -0.5, 0.0, -2.6, 0.0, 3.6, 0.785, 0.02])


@dataclass(eq=False)
class CellArm:
    """One arm of the cell: FK of its gripper and fingertip sensors in the world."""

    name: str
    arm: RobotModel
    gripper: RobotModel
    W_T_B: gtsam.Pose3  # nominal base pose (calibration variable)
    q_home: np.ndarray
    G_T_P: gtsam.Pose3 = field(default_factory=lambda: se3.pose(
        np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]), [0.0, 0.0, -PR2_PAD_CENTRE_P]))
    sensors: list[Mount] = field(default_factory=list)  # on the PR2 gripper (fingertip ToF)

    def W_T_G(self, q_arm: ArrayLike, W_T_B: gtsam.Pose3 | None = None) -> gtsam.Pose3:
        return (self.W_T_B if W_T_B is None else W_T_B).compose(self.arm.fk(q_arm))

    def G_T_S(self, mount: Mount, q_gripper: ArrayLike) -> gtsam.Pose3:
        """Pose of a gripper-mounted sensor in the gripper frame G."""
        return self.G_T_P.compose(mount.B_T_S(q_gripper))


@dataclass(eq=False)
class TwoArmCell:
    left: CellArm
    right: CellArm
    head_camera: Mount
    W_p_cube_home: np.ndarray

    @property
    def arms(self) -> tuple[CellArm, CellArm]:
        return self.left, self.right


def rubiks_cell() -> TwoArmCell:
    """The nominal cell described in the module docstring."""
    arms = {}
    for name, sign in (("left", 1.0), ("right", -1.0)):
        W_T_B = gtsam.Pose3(gtsam.Rot3.Yaw(-sign * np.pi / 2), np.array([0.0, sign * BASE_HALF_SPACING, 0.0]))
        arm, gripper = panda(), pr2_gripper()
        approach = np.array([0.0, -sign, 0.0])  # towards the cube
        W_T_G_home = se3.pose(np.column_stack([[0.0, 0.0, 1.0], np.cross(approach, [0.0, 0.0, 1.0]), approach]),
                              CUBE_HOME_W - HOME_STANDOFF * approach)
        q_home = arm.inverse_kinematics(W_T_B.inverse().compose(W_T_G_home), _IK_START)
        arms[name] = CellArm(name, arm, gripper, W_T_B, q_home, sensors=pr2_fingertip_tof(gripper))
    cam_origin = CUBE_HOME_W + np.array([0.6, 0.0, 0.35])
    head = Mount("head_camera", KINECT_V1, None, "world",
                 frame_looking_along(cam_origin, CUBE_HOME_W - cam_origin, (0.0, 1.0, 0.0)))
    return TwoArmCell(arms["left"], arms["right"], head, CUBE_HOME_W.copy())
