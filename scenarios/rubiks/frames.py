"""Frames and grasp geometry of the Rubik's-cube scenario (pre-touch Rubik's cube thesis, ch. 3).

A 57 mm cube of 19 mm sub-cubes, held by one of two PR2-like grippers of
:func:`manipgraph.robots.cell.rubiks_cell` while the other turns a face.

Frames.  ``O`` is the cube (+x = R, +y = U, +z = F faces).  ``G`` is the
robot's gripper frame (z approach, y closing).  ``H`` is the thesis's frame of
the holding gripper — x along the fingertips, y the closing direction, z = x × y
(``G_T_H``); every in-hand offset and error is reported in it.  The cube's
orientation in the holding gripper is fixed per arm (thesis constraint 3):

* left holds — pinches the U/D faces, fingertips towards R: ``O`` axes = ``H`` axes;
  R faces the right arm (+x_H), F and B are the bottom and top faces;
* right holds — pinches F/B, fingertips towards L: x_H = −x_O, y_H = +z_O, z_H = +y_O.

Grasp points (three per holding finger, thesis Fig. 3.2): the pad centre sits
on a boundary between sub-cubes so that two layers are held and the face to
turn is free (e.g. left, R free: pad at x_O = −9.5 mm).  The turning gripper
grasps the outer layer of its face at the mid-point, fingertips into the face.
"""

from __future__ import annotations

import gtsam
import numpy as np

from manipgraph import objects, se3
from manipgraph.scenarios.rubiks.cube import FACE_NORMAL_O
from manipgraph.scenarios.rubiks.fsm import Arm, Transfer, Turn
from manipgraph.units import mm

CUBE = "rubiks_cube"
CUBE_SIZE = mm(57.0)
SUBCUBE = mm(19.0)
HALF = CUBE_SIZE / 2

# The thesis frame H in the robot gripper frame G: x_H = z_G, y_H = y_G, z_H = −x_G.
G_T_H = se3.pose(np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]))
H_T_G = G_T_H.inverse()

# H axes expressed in O, per holding arm.
_R_OH = {"left": np.eye(3), "right": np.column_stack([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])}
# Pad centre of each grasp point in O (metres); index = grasp point (fsm.GRASP_POINT).
_GRASP_POINTS_O = {
    "left": (mm((-9.5, 0.0, 0.0)), mm((0.0, 0.0, -9.5)), mm((0.0, 0.0, 9.5))),    # R, F, B free
    "right": (mm((9.5, 0.0, 0.0)), mm((0.0, -9.5, 0.0)), mm((0.0, 9.5, 0.0))),    # L, U, D free
}


def cube_model():
    return objects.get(CUBE)


def O_T_H_hold(arm: Arm, grasp_point: int) -> gtsam.Pose3:
    """Nominal frame H of ``arm`` holding the cube at ``grasp_point`` (pad centre), in the cube frame."""
    return se3.pose(_R_OH[arm], _GRASP_POINTS_O[arm][grasp_point])


def O_T_H_turn(face: str, holder: Arm) -> gtsam.Pose3:
    """Nominal frame H of the turning gripper: fingertips into ``face``, pads on the outer layer's mid-point,
    closing across the holder's pinch axis (so the two grippers' fingers do not meet)."""
    n = FACE_NORMAL_O[face]
    y_hold = _R_OH[holder][:, 1]
    y = np.cross(n, y_hold)
    x = -n
    return se3.pose(np.column_stack([x, y, np.cross(x, y)]), n * SUBCUBE)


def O_T_G_scan(holder: Arm, tip_in_G: np.ndarray, standoff: float, shift: float = 0.0) -> gtsam.Pose3:
    """Scan pose of the free gripper (thesis ch. 3.4): its approach normal to the holder's +x_H face, closing
    along z_H, so the tip module's beam sweeps across the +z_H edge; ``standoff`` is the final reading's
    range; ``shift`` (m) moves the whole sweep along z_H (0: the thesis's scan, centred on the cube)."""
    R_OH = _R_OH[holder]
    x_H, z_H = R_OH[:, 0], R_OH[:, 2]
    z_G, y_G = -x_H, z_H
    R_OG = np.column_stack([np.cross(y_G, z_G), y_G, z_G])
    return se3.pose(R_OG, x_H * (HALF + standoff + tip_in_G[2]) + shift * z_H)


def grasp_frame(step: Transfer | Turn, holder: Arm) -> gtsam.Pose3:
    """``O_T_H`` the free gripper aims for in ``step``."""
    if isinstance(step, Transfer):
        return O_T_H_hold(step.taker, step.grasp_point)
    return O_T_H_turn(step.face, holder)


def spec_key(step: Transfer | Turn | None, shift: float = 0.0) -> tuple:
    """Hashable name of what the free gripper aims for: the scan moved by ``shift`` (m) along z_H (``None``),
    a turn or a take-over."""
    if step is None:
        return ("scan", float(shift))
    return ("take", step.grasp_point) if isinstance(step, Transfer) else ("turn", step.face)


def xz_offset(H_T_O: gtsam.Pose3, O_T_H_nominal: gtsam.Pose3) -> np.ndarray:
    """The (x, z) offset, in H, of the cube centre from where the nominal grasp puts it."""
    d = se3.translation(H_T_O) - se3.translation(O_T_H_nominal.inverse())
    return d[[0, 2]]
