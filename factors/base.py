"""What every factor family shares: the shape-checked CustomFactor wrapper and noise models.

A factor is keys + a validated measurement record + a noise model (GTSAM's
Python examples).  :func:`custom_factor` turns an ``evaluate(values, want_H)``
function that returns the unwhitened residual and, when asked, one Jacobian
per key into a :class:`gtsam.CustomFactor`.  It checks, in Python, before
GTSAM sees anything, that the residual has the noise model's dimension and is
finite, and that every Jacobian is ``(len(r), dim(key))`` — a wrong row count
corrupts GTSAM's memory, a wrong column count is silently accepted.

:class:`~manipgraph.factor.Factor` (in the core, so that every layer can hold one) pairs the GTSAM
factor with its family name, so estimators can report residuals per family.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Literal

import gtsam
import numpy as np

from manipgraph.errors import FactorError, ModelError
from manipgraph.factor import Factor, check_key

RobustKind = Literal["huber", "cauchy", "tukey", "geman_mcclure", "dcs", "welsch"]

_KERNELS = {
    "huber": gtsam.noiseModel.mEstimator.Huber,
    "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
    "tukey": gtsam.noiseModel.mEstimator.Tukey,
    "geman_mcclure": gtsam.noiseModel.mEstimator.GemanMcClure,
    "dcs": gtsam.noiseModel.mEstimator.DCS,
    "welsch": gtsam.noiseModel.mEstimator.Welsch,
}

Evaluate = Callable[[gtsam.Values, bool], tuple[np.ndarray, Sequence[np.ndarray] | None]]


def noise_model(*, sigmas: Sequence[float] | np.ndarray | None = None, covariance: np.ndarray | None = None,
                dim: int | None = None, robust: RobustKind | None = None, robust_k: float = 1.345,
                field: str = "noise") -> gtsam.noiseModel.Base:
    """A Gaussian noise model from per-dimension ``sigmas`` (or one sigma broadcast to ``dim``) or a
    full ``covariance``, optionally wrapped in a robust kernel (``k`` in whitened units)."""
    if (sigmas is None) == (covariance is None):
        raise FactorError(f"{field}: give exactly one of sigmas= or covariance=")
    if covariance is not None:
        cov = np.asarray(covariance, dtype=float)
        if cov.ndim != 2 or cov.shape[0] != cov.shape[1] or (dim is not None and cov.shape[0] != dim):
            want = "" if dim is None else f" ({dim}×{dim})"
            raise FactorError(f"{field}: covariance must be square{want}, got shape {cov.shape}")
        if not np.all(np.isfinite(cov)) or not np.allclose(cov, cov.T, rtol=1e-9, atol=1e-12 * np.abs(cov).max()):
            raise FactorError(f"{field}: covariance must be finite and symmetric; it is not made symmetric for you")
        if np.linalg.eigvalsh(cov).min() <= 0:
            raise FactorError(f"{field}: covariance must be positive definite (smallest eigenvalue ≤ 0)")
        base = gtsam.noiseModel.Gaussian.Covariance((cov + cov.T) / 2)  # exact symmetry for the Cholesky factor
    else:
        s = np.atleast_1d(np.asarray(sigmas, dtype=float))
        if s.ndim != 1:
            raise FactorError(f"{field}: sigmas must be 1-D, got shape {s.shape}")
        if s.size == 1 and dim is not None:
            s = np.full(dim, s[0])
        if dim is not None and s.size != dim:
            raise FactorError(f"{field}: expected {dim} sigmas, got {s.size}")
        if not np.all(np.isfinite(s)) or np.any(s <= 0):
            raise FactorError(f"{field}: sigmas must be finite and > 0, got {s}")
        base = gtsam.noiseModel.Diagonal.Sigmas(s)
    if robust is None:
        return base
    if robust not in _KERNELS:
        raise FactorError(f"{field}: unknown robust kernel {robust!r}; choose one of {sorted(_KERNELS)}")
    if not (np.isfinite(robust_k) and robust_k > 0):
        raise FactorError(f"{field}: robust_k must be > 0, got {robust_k}")
    return gtsam.noiseModel.Robust.Create(_KERNELS[robust].Create(robust_k), base)


def custom_factor(keys: Sequence[int], dims: Sequence[int], noise: gtsam.noiseModel.Base,
                  evaluate: Evaluate, family: str, *, reweights: bool = False) -> Factor:
    """Wrap ``evaluate`` as a shape-checked :class:`gtsam.CustomFactor` (``reweights``: ``evaluate`` applies
    its own robust weights, :class:`~manipgraph.factor.Factor`).

    ``evaluate(values, want_H)`` returns ``(r, Hs)`` with ``r`` the unwhitened
    residual of length ``noise.dim()`` and, when ``want_H``, ``Hs[i]`` of shape
    ``(len(r), dims[i])`` for ``keys[i]``.
    """
    keys, dims = list(keys), [int(d) for d in dims]
    if len(keys) != len(dims) or len(set(keys)) != len(keys):
        names = [gtsam.DefaultKeyFormatter(k) for k in keys]
        raise FactorError(f"{family}: keys {names} must be distinct, one dim each")
    m = noise.dim()

    def callback(this: gtsam.CustomFactor, values: gtsam.Values, H):
        r, Hs = evaluate(values, H is not None)
        r = np.asarray(r, dtype=float)
        if r.shape != (m,):
            raise FactorError(f"{family}: residual has shape {r.shape}, the noise model expects ({m},)")
        if not math.isfinite(r.sum()) and not np.all(np.isfinite(r)):  # a finite sum: all finite, in one pass
            raise FactorError(f"{family}: non-finite residual at {[gtsam.DefaultKeyFormatter(k) for k in keys]}")
        if H is not None:
            if Hs is None or len(Hs) != len(keys):
                raise FactorError(f"{family}: expected {len(keys)} Jacobians")
            for i, (J, d) in enumerate(zip(Hs, dims)):
                J = np.asarray(J, dtype=float)
                if J.shape != (m, d):
                    raise FactorError(f"{family}: Jacobian {i} ({gtsam.DefaultKeyFormatter(keys[i])}) has shape "
                                      f"{J.shape}, expected ({m}, {d})")
                H[i] = J
        return r

    return Factor(family, gtsam.CustomFactor(noise, keys, callback), reweights)


def distinct_keys(family: str, **keys) -> list[int]:
    """The named keys as ints, in argument order; a :class:`FactorError` naming the argument when one is not
    a GTSAM key or when two arguments name the same variable (a factor between a variable and itself)."""
    out: dict[str, int] = {}
    for name, key in keys.items():
        key = check_key(key, name, family)
        same = [other for other, k in out.items() if k == key]
        if same:
            raise FactorError(f"{family}: {name} and {same[0]} are the same key {gtsam.DefaultKeyFormatter(key)}; "
                              "they must be distinct variables")
        out[name] = key
    return list(out.values())


def check_record(record, cls: type, family: str, name: str):
    """The record itself if it is a validated ``cls`` (``manipgraph.records``), else a :class:`FactorError`."""
    if not isinstance(record, cls):
        raise FactorError(f"{family}: {name} must be a manipgraph.records.{cls.__name__}, got {type(record).__name__}; "
                          f"build one with manipgraph.records.{cls.__name__}(...) so it is validated first")
    return record


def check_positive(value, name: str, family: str) -> float:
    """A finite float > 0, or a :class:`FactorError` naming ``name``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not np.isfinite(v) or v <= 0.0:
        raise FactorError(f"{family}: {name} must be a finite number > 0, got {value!r}")
    return v


def check_model(model, family: str):
    """An object model whose ``sdf_and_gradient`` (and its unvalidated twin ``sdf_and_gradient_unchecked``, which
    the factors call at every linearisation) answers (N,) distances and (N, 3) gradients for (N, 3) points."""
    query = getattr(model, "sdf_and_gradient", None)
    if not (callable(query) and callable(getattr(model, "sdf_and_gradient_unchecked", None))):
        raise ModelError(f"{family}: model must be a manipgraph ObjectModel with sdf_and_gradient(p_O), "
                         f"got {type(model).__name__}; use manipgraph.objects.get(name)")
    d, grad = query(np.zeros((2, 3)))
    if np.shape(d) != (2,) or np.shape(grad) != (2, 3):
        raise ModelError(f"{family}: model.sdf_and_gradient returned shapes {np.shape(d)} and {np.shape(grad)} "
                         "for 2 points; expected (2,) and (2, 3)")
    return model
