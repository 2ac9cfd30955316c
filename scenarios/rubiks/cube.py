"""Rubik's-cube face sequences: random scrambles and the sequences that solve them.

The pre-touch Rubik's cube thesis (ch. 3.2) solves each scramble with
Kociemba's two-phase algorithm.  That solver (the ``kociemba`` package) is
GPL-2.0, so it is an *optional* extra (``pip install manipgraph[kociemba]``):

* ``solver="kociemba"`` — solve a random scramble with the two-phase
  algorithm, keeping scrambles whose solution has ``min_turns``–``max_turns``
  face turns (the thesis used configurations needing 20–23);
* ``solver="inverse"`` (the default, no GPL code) — a random scramble of a
  length drawn in ``min_turns``–``max_turns``, and the face sequence is its
  inverse (which solves it exactly).  For the regrasp tracking problem only the
  sequence of faces matters, and both give 20–23 quarter/half turns with no face
  turned twice in a row.

A move is a face letter of ``URFDLB`` followed by ``""`` (90° clockwise seen
from outside the face), ``"'"`` (counter-clockwise) or ``"2"`` (180°): the
thesis's 18 actions.  :class:`CubeState` is a sticker model used to hand a
scramble to the solver in its facelet notation and to check solutions.
"""

from __future__ import annotations

import importlib
import importlib.util

import numpy as np

from manipgraph.errors import ConfigError

FACES = "URFDLB"
SUFFIX_TURNS = {"": 1, "2": 2, "'": 3}  # quarter turns clockwise
TURNS_SUFFIX = {v: k for k, v in SUFFIX_TURNS.items()}

# Cube frame O: +x = R, +y = U, +z = F.  For each face: outward normal, then the axes along which the
# facelet column and row indices grow in Kociemba's net (U1..U9, R1..R9, F, D, L, B).
_FACE_FRAMES = {
    "U": ((0, 1, 0), (1, 0, 0), (0, 0, 1)),
    "R": ((1, 0, 0), (0, 0, -1), (0, -1, 0)),
    "F": ((0, 0, 1), (1, 0, 0), (0, -1, 0)),
    "D": ((0, -1, 0), (1, 0, 0), (0, 0, -1)),
    "L": ((-1, 0, 0), (0, 0, 1), (0, -1, 0)),
    "B": ((0, 0, -1), (-1, 0, 0), (0, -1, 0)),
}
FACE_NORMAL_O = {f: np.array(n, dtype=float) for f, (n, _, _) in _FACE_FRAMES.items()}


def parse_move(move: str) -> tuple[str, int]:
    """``"R'"`` → ``("R", 3)`` (face, clockwise quarter turns)."""
    if len(move) not in (1, 2) or move[0] not in FACES or move[1:] not in SUFFIX_TURNS:
        raise ConfigError(f"move {move!r}: expected a face of {FACES} followed by '', \"'\" or '2'")
    return move[0], SUFFIX_TURNS[move[1:]]


def invert(moves: list[str]) -> list[str]:
    """The sequence that undoes ``moves``."""
    out = []
    for m in reversed(moves):
        face, q = parse_move(m)
        out.append(face + TURNS_SUFFIX[(4 - q) % 4])
    return out


def random_scramble(rng: np.random.Generator, length: int) -> list[str]:
    """``length`` random moves, never the same face twice in a row."""
    moves, last = [], None
    for _ in range(int(length)):
        face = FACES[rng.choice([i for i, f in enumerate(FACES) if f != last])]
        moves.append(face + TURNS_SUFFIX[int(rng.integers(1, 4))])
        last = face
    return moves


class CubeState:
    """Sticker model: 54 stickers, each a cubelet position in {-1, 0, 1}³ and an outward normal."""

    def __init__(self):
        pos, nrm, colour = [], [], []
        for face, (n, c_ax, r_ax) in _FACE_FRAMES.items():
            n, c_ax, r_ax = (np.array(v) for v in (n, c_ax, r_ax))
            for row in range(3):
                for col in range(3):
                    pos.append(n + (col - 1) * c_ax + (row - 1) * r_ax)
                    nrm.append(n)
                    colour.append(face)
        self._pos = np.array(pos, dtype=int)
        self._nrm = np.array(nrm, dtype=int)
        self._colour = np.array(colour)

    def apply(self, moves: list[str]) -> CubeState:
        for m in moves:
            face, q = parse_move(m)
            n = np.array(_FACE_FRAMES[face][0])
            layer = self._pos @ n == 1
            R = np.linalg.matrix_power(_quarter_turn_cw(n), q)
            self._pos[layer] = self._pos[layer] @ R.T
            self._nrm[layer] = self._nrm[layer] @ R.T
        return self

    def facelets(self) -> str:
        """The 54-character facelet string in Kociemba's order (``UUUUUUUUURRR…BBB`` when solved)."""
        out = []
        for n, c_ax, r_ax in _FACE_FRAMES.values():
            n, c_ax, r_ax = (np.array(v) for v in (n, c_ax, r_ax))
            grid = np.empty((3, 3), dtype="<U1")
            on_face = np.all(self._nrm == n, axis=1)
            for p, c in zip(self._pos[on_face], self._colour[on_face]):
                grid[int(p @ r_ax) + 1, int(p @ c_ax) + 1] = c
            out.append("".join(grid.ravel()))
        return "".join(out)

    def solved(self) -> bool:
        return self.facelets() == "".join(f * 9 for f in FACES)


def kociemba_available() -> bool:
    return importlib.util.find_spec("kociemba") is not None


def face_sequence(rng: np.random.Generator, *, solver: str, min_turns: int, max_turns: int,
                  scramble_length: int = 25, max_tries: int = 200) -> tuple[list[str], list[str]]:
    """``(scramble, solution)``: the face turns the robot executes are ``solution``."""
    if solver == "inverse":
        scramble = random_scramble(rng, int(rng.integers(min_turns, max_turns + 1)))
        return scramble, invert(scramble)
    if solver != "kociemba":
        raise ConfigError(f"solver {solver!r}: choose 'inverse' (default) or 'kociemba'")
    if not kociemba_available():
        raise ConfigError("solver 'kociemba' needs the optional GPL package: pip install 'manipgraph[kociemba]' "
                          "(or use solver=inverse)")
    kociemba = importlib.import_module("kociemba")
    for _ in range(max_tries):
        scramble = random_scramble(rng, scramble_length)
        solution = kociemba.solve(CubeState().apply(scramble).facelets()).split()
        if min_turns <= len(solution) <= max_turns:
            return scramble, solution
    raise ConfigError(f"no scramble of {scramble_length} moves needed {min_turns}–{max_turns} turns in {max_tries} "
                      "tries; widen min_turns/max_turns")


def _quarter_turn_cw(n: np.ndarray) -> np.ndarray:
    """Integer rotation by −90° about the axis ``n`` (clockwise seen from outside the face)."""
    K = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    return np.eye(3, dtype=int) - K + K @ K  # Rodrigues with sin = −1, cos = 0
