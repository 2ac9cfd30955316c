"""Under-constrained problems: find the unobserved directions of each variable, name them, fix them.

GTSAM either raises a bare ``RuntimeError`` ("Indeterminate linear system
detected while working near variable …": Gauss–Newton elimination, Marginals,
iSAM2) or, with Levenberg–Marquardt, lets the unobserved directions drift
silently (docs/engine-notes.md "Under-constrained problems").  Neither tells the user
*what* is missing.

The test used here is a two-scale weak-prior comparison.  Every variable gets
a weak prior with standard deviations ``S`` (1 rad / 1 m by default, weak
against millimetre measurements but far above the ~1e-9 information ratio
below which GTSAM's factorisation breaks), and the marginal covariances are
computed once with ``S`` and once with ``10 S``.  A direction whose marginal
variance grows with the prior (generalised eigenvalue of the two whitened
marginals above 10, i.e. measurement information below a tenth of the weak
prior's) is determined by the prior, not by the measurements: it is
unobserved.  The comparison is per variable but sees joint (gauge) modes too —
the yaw common to a whole chain grows by 100 in every pose of the chain.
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
_SCALE = 10.0  # second prior scale: variances ×100
_RATIO = 10.0  # generalised-eigenvalue threshold ⇔ measurement information < 0.1 × weak prior
_AXIS = 0.9  # an axis is named when this much of it lies in the unobserved subspace
_INDETERMINATE = re.compile(r"Indeterminate linear system detected while working near variable\s+(\d+)")


@dataclass(frozen=True)
class Unobserved:
    """The directions of ``key``'s tangent space ([ω; v] for a pose) that no measurement constrains."""

    key: int
    directions: np.ndarray  # (k, dim) orthonormal rows in the whitened tangent space
    labels: tuple[str, ...]
    action: str = "a weak prior was used"

    @property
    def message(self) -> str:
        names = " and ".join(self.labels) if len(self.labels) <= 2 else ", ".join(self.labels[:-1]) + " and " + self.labels[-1]
        verb = "is" if len(self.labels) == 1 else "are"
        return f"{key_name(self.key)}: {names} {verb} not observed; {self.action}"


def tangent_dim(kind: str, value) -> int:
    return {"Pose3": 6, "Rot3": 3, "Double": 1}.get(kind) or int(np.asarray(value).size)


def weak_sigmas(kind: str, dim: int, scale: float = 1.0) -> np.ndarray:
    if kind == "Pose3":
        return scale * np.r_[np.full(3, WEAK_SIGMA_ROT), np.full(3, WEAK_SIGMA_T)]
    if kind == "Rot3":
        return scale * np.full(3, WEAK_SIGMA_ROT)
    return scale * np.full(dim, WEAK_SIGMA_T)


def weak_prior(key: int, kind: str, value, scale: float = 1.0) -> gtsam.NonlinearFactor:
    """A weak prior on ``key`` at ``value`` (standard deviations :func:`weak_sigmas` × ``scale``)."""
    noise = gtsam.noiseModel.Diagonal.Sigmas(weak_sigmas(kind, tangent_dim(kind, value), scale))
    if kind == "Pose3":
        return gtsam.PriorFactorPose3(key, value, noise)
    if kind == "Rot3":
        return gtsam.PriorFactorRot3(key, value, noise)
    if kind == "Double":
        return gtsam.PriorFactorDouble(key, value, noise)
    return gtsam.PriorFactorVector(key, np.asarray(value, dtype=float), noise)


def find_unobserved(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, kinds: dict[int, str],
                    keys: Sequence[int] | None = None) -> list[Unobserved]:
    """Unobserved directions of ``keys`` (default: all) of ``graph`` linearised at ``values``."""
    keys = list(kinds) if keys is None else list(keys)
    marginals = []
    for scale in (1.0, _SCALE):
        g = gtsam.NonlinearFactorGraph(graph)
        for k, kind in kinds.items():
            g.add(weak_prior(k, kind, value_at(values, k, kind), scale))
        try:
            marginals.append(gtsam.Marginals(g, values))
        except RuntimeError as exc:  # only when the weak prior is swamped (information ratio < ~1e-9)
            raise translate(exc, "the measurements are too strong for the weak-prior observability test") from None
    out = []
    for k in keys:
        kind = kinds[k]
        s_inv = 1.0 / weak_sigmas(kind, tangent_dim(kind, value_at(values, k, kind)))
        W1, W2 = ((s_inv[:, None] * m.marginalCovariance(k) * s_inv[None, :]) for m in marginals)
        lam, V = scipy.linalg.eigh((W2 + W2.T) / 2, (W1 + W1.T) / 2)
        U = V[:, lam > _RATIO]
        if U.shape[1]:
            U, _ = np.linalg.qr(U)
            out.append(Unobserved(k, U.T, describe(U, kind)))
    return out


def describe(U: np.ndarray, kind: str) -> tuple[str, ...]:
    """Human names for the subspace spanned by the orthonormal columns of ``U``."""
    dim, k = U.shape
    names = POSE_DIRECTIONS if kind == "Pose3" else POSE_DIRECTIONS[:3] if kind == "Rot3" else tuple(f"component {i}" for i in range(dim))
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


def translate(exc: BaseException, context: str) -> EstimationError:
    """GTSAM's RuntimeError as an EstimationError naming the variable (never the bare GTSAM text)."""
    key = indeterminate_key(exc)
    if key is not None:
        return EstimationError(f"{context}: the problem is under-constrained near {key_name(key)} — some of its directions "
                               "are not observed; add a measurement or a prior on it (BatchSmoother(on_unobserved='prior') "
                               "adds a weak one and names the directions)")
    return EstimationError(f"{context}: GTSAM failed: {str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__}")
