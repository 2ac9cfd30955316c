"""Consistency and efficiency of an estimator: NEES / ANEES with χ² bounds, and the Cramér–Rao bound.

Following Bar-Shalom, Li and Kirubarajan ("Estimation with Applications to
Tracking and Navigation", §5.4): for an error ``ξ`` of dimension ``d`` with
claimed covariance ``P``, ``NEES = ξᵀP⁻¹ξ ~ χ²(d)`` when the estimator is
consistent, and the average over ``N`` independent Monte Carlo trials, the
ANEES, satisfies ``N·ANEES ~ χ²(N d)``.

The Cramér–Rao bound of a scenario is the inverse Fisher information, i.e.
the marginal covariance of the graph's whitened linear system at the **true**
state (same factors, linearised at the truth).  For Gaussian factors whose
Jacobians do not depend on the measurement (priors, points on surfaces) it is
exact; for a between factor the Jacobian moves by O(σ) with the measurement,
which is negligible at the noise levels where the bound is meaningful.

Which sensor model is wrong: :func:`family_chi2` evaluates every factor at
the **true** state and projects its whitened residual onto the range of its
whitened Jacobian — the part of the residual that moves the estimate.  When a
factor's noise model is the simulator's, that projection is χ² with the
Jacobian's rank as degrees of freedom (exactly for a linear Gaussian factor), so
per family the sum over rank is ≈ 1; a family above it pulls the estimate by
more than its covariance admits (a bias, or a σ too small), one below it claims
less than its data holds.  The NEES of the estimate is made of these pulls.

Errors are in the estimate's tangent space, the frame its covariance is in:
``ξ = Log(T̂⁻¹ T)`` (body frame, [ω; v], right perturbation).
"""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np
import scipy.stats

from manipgraph import se3
from manipgraph.errors import EstimationError, MeasurementError
from manipgraph.estimators.observability import translate
from manipgraph.graph import Graph


def pose_error(T_true: gtsam.Pose3, T_est: gtsam.Pose3) -> np.ndarray:
    """``ξ = Log(T̂⁻¹ T)``: the true pose as a right perturbation of the estimate ([ω; v]), the error whose
    covariance is the estimate's marginal.  Arguments in the order of :mod:`manipgraph.metrics`: truth first."""
    return se3.local(T_est, T_true)


def nees(error: np.ndarray, covariance: np.ndarray) -> float:
    """``ξᵀ P⁻¹ ξ`` (via a Cholesky solve)."""
    e = np.asarray(error, dtype=float)
    P = np.asarray(covariance, dtype=float)
    if P.shape != (e.size, e.size):
        raise MeasurementError(f"covariance: expected shape ({e.size}, {e.size}) for an error of length {e.size}, "
                               f"got {P.shape}")
    try:
        L = np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        raise MeasurementError("covariance: not positive definite; NEES needs a proper covariance") from None
    z = np.linalg.solve(L, e)
    return float(z @ z)


def anees_bounds(dof: int, n_trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided ``confidence`` interval of the ANEES of ``n_trials`` consistent trials of ``dof`` dimensions."""
    _check_trials(n_trials, confidence)
    a = (1.0 - confidence) / 2.0
    chi2 = scipy.stats.chi2(dof * n_trials)
    return float(chi2.ppf(a) / n_trials), float(chi2.ppf(1.0 - a) / n_trials)


def rmse(errors: np.ndarray) -> float:
    """``√(mean over trials of ‖ξ‖²)`` for errors of shape (trials, d)."""
    e = np.asarray(errors, dtype=float)
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=-1))))


def efficiency_bounds(covariance: np.ndarray, n_trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Interval of ``RMSE / √trace(P)`` over ``n_trials`` trials of an efficient estimator (errors ~ N(0, P)).

    ``Σ‖ξ‖²`` is a weighted sum of χ²(N) variables (weights: the eigenvalues λ
    of P); it is matched to a scaled χ²(ν) with ``ν = N (Σλ)² / Σλ²``
    (Welch–Satterthwaite), so ``RMSE²/trace P ~ χ²(ν)/ν``.
    """
    _check_trials(n_trials, confidence)
    lam = np.linalg.eigvalsh(np.asarray(covariance, dtype=float))
    nu = n_trials * lam.sum() ** 2 / np.sum(lam ** 2)
    a = (1.0 - confidence) / 2.0
    chi2 = scipy.stats.chi2(nu)
    return float(np.sqrt(chi2.ppf(a) / nu)), float(np.sqrt(chi2.ppf(1.0 - a) / nu))


def crlb(graph: Graph, truth: gtsam.Values, keys: Sequence[int] | None = None) -> dict[int, np.ndarray]:
    """Cramér–Rao bound of each of ``keys`` (default: all): the marginal covariance of ``graph`` linearised at
    ``truth``."""
    keys = graph.keys() if keys is None else list(keys)
    try:
        marginals = gtsam.Marginals(graph.linearize(truth), truth)
    except RuntimeError as exc:
        raise translate(exc, "Cramér–Rao bound") from None
    return {k: np.asarray(marginals.marginalCovariance(k)) for k in keys}


def family_chi2(graph: Graph, truth: gtsam.Values) -> dict[str, tuple[float, int]]:
    """Per factor family, ``(Σ ‖P r̃‖², Σ rank)`` over its factors at ``truth``: ``r̃`` the whitened residual,
    ``P`` the projector onto the range of the whitened Jacobian (singular values above 1e-6 of the largest
    count toward the rank; module docstring)."""
    graph.validate(truth)
    out: dict[str, tuple[float, int]] = {}
    for f in graph.factors:
        A, b = (np.asarray(m) for m in f.factor.linearize(truth).jacobian())
        U, S, _ = np.linalg.svd(A, full_matrices=False)
        U = U[:, S > 1e-6 * S[0]] if S.size and S[0] > 0 else U[:, :0]
        c, rank = out.get(f.family, (0.0, 0))
        out[f.family] = (c + float(np.sum((U.T @ b) ** 2)), rank + U.shape[1])
    return out


def _check_trials(n_trials: int, confidence: float) -> None:
    if not (isinstance(n_trials, (int, np.integer)) and n_trials >= 1):
        raise EstimationError(f"n_trials: must be an int ≥ 1, got {n_trials!r}")
    if not 0.0 < confidence < 1.0:
        raise EstimationError(f"confidence: must lie in (0, 1), got {confidence}")
