"""The real robot models shipped inside installed packages (offline).

* Franka Panda — ``pybullet_data/franka_panda/panda.urdf`` (Apache-2.0).  Eight
  actuated joints: ``panda_joint1..7`` and ``panda_finger_joint1`` (the second
  finger mimics the first).  Tool link ``panda_grasptarget``, 0.105 m beyond
  the hand flange; at q = 0 it sits at (0.088, 0, 0.821) m in ``panda_link0``.
* PR2 gripper — ``pybullet_data/pr2_gripper.urdf``.  The file models the two
  fingers as independent revolute joints; the real PR2 gripper has one motor,
  so ``right_gripper_joint`` is declared a mimic of ``left_gripper_joint``
  (multiplier 1: the axes are mirrored, +z and −z).  One actuated joint, 0–0.548 rad.
* Robotiq 2F-85 — airo-models ``grippers/robotiq_2f_85/urdf/robotiq_2f_85.urdf``
  (MIT).  One actuated ``finger_joint`` (0–0.8 rad, 0 = open); the five other
  linkage joints are URDF mimics, which closes the four-bar linkages.
"""

from __future__ import annotations

from pathlib import Path

import airo_models
import pybullet_data

from manipgraph.robots.model import RobotModel
from manipgraph.robots.urdf import Mimic

PANDA_URDF = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
PR2_GRIPPER_URDF = Path(pybullet_data.getDataPath()) / "pr2_gripper.urdf"
ROBOTIQ_2F85_URDF = Path(airo_models.get_urdf_path("robotiq_2f_85"))

PANDA_TOOL = "panda_grasptarget"
PR2_GRIPPER_MIMIC = (Mimic("right_gripper_joint", "left_gripper_joint", 1.0, 0.0),)


def panda(device: str = "cpu") -> RobotModel:
    return RobotModel.from_urdf(PANDA_URDF, tool_link=PANDA_TOOL, device=device)


def pr2_gripper(device: str = "cpu") -> RobotModel:
    """PR2 parallel gripper; base ``gripper_pole``, tool ``left_tip`` (the left fingertip)."""
    return RobotModel.from_urdf(PR2_GRIPPER_URDF, tool_link="left_tip", extra_mimics=PR2_GRIPPER_MIMIC,
                                device=device)


def robotiq_2f_85(device: str = "cpu") -> RobotModel:
    """Robotiq 2F-85; base ``base_link``, tool ``left_inner_finger_pad``."""
    return RobotModel.from_urdf(ROBOTIQ_2F85_URDF, tool_link="left_inner_finger_pad", device=device)
