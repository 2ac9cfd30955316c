"""Grippers and hands of the seed experiments, with their sensor layouts.

Real URDFs are used where one ships offline (PR2 gripper, Robotiq 2F-85, see
:mod:`manipgraph.robots.assets`).  Where none exists the model is
*parametric*: a URDF generated from the documented dimensions below and loaded
through the same loader, so FK, Jacobians and mimic joints behave identically.
The dimensions are nominal (the seeds give layouts, not drawings); each
function's docstring states them.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from manipgraph.robots.model import RobotModel
from manipgraph.robots.sensors import (
    ELP_PALM_CAMERA,
    FINGER_IR,
    GELSIGHT,
    PALM_CONTACT,
    PHALANX_CONTACT,
    VL6180X_TOF,
    Mount,
    frame_looking_along,
)
from manipgraph.units import mm


def pr2_fingertip_tof(gripper: RobotModel) -> list[Mount]:
    """Six VL6180x modules of the optical pre-touch fingertip on ``left_tip`` (the pre-touch Rubik's cube
    thesis, ch. 2, Fig. 2.3).

    The casing replaces the PR2 fingertip (pybullet's ``left_tip`` box: 30 × 10 × 20 mm
    centred at (105, −5, 0) mm; x along the finger, −y towards the other finger,
    z lateral).  Modules: ``tip`` at the end face (x = 120 mm) looking along +x;
    two per lateral side (``side_pz_0/1``, ``side_nz_0/1`` at x = 97 and 113 mm,
    z = ±10 mm) looking along ±z; ``pad`` in the grasping face (y = −10 mm)
    looking along −y.  Main board 29 × 16.5 mm, secondary boards 8.25 × 5.75 mm.
    """
    x_axis, y_axis, z_axis = np.eye(3)
    layout = [("tip", (0.120, -0.005, 0.0), x_axis, z_axis)]
    for side, sign in (("pz", 1.0), ("nz", -1.0)):
        for k, x in enumerate((0.097, 0.113)):
            layout.append((f"side_{side}_{k}", (x, -0.005, sign * 0.010), sign * z_axis, x_axis))
    layout.append(("pad", (0.105, -0.010, 0.0), -y_axis, x_axis))
    return [Mount(f"tof_{name}", VL6180X_TOF, gripper, "left_tip", frame_looking_along(o, d, hint))
            for name, o, d, hint in layout]


def robotiq_inhand_sensors(robotiq: RobotModel) -> list[Mount]:
    """Two palm cameras and two GelSight pads on the Robotiq 2F-85 (the in-hand RGB+GelSight paper, Fig. 1).

    Cameras on the palm's upper and lower flat areas, (0, ±40, 75) mm in
    ``base_link`` (the fingers close along x, the palm spans ±37.5 mm in y),
    each aimed at the grasp centre (0, 0, 140) mm.  GelSight surfaces on the inner
    face of each ``*_inner_finger_pad`` box (22 × 6.35 × 37.5 mm): origin at
    y = −3.175 mm, +z along −y (towards the other finger), x along the pad width.
    """
    target = np.array([0.0, 0.0, 0.140])
    mounts = []
    for k, y in enumerate((0.040, -0.040)):
        origin = np.array([0.0, y, 0.075])
        mounts.append(Mount(f"palm_camera_{k + 1}", ELP_PALM_CAMERA, robotiq, "base_link",
                            frame_looking_along(origin, target - origin, (1.0, 0.0, 0.0))))
    for side in ("left", "right"):
        mounts.append(Mount(f"gelsight_{side}", GELSIGHT, robotiq, f"{side}_inner_finger_pad",
                            frame_looking_along((0.0, -mm(6.35) / 2, 0.0), (0.0, -1.0, 0.0), (1.0, 0.0, 0.0))))
    return mounts


# Baxter electric parallel gripper with the sensorised fingers of the RGB-D/proximity thesis (nominal dimensions).
BAXTER_FINGER_LENGTH = 0.100  # m, along +z (out of the gripper)
BAXTER_FINGER_TRAVEL = 0.040  # m per finger
BAXTER_CLOSED_GAP = 0.010  # m between the inner faces when closed
BAXTER_IR_Z = tuple(0.020 + 0.012 * k for k in range(7))  # seven IR sensors along each finger


def baxter_gripper() -> RobotModel:
    """Parametric Baxter parallel gripper: base ``gripper_base``, fingers ``l_finger`` / ``r_finger``.

    One actuated prismatic joint ``l_finger_joint`` (0–40 mm opening per finger,
    along +y); ``r_finger_joint`` mimics it along −y.  Finger frames sit at the
    inner face of each finger's root; fingers are 100 mm long along +z.
    """
    half = BAXTER_CLOSED_GAP / 2
    joints = [("l_finger_joint", "prismatic", "gripper_base", "l_finger", (0, half, 0), (0, 0, 0), (0, 1, 0),
               (0.0, BAXTER_FINGER_TRAVEL), None),
              ("r_finger_joint", "prismatic", "gripper_base", "r_finger", (0, -half, 0), (0, 0, 0), (0, -1, 0),
               (0.0, BAXTER_FINGER_TRAVEL), ("l_finger_joint", 1.0))]
    return RobotModel.from_urdf_string(_urdf("baxter_ir_gripper", ["gripper_base", "l_finger", "r_finger"], joints),
                                       tool_link="gripper_base")


def baxter_ir_array(gripper: RobotModel) -> list[Mount]:
    """Seed 001, sec. 3: seven IR sensors in the inner side of each finger, looking at the other finger,
    plus one tip sensor per finger looking along the finger (+z, down when the gripper points down)."""
    mounts = []
    for side, inward in (("l", -1.0), ("r", 1.0)):
        link = f"{side}_finger"
        for k, z in enumerate(BAXTER_IR_Z):
            mounts.append(Mount(f"ir_{side}{k}", FINGER_IR, gripper, link,
                                frame_looking_along((0.0, 0.0, z), (0.0, inward, 0.0), (0.0, 0.0, 1.0))))
        mounts.append(Mount(f"ir_{side}_tip", FINGER_IR, gripper, link,
                            frame_looking_along((0.0, -inward * 0.005, BAXTER_FINGER_LENGTH), (0.0, 0.0, 1.0),
                                                (1.0, 0.0, 0.0))))
    return mounts


# Four-finger hand of SilRef (13 tactile sensors), nominal dimensions.
HAND_PALM_HALF = 0.030  # m: finger roots at (±30, ±30) mm on the palm, palm face at z = 0
HAND_PHALANX_LENGTHS = (0.045, 0.035, 0.025)  # m, proximal → distal
HAND_FINGER_HALF_THICKNESS = 0.008  # m
HAND_FLEX_LIMIT = 1.2  # rad


def four_finger_hand() -> RobotModel:
    """Parametric four-finger hand: base ``palm``, fingers ``f0``..``f3`` of three phalanges.

    Fingers stand at the palm corners pointing +z; joint ``f{i}_j0`` flexes finger i
    towards the palm centre (0–1.2 rad) and its middle/distal joints ``f{i}_j1``,
    ``f{i}_j2`` follow it one-to-one (a tendon-coupled, underactuated finger):
    four actuated joints.  Phalanges 45, 35, 25 mm, 16 mm thick.
    """
    links, joints = ["palm"], []
    for i in range(4):
        theta = np.pi / 4 + i * np.pi / 2
        root = (np.sqrt(2) * HAND_PALM_HALF * np.cos(theta), np.sqrt(2) * HAND_PALM_HALF * np.sin(theta), 0.0)
        parent, origin, rpy = "palm", root, (0.0, 0.0, theta)  # local x points away from the centre
        for k, name in enumerate(("proximal", "middle", "distal")):
            child = f"f{i}_{name}"
            mimic = None if k == 0 else (f"f{i}_j0", 1.0)
            joints.append((f"f{i}_j{k}", "revolute", parent, child, origin, rpy, (0, -1, 0),
                           (0.0, HAND_FLEX_LIMIT), mimic))
            links.append(child)
            parent, origin, rpy = child, (0.0, 0.0, HAND_PHALANX_LENGTHS[k]), (0.0, 0.0, 0.0)
    return RobotModel.from_urdf_string(_urdf("four_finger_hand", links, joints), tool_link="palm")


def four_finger_contacts(hand: RobotModel) -> list[Mount]:
    """Seed 002: one contact sensor per phalanx (mid-length, inner face, normal towards the palm axis)
    and one on the palm (normal +z): 13 sensors."""
    mounts = [Mount("contact_palm", PALM_CONTACT, hand, "palm",
                    frame_looking_along((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0)))]
    for i in range(4):
        for k, name in enumerate(("proximal", "middle", "distal")):
            origin = (-HAND_FINGER_HALF_THICKNESS, 0.0, HAND_PHALANX_LENGTHS[k] / 2)
            mounts.append(Mount(f"contact_f{i}_{name}", PHALANX_CONTACT, hand, f"f{i}_{name}",
                                frame_looking_along(origin, (-1.0, 0.0, 0.0), (0.0, 0.0, 1.0))))
    return mounts


def _urdf(name: str, links: list[str], joints: list[tuple]) -> str:
    """URDF text from (name, type, parent, child, xyz, rpy, axis, (lower, upper), mimic | None) tuples."""
    robot = ET.Element("robot", name=name)
    for link in links:
        ET.SubElement(robot, "link", name=link)
    for jname, jtype, parent, child, xyz, rpy, axis, (lower, upper), mimic in joints:
        j = ET.SubElement(robot, "joint", name=jname, type=jtype)
        ET.SubElement(j, "parent", link=parent)
        ET.SubElement(j, "child", link=child)
        ET.SubElement(j, "origin", xyz=" ".join(map(repr, map(float, xyz))), rpy=" ".join(map(repr, map(float, rpy))))
        ET.SubElement(j, "axis", xyz=" ".join(map(repr, map(float, axis))))
        ET.SubElement(j, "limit", lower=repr(lower), upper=repr(upper), effort="10", velocity="1")
        if mimic is not None:
            ET.SubElement(j, "mimic", joint=mimic[0], multiplier=repr(mimic[1]), offset="0")
    return ET.tostring(robot, encoding="unicode")
