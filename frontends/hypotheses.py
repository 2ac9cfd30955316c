"""Multi-hypothesis initialisation: choose a pose's start by the error of *all* factors of its step.

Where the evidence is ambiguous — after a slip, at step 0, with a shape whose
camera cloud fits its own 180° flip — one front-end's best guess is a bad
start: the matcher ranks by its own cloud alone and the carried-forward pose
is off by the slip.  The pre-touch in-hand thesis's "flipped estimate" is that
failure.  This module builds the candidate starts and lets the step's whole
evidence choose:

* :func:`alternatives` — a pose's symmetric equivalents (the discrete part of
  ``model.symmetry``: same look, different motion) and its 180° turns about the
  object axes x, y, z (the flips a partial view or a flat patch cannot tell);
* :func:`candidates` — the prediction (the carried-forward pose), the matcher's
  hypotheses mapped into the world, and the alternatives of each;
* :func:`choose` — every candidate refined by a few Levenberg–Marquardt
  iterations on the step's factors with every other variable held at its
  current value (``gtsam.NonlinearEquality``), then the one with the least
  whitened error ``Σ 2·eᵢ`` over those factors (the robust error where a factor
  has a kernel: a wrong start's outliers count at their capped cost).

It needs factors and GTSAM's optimiser but no estimator (nothing of
``manipgraph.estimators``: no tracker state, no marginals), so it sits with the
front-ends and a tracker or a scenario calls it before ``update(step)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np

from manipgraph import se3
from manipgraph.errors import EstimationError, MeasurementError
from manipgraph.graph import as_factor, key_name
from manipgraph.objects.symmetry import Symmetry, axis_angle

_FLIPS = {"flip x": (1.0, 0.0, 0.0), "flip y": (0.0, 1.0, 0.0), "flip z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class Candidate:
    """A start for the pose, with where it came from (``"prediction"``, ``"matcher 0 · flip y"``, …)."""

    W_T_O: gtsam.Pose3
    source: str


@dataclass(frozen=True)
class Choice:
    """The chosen start (refined), its source and cost, and every candidate's refined cost (same order)."""

    W_T_O: gtsam.Pose3
    source: str
    cost: float
    costs: tuple[tuple[str, float], ...]


def alternatives(W_T_O: gtsam.Pose3, symmetry: Symmetry | None = None, flips: bool = True
                 ) -> list[tuple[str, gtsam.Pose3]]:
    """The discrete symmetric equivalents ``W_T_O · (S, 0)`` (identity excluded) and, with ``flips``, the 180°
    turns about O's axes; a continuous symmetry axis is left to the factors (they do not observe it)."""
    out = []
    R, t = se3.rotation(W_T_O), se3.translation(W_T_O)
    if symmetry is not None:
        for k, S in enumerate(symmetry.rotations[1:], start=1):
            out.append((f"symmetry {k}", se3.pose(R @ S, t)))
    if flips:
        for label, axis in _FLIPS.items():
            out.append((label, se3.pose(R @ axis_angle(axis, np.pi), t)))
    return out


def candidates(prediction: gtsam.Pose3 | None, hypotheses: Sequence[gtsam.Pose3] = (), *,
               W_T_M: gtsam.Pose3 | None = None, symmetry: Symmetry | None = None, flips: bool = True
               ) -> list[Candidate]:
    """The prediction, each matcher hypothesis ``M_T_O`` as ``W_T_M · M_T_O``, and the alternatives of all."""
    base = [] if prediction is None else [Candidate(_pose(prediction, "prediction"), "prediction")]
    W_T_M = gtsam.Pose3() if W_T_M is None else _pose(W_T_M, "W_T_M")
    for i, M_T_O in enumerate(hypotheses):
        base.append(Candidate(W_T_M.compose(_pose(M_T_O, f"hypotheses[{i}]")), f"matcher {i}"))
    if not base:
        raise MeasurementError("candidates: give a prediction or at least one matcher hypothesis")
    out = list(base)
    for c in base:
        out.extend(Candidate(T, f"{c.source} · {label}") for label, T in alternatives(c.W_T_O, symmetry, flips))
    return out


def choose(factors: Sequence, key: int, starts: Sequence[Candidate], context: gtsam.Values, *,
           iterations: int = 10) -> Choice:
    """The candidate whose refined pose leaves the least whitened error over ``factors`` (module docstring).

    ``context`` holds the current value of every other variable the factors use (poses; they stay fixed);
    ``key`` is the pose chosen.  Raises :class:`EstimationError` naming a variable without a value.
    """
    if not starts:
        raise MeasurementError("choose: no candidates")
    tagged = [as_factor(f) for f in factors]
    others = sorted({k for f in tagged for k in f.keys if k != key})
    missing = [key_name(k) for k in others if not context.exists(k)]
    if missing:
        raise EstimationError(f"choose: {', '.join(missing)} used by the step's factors have no value in context")
    held = gtsam.Values()
    graph = gtsam.NonlinearFactorGraph()
    for f in tagged:
        graph.add(f.factor)
    for k in others:
        try:
            value = context.atPose3(k)
        except RuntimeError:
            raise EstimationError(f"choose: {key_name(k)} is not a Pose3; only pose neighbours can be held") from None
        held.insert(k, value)
        graph.add(gtsam.NonlinearEqualityPose3(k, value))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(iterations))
    refined = []
    for c in starts:
        values = gtsam.Values(held)
        values.insert(key, c.W_T_O)
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        cost = float(sum(2.0 * f.factor.error(result) for f in tagged))
        refined.append((cost if np.isfinite(cost) else np.inf, result.atPose3(key), c.source))
    best = min(range(len(refined)), key=lambda i: refined[i][0])
    cost, pose, source = refined[best]
    return Choice(pose, source, cost, tuple((s, c) for c, _, s in refined))


def _pose(T, name: str) -> gtsam.Pose3:
    if not isinstance(T, gtsam.Pose3) or not np.all(np.isfinite(T.matrix())):
        raise MeasurementError(f"{name}: expected a finite gtsam.Pose3")
    return T
