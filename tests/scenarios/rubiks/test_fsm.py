"""The grasp FSM: which gripper holds for which face, handovers, regrasps (pre-touch thesis ch. 3.1)."""

import numpy as np
import pytest

from manipgraph.scenarios.rubiks import fsm
from manipgraph.scenarios.rubiks.cube import CubeState, face_sequence, invert, random_scramble


@pytest.mark.parametrize("face, holder", [("F", "left"), ("B", "left"), ("R", "left"),
                                          ("U", "right"), ("D", "right"), ("L", "right")])
def test_face_to_holding_gripper(face, holder):
    assert fsm.HOLDER[face] == holder
    steps, state = fsm.transition(fsm.State(holder, fsm.GRASP_POINT[face]), face, 0)
    assert steps == [fsm.Turn(face, 1, holder, 0)] and steps[0].turner == fsm.other(holder)
    assert state == fsm.State(holder, fsm.GRASP_POINT[face])


def test_each_holder_uses_three_distinct_grasp_points():
    for holder in fsm.ARMS:
        faces = [f for f, h in fsm.HOLDER.items() if h == holder]
        assert sorted(fsm.GRASP_POINT[f] for f in faces) == [0, 1, 2]


def test_handover_when_the_next_face_needs_the_other_gripper():
    steps, state = fsm.transition(fsm.State("left", fsm.GRASP_POINT["R"]), "U2", 3)
    assert steps == [fsm.Transfer("right", fsm.GRASP_POINT["U"], "handover"), fsm.Turn("U", 2, "right", 3)]
    assert state == fsm.State("right", fsm.GRASP_POINT["U"])


def test_regrasp_is_two_transfers_when_the_grasp_point_must_change():
    steps, state = fsm.transition(fsm.State("left", fsm.GRASP_POINT["R"]), "F'", 1)
    assert steps[:2] == [fsm.Transfer("right", fsm.SUPPORT_GRASP_POINT, "regrasp"),
                         fsm.Transfer("left", fsm.GRASP_POINT["F"], "regrasp")]
    assert steps[2] == fsm.Turn("F", 3, "left", 1) and state == fsm.State("left", fsm.GRASP_POINT["F"])


def test_plan_turns_every_face_once_with_the_right_holder():
    moves = ["R", "U", "U'", "F2", "B", "L", "D2", "R'"]
    start, steps = fsm.plan(moves)
    assert start == fsm.State("left", fsm.GRASP_POINT["R"])
    turns = [s for s in steps if isinstance(s, fsm.Turn)]
    assert [t.face for t in turns] == [m[0] for m in moves]
    holder = start.holder
    for s in steps:
        if isinstance(s, fsm.Transfer):
            assert s.taker != holder  # a transfer always goes to the free gripper
            holder = s.taker
        else:
            assert s.holder == holder == fsm.HOLDER[s.face]
    # R | U: hand to right | U' | F2: hand to left | B: left must move from F's to B's grasp point | L: hand to
    # right | D2: right must move from L's to D's grasp point | R': hand to left
    assert [s.reason for s in steps if isinstance(s, fsm.Transfer)] == [
        "handover", "handover", "regrasp", "regrasp", "handover", "regrasp", "regrasp", "handover"]


def test_plan_of_an_empty_sequence_is_refused():
    from manipgraph.errors import ConfigError

    with pytest.raises(ConfigError, match="empty"):
        fsm.plan([])


def test_sticker_model_matches_kociemba_facelets_for_u_and_r():
    assert CubeState().facelets() == "".join(f * 9 for f in "URFDLB")
    after_u = CubeState().apply(["U"]).facelets()
    assert after_u[18:21] == "RRR" and after_u[36:39] == "FFF"  # front top row shows R, left shows F
    after_r = CubeState().apply(["R"]).facelets()
    assert after_r[2] == after_r[5] == after_r[8] == "F"  # U's right column shows F


def test_default_sequence_is_the_inverse_of_a_scramble_and_solves_it():
    rng = np.random.default_rng(4)
    scramble, solution = face_sequence(rng, solver="inverse", min_turns=20, max_turns=23)
    assert 20 <= len(solution) <= 23 and solution == invert(scramble)
    assert CubeState().apply(scramble + solution).solved() and not CubeState().apply(scramble).solved()
    assert all(a[0] != b[0] for a, b in zip(solution, solution[1:]))


def test_scramble_never_turns_a_face_twice_in_a_row():
    moves = random_scramble(np.random.default_rng(0), 200)
    assert all(a[0] != b[0] for a, b in zip(moves, moves[1:]))


def test_kociemba_solver_solves_the_scramble_or_needs_the_extra():
    from manipgraph.errors import ConfigError
    from manipgraph.scenarios.rubiks.cube import kociemba_available

    rng = np.random.default_rng(1)
    if not kociemba_available():
        with pytest.raises(ConfigError, match="kociemba"):
            face_sequence(rng, solver="kociemba", min_turns=18, max_turns=23)
        return
    scramble, solution = face_sequence(rng, solver="kociemba", min_turns=18, max_turns=23)
    assert CubeState().apply(scramble + solution).solved()
