"""manipgraph.robots — kinematic models from URDF (pytorch-kinematics), grippers, sensor mounts,
joint-noise propagation and the two-arm Rubik's cell.  See docs/architecture.md."""

from manipgraph.robots.assets import panda, pr2_gripper, robotiq_2f_85
from manipgraph.robots.model import RobotModel
from manipgraph.robots.sensors import Mount
from manipgraph.robots.urdf import Mimic, load_urdf, parse_urdf

__all__ = ["Mimic", "Mount", "RobotModel", "load_urdf", "panda", "parse_urdf", "pr2_gripper", "robotiq_2f_85"]
