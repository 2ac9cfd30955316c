"""Under-constrained problems: find the unobserved directions of each variable, name them, fix them.

GTSAM either raises a bare ``RuntimeError`` ("Indeterminate linear system
detected while working near variable …": Gauss–Newton elimination, Marginals,
iSAM2) or, with Levenberg–Marquardt, lets the unobserved directions drift
silently (docs/engine-notes.md "Under-constrained problems").  Neither tells
the user *what* is missing.

**The test is relative to the problem's own information and sparse.**  The
graph is linearised once; every variable's own information ``Λₖ = Σ Aₖᵀ Aₖ``
(the Gauss–Newton diagonal block of the factors on it, with a floor of
:data:`FLOOR` × its largest eigenvalue where it is singular) sets its scale.
A relative prior ``ε Λₖ`` is added to every variable and the system is
eliminated sequentially by GTSAM in COLAMD order — the sparse elimination of
a Gauss–Newton step — once with ``ε`` = :data:`EPS` and once with
:data:`GROWTH` × ``ε``.  The frontal block ``Rₖ`` of each variable's
conditional is its information *given the variables eliminated after it*.
A direction whose conditional information grows with the prior (generalised
eigenvalue of the two ``RₖᵀRₖ`` above ``GROWTH / 2``) is held by the prior,
not by the measurements: it is unobserved.  Scale does not matter — a 100 m
trajectory with metre-sized marginals and a millimetre manipulation problem
are judged alike — and a well-posed problem is never changed (no prior is
added to it).  This is the two-scale weak-prior comparison of the marginals
done on the sparse conditionals instead, with priors scaled to each
variable's own information instead of absolute ones.

A direction missing from the variable's own factors (a single flat contact
patch does not see yaw) is blamed on that variable whatever the elimination
order.  A joint mode (a gauge freedom: only relative measurements) shows at
the one variable eliminated last among those that share it; fixing it there
fixes the whole mode, and the report says it is shared (``joint``).

For the fix, :func:`directional_prior` adds a weak prior (1 rad / 1 m, the
:func:`weak_sigmas`) in the unobserved directions only, so the observed
directions keep exactly their measured solution.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
import scipy.linalg

from manipgraph.errors import EstimationError
from manipgraph.graph import key_name, value_at

POSE_DIRECTIONS = ("rotation about x (roll)", "rotation about y (pitch)", "rotation about z (yaw)",
                   "translation along x", "translation along y", "translation along z")
WEAK_SIGMA_ROT = 1.0  # rad
WEAK_SIGMA_T = 1.0  # m (and units of any vector variable)
EPS = 1e-9  # relative prior ε Λₖ on every variable during the test
GROWTH = 10.0  # second run with GROWTH · ε: information that grows by more than GROWTH / 2 is the prior's
FLOOR = 1e-6  # where Λₖ is singular: a floor of FLOOR × its largest eigenvalue inside the ε prior
_AXIS = 0.9  # an axis is named when this much of it lies in the unobserved subspace
_INDETERMINATE = re.compile(r"Indeterminate linear system detected while working near variable\s+(\d+)")


@dataclass(frozen=True)
class Unobserved:
    """The directions of ``key``'s tangent space ([ω; v] for a pose) that no measurement constrains."""

    key: int
    directions: np.ndarray  # (k, dim) orthonormal rows in the whitened tangent space
    labels: tuple[str, ...]
    action: str = "a weak prior was used"
    joint: bool = False  # a mode shared with other variables (gauge), named at this one

    @property
    def message(self) -> str:
        labels = self.labels
        names = " and ".join(labels) if len(labels) <= 2 else ", ".join(labels[:-1]) + " and " + labels[-1]
        verb = "is" if len(self.labels) == 1 else "are"
        shared = (" (jointly with the variables it is measured against: only relative measurements fix them, "
                  "a gauge freedom)") if self.joint else ""
        return f"{key_name(self.key)}: {names} {verb} not observed{shared}; {self.action}"

    def with_action(self, action: str) -> Unobserved:
        return Unobserved(self.key, self.directions, self.labels, action, self.joint)


def tangent_dim(kind: str, value) -> int:
    return {"Pose3": 6, "Pose2": 3, "Rot3": 3, "Double": 1}.get(kind) or int(np.asarray(value).size)


def weak_sigmas(kind: str, dim: int, scale: float = 1.0) -> np.ndarray:
    if kind == "Pose3":
        return scale * np.r_[np.full(3, WEAK_SIGMA_ROT), np.full(3, WEAK_SIGMA_T)]
    if kind == "Pose2":  # GTSAM's Pose2 tangent order: [x, y, θ]
        return scale * np.r_[np.full(2, WEAK_SIGMA_T), WEAK_SIGMA_ROT]
    if kind == "Rot3":
        return scale * np.full(3, WEAK_SIGMA_ROT)
    return scale * np.full(dim, WEAK_SIGMA_T)


def weak_prior(key: int, kind: str, value, scale: float = 1.0) -> gtsam.NonlinearFactor:
    """A weak prior on ``key`` at ``value`` (standard deviations :func:`weak_sigmas` × ``scale``)."""
    noise = gtsam.noiseModel.Diagonal.Sigmas(weak_sigmas(kind, tangent_dim(kind, value), scale))
    if kind == "Pose3":
        return gtsam.PriorFactorPose3(key, value, noise)
    if kind == "Pose2":
        return gtsam.PriorFactorPose2(key, value, noise)
    if kind == "Rot3":
        return gtsam.PriorFactorRot3(key, value, noise)
    if kind == "Double":
        return gtsam.PriorFactorDouble(key, value, noise)
    return gtsam.PriorFactorVector(key, np.asarray(value, dtype=float), noise)


def directional_prior(u: Unobserved, kind: str, value) -> gtsam.CustomFactor:
    """A weak prior (:func:`weak_sigmas`) on ``u.key`` at ``value`` in its unobserved directions only: the
    residual is ``diag(1/σ) Uᵀ ξ`` with ``ξ`` the tangent-space error of a prior at ``value``."""
    U = np.asarray(u.directions, dtype=float).T  # (dim, k), orthonormal
    sig = weak_sigmas(kind, U.shape[0])
    M = (U / np.sqrt(((U * sig[:, None]) ** 2).sum(axis=0))[None, :]).T  # rows: directions over their weak σ
    unit = weak_prior(u.key, kind, value).cloneWithNewNoiseModel(gtsam.noiseModel.Unit.Create(U.shape[0]))

    def callback(this, values, H):
        A, b = unit.linearize(values).jacobian()
        if H is not None:
            H[0] = M @ A
        return -(M @ b)

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(M.shape[0]), [u.key], callback)


def find_unobserved(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, kinds: dict[int, str],
                    keys: Sequence[int] | None = None) -> list[Unobserved]:
    """Unobserved directions of ``keys`` (default: all) of ``graph`` linearised at ``values`` (module docstring)."""
    dims = {k: tangent_dim(kind, value_at(values, k, kind)) for k, kind in kinds.items()}
    linear = graph.linearize(values)
    own = {k: np.zeros((d, d)) for k, d in dims.items()}
    for i in range(linear.size()):
        g = linear.at(i)
        if g is None:
            continue
        A = g.jacobian()[0]
        start = 0
        for k in g.keys():
            d = dims[k]
            block = A[:, start:start + d]
            own[k] += block.T @ block
            start += d
    reg = {}
    for k, L in own.items():
        top = float(np.linalg.eigvalsh(L)[-1]) if L.size else 0.0
        reg[k] = L + FLOOR * (top if top > 0 else 1.0) * np.eye(len(L))
    ordering = gtsam.Ordering.ColamdGaussianFactorGraph(linear)
    small, large = (_conditional_information(linear, reg, eps, ordering) for eps in (EPS, GROWTH * EPS))
    wanted = set(kinds) if keys is None else set(keys)
    out = []
    for k in sorted(wanted):
        growth, V = scipy.linalg.eigh(large[k], small[k])
        U = V[:, growth > GROWTH / 2]
        if U.shape[1]:
            U, _ = np.linalg.qr(U)
            covered = float(np.trace(U.T @ own[k] @ U)) / max(float(np.trace(own[k])), np.finfo(float).tiny)
            out.append(Unobserved(k, U.T, describe(U, kinds[k]), joint=covered > FLOOR))
    return sorted(out, key=lambda u: u.key)


def _conditional_information(linear: gtsam.GaussianFactorGraph, reg: dict[int, np.ndarray], eps: float,
                             ordering: gtsam.Ordering) -> dict[int, np.ndarray]:
    """``RₖᵀRₖ`` of every variable's conditional after sequential elimination of ``linear`` plus ``eps · reg``."""
    g = gtsam.GaussianFactorGraph()
    g.push_back(linear)
    unit = {d: gtsam.noiseModel.Unit.Create(d) for d in {len(m) for m in reg.values()}}
    for k, m in reg.items():
        g.add(gtsam.JacobianFactor(k, np.sqrt(eps) * np.linalg.cholesky(m).T, np.zeros(len(m)), unit[len(m)]))
    try:
        net = g.eliminateSequential(ordering)
    except RuntimeError as exc:  # the relative prior makes the system positive definite: not expected
        raise translate(exc, "observability test") from None
    out = {}
    for i in range(net.size()):
        c = net.at(i)
        R = c.R()
        out[c.firstFrontalKey()] = R.T @ R
    return out


def describe(U: np.ndarray, kind: str) -> tuple[str, ...]:
    """Human names for the subspace spanned by the orthonormal columns of ``U``."""
    dim, k = U.shape
    if kind == "Pose3":
        names = POSE_DIRECTIONS
    else:
        names = POSE_DIRECTIONS[:3] if kind == "Rot3" else tuple(f"component {i}" for i in range(dim))
    inside = np.sum(U ** 2, axis=1)  # ‖Uᵀ eᵢ‖²
    named = [i for i in range(dim) if inside[i] > _AXIS]
    labels = [names[i] for i in named]
    if len(named) < k:
        rest = U.copy()
        rest[named, :] = 0.0
        Q, sv, _ = np.linalg.svd(rest, full_matrices=False)
        for j in range(k - len(named)):
            q = Q[:, j] * np.sign(Q[np.argmax(np.abs(Q[:, j])), j])
            labels.append("the combined direction " + ("[ω; v] = " if kind == "Pose3" else "") +
                          "[" + ", ".join(f"{c:+.2f}" for c in q) + "]")
    return tuple(labels)


def indeterminate_key(exc: BaseException) -> int | None:
    """The key GTSAM's "Indeterminate linear system" message names, else None."""
    m = _INDETERMINATE.search(str(exc))
    return int(m.group(1)) if m else None


UNOBSERVED_REMEDY = ("add a measurement or a prior on it (BatchSmoother(on_unobserved='prior') adds a weak one "
                     "and names the directions)")


def translate(exc: BaseException, context: str, remedy: str = UNOBSERVED_REMEDY) -> EstimationError:
    """GTSAM's RuntimeError as an EstimationError naming the variable (never the bare GTSAM text); ``remedy`` is
    what to do about an indeterminate system (the caller words it from the options it has not set)."""
    key = indeterminate_key(exc)
    if key is not None:
        return EstimationError(f"{context}: the problem is under-constrained near {key_name(key)} — some of its "
                               f"directions are not observed; {remedy}")
    first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return EstimationError(f"{context}: GTSAM failed: {first_line}")
