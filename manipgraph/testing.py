"""The one shared numerical-Jacobian checker for factors.

Every factor's analytic Jacobians are compared with central differences on
the manifold: each variable is perturbed by ``retract(±h eᵢ)`` in its own
tangent space (right perturbation for Pose3, addition for vectors), which is
exactly the convention the analytic blocks must follow.  Comparison is on the
*whitened* system that GTSAM itself builds (``factor.linearize``), so a wrong
sign, a left/right perturbation mix-up or a wrong ordering [ω; v] fails.
"""

from __future__ import annotations

from collections.abc import Callable

import gtsam
import numpy as np


def analytic_jacobians(factor: gtsam.NonlinearFactor, values: gtsam.Values) -> dict[int, np.ndarray]:
    """Whitened Jacobian blocks ``{key: A_key}`` of ``factor.linearize(values)``."""
    linear = factor.linearize(values)
    A, _ = linear.jacobian()
    dims = values.zeroVectors()
    blocks, col = {}, 0
    for key in linear.keys():
        d = dims.at(key).shape[0]
        blocks[key] = A[:, col:col + d]
        col += d
    return blocks


def numerical_jacobians(factor: gtsam.NonlinearFactor, values: gtsam.Values, step: float = 1e-6) -> dict[int, np.ndarray]:
    """Central differences of ``factor.whitenedError`` on the manifold, ``{key: J_key}``."""
    dims = values.zeroVectors()
    out = {}
    for key in factor.keys():
        d = dims.at(key).shape[0]
        cols = []
        for i in range(d):
            e = np.zeros(d)
            e[i] = step
            cols.append((_whitened_at(factor, values, key, e) - _whitened_at(factor, values, key, -e)) / (2 * step))
        out[key] = np.stack(cols, axis=1)
    return out


def check_jacobians(factor: gtsam.NonlinearFactor, values: gtsam.Values, *, step: float = 1e-6,
                    rtol: float = 1e-5, atol: float = 1e-7) -> None:
    """Assert analytic == numerical Jacobians: ``|A − N| ≤ atol + rtol·max|N|`` per block.

    Raises ``AssertionError`` naming the key and the worst entry.  Use a
    Gaussian (non-robust) noise model: a robust kernel reweights the whitened
    system and is checked separately.
    """
    analytic = analytic_jacobians(factor, values)
    numeric = numerical_jacobians(factor, values, step)
    for key, N in numeric.items():
        A = analytic[key]
        if A.shape != N.shape:
            raise AssertionError(f"key {gtsam.DefaultKeyFormatter(key)}: analytic block {A.shape} vs numerical {N.shape}")
        scale = max(float(np.max(np.abs(N))), 1.0)
        err = np.abs(A - N)
        if np.max(err) > atol * scale + rtol * scale:
            r, c = np.unravel_index(np.argmax(err), err.shape)
            raise AssertionError(
                f"key {gtsam.DefaultKeyFormatter(key)}: Jacobian mismatch at row {r}, column {c}: "
                f"analytic {A[r, c]:.6g} vs numerical {N[r, c]:.6g} (max |Δ| {np.max(err):.3g}, scale {scale:.3g})"
            )


def check_jacobians_random(build: Callable[[np.random.Generator], tuple[gtsam.NonlinearFactor, gtsam.Values]],
                           n: int = 20, seed: int = 0, **tolerances) -> int:
    """Run :func:`check_jacobians` at ``n`` configurations from ``build(rng)`` (seeded); returns ``n``."""
    rng = np.random.default_rng(seed)
    for trial in range(n):
        factor, values = build(rng)
        try:
            check_jacobians(factor, values, **tolerances)
        except AssertionError as exc:
            raise AssertionError(f"configuration {trial} (seed {seed}): {exc}") from None
    return n


def _whitened_at(factor, values: gtsam.Values, key: int, delta: np.ndarray) -> np.ndarray:
    dv = gtsam.VectorValues()
    dv.insert(key, delta)
    return np.asarray(factor.whitenedError(values.retract(dv)), dtype=float)
