"""The finite-state machine that turns a face sequence into grasps, handovers and regrasps.

It follows the constraints of the pre-touch Rubik's cube thesis (ch. 3.1):

1. after every face turn both grippers return to their home poses;
2. the holding gripper constrains two layers, the other gripper turns one face,
   grasping it at the face's mid-point; each finger of the holding gripper
   uses one of **three grasp points**;
3. the cube's orientation is kept consistent with respect to the holding gripper;
4. front, back and right are turned while the **left** gripper holds; up, down
   and left while the **right** gripper holds.

The robot state is ``(holder, grasp point)``.  For the next face turn:

* if the face needs the other gripper → a **handover**: the free gripper takes
  the cube at the grasp point that face needs, the old holder lets go;
* if the holder is right but its grasp point is not → a **regrasp**: the free
  gripper takes the cube at its support grasp point, the holder re-grasps at
  the new point, the support lets go (thesis: "open gripper 1, re-position it,
  close gripper 1 at a new location, open gripper 2, …") — two transfers;
* then the **turn**: the free gripper grasps the face at its mid-point, turns it
  and lets go.

Every step in which a gripper closes on the cube is a *grasp event*; before
each one the free gripper scans the cube (see :mod:`.scan`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from manipgraph.errors import ConfigError
from manipgraph.scenarios.rubiks.cube import parse_move

Arm = Literal["left", "right"]
ARMS: tuple[Arm, Arm] = ("left", "right")

HOLDER: dict[str, Arm] = {"F": "left", "B": "left", "R": "left", "U": "right", "D": "right", "L": "right"}
# Grasp point (0, 1, 2) of the holding finger that leaves the face free to turn.
GRASP_POINT: dict[str, int] = {"R": 0, "F": 1, "B": 2, "L": 0, "U": 1, "D": 2}
# Grasp point a gripper uses while it only supports the cube during the other gripper's regrasp.
SUPPORT_GRASP_POINT = 0


def other(arm: Arm) -> Arm:
    return "right" if arm == "left" else "left"


@dataclass(frozen=True)
class Transfer:
    """``taker`` closes on the cube at ``grasp_point``, the previous holder opens.

    ``reason`` is ``"handover"`` (the next face needs the other gripper) or
    ``"regrasp"`` (one of the two transfers of a grasp-point change).
    """

    taker: Arm
    grasp_point: int
    reason: Literal["handover", "regrasp"]


@dataclass(frozen=True)
class Turn:
    """The free gripper grasps ``face`` at its mid-point and turns it by ``quarter_turns`` × 90° clockwise."""

    face: str
    quarter_turns: int
    holder: Arm
    index: int  # position of the move in the face sequence

    @property
    def turner(self) -> Arm:
        return other(self.holder)


Step = Transfer | Turn


@dataclass(frozen=True)
class State:
    holder: Arm
    grasp_point: int


def initial_state(moves: list[str]) -> State:
    """The robot picks the cube up with the gripper and grasp point the first face needs."""
    face, _ = parse_move(moves[0])
    return State(HOLDER[face], GRASP_POINT[face])


def transition(state: State, move: str, index: int) -> tuple[list[Step], State]:
    """The steps that execute ``move`` from ``state`` and the state after it."""
    face, q = parse_move(move)
    holder, gp = HOLDER[face], GRASP_POINT[face]
    steps: list[Step] = []
    if state.holder != holder:
        steps.append(Transfer(holder, gp, "handover"))
    elif state.grasp_point != gp:
        steps.append(Transfer(other(holder), SUPPORT_GRASP_POINT, "regrasp"))
        steps.append(Transfer(holder, gp, "regrasp"))
    steps.append(Turn(face, q, holder, index))
    return steps, State(holder, gp)


def plan(moves: list[str]) -> tuple[State, list[Step]]:
    """The initial state and every step of a face sequence."""
    if not moves:
        raise ConfigError("plan: the face sequence is empty; give at least one move")
    state = initial_state(moves)
    start, steps = state, []
    for i, move in enumerate(moves):
        new, state = transition(state, move, i)
        steps.extend(new)
    return start, steps
