"""The one shared numerical-Jacobian checker for factors, and the random configurations surface factors are checked at.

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
from gtsam.symbol_shorthand import G, S, X

from manipgraph import se3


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


def numerical_jacobians(factor: gtsam.NonlinearFactor, values: gtsam.Values, step: float = 1e-6
                        ) -> dict[int, np.ndarray]:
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
            raise AssertionError(f"key {gtsam.DefaultKeyFormatter(key)}: analytic block {A.shape} "
                                 f"vs numerical {N.shape}")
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


# ------------------------------------------------------------------ configurations for surface factors
# The SDF of a box is rounded within 0.1 mm of its edges (curvature 1/distance): a central difference
# of step 1e-6 is off by ~1e-5 there, so the surface factors are checked with step 1e-7.
SURFACE_STEP = 1e-7


def random_chain(rng: np.random.Generator, mount_key: bool = False):
    """Random gripper ``G(0)``, object ``X(0)`` and mount poses of a sensor chain (:mod:`manipgraph.chain`):
    ``(values, mount argument, S_T_O)``; with ``mount_key`` the mount is the variable ``S(0)``."""
    W_T_O, W_T_G = se3.random_pose(rng, 1.0, 0.1), se3.random_pose(rng, 1.0, 0.1)
    G_T_S = se3.random_pose(rng, 0.5, 0.03)
    values = gtsam.Values()
    values.insert(X(0), W_T_O)
    values.insert(G(0), W_T_G)
    if mount_key:
        values.insert(S(0), G_T_S)
    return values, (S(0) if mount_key else G_T_S), G_T_S.inverse().compose(W_T_G.inverse()).compose(W_T_O)


def near_box_edges(rng, half: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Points on random faces of a cube within 0.2 mm of an edge (or corner), up to 0.1 mm off the surface.

    Inside the box the SDF gradient jumps where two faces are equally near; a point is kept at most
    0.4× its edge gap deep, away from that crease (a central difference across it is meaningless).
    """
    axis = rng.integers(3, size=n)
    sign = rng.choice([-1.0, 1.0], size=n)
    p = rng.uniform(-half, half, (n, 3))
    rows = np.arange(n)
    for shift in (1, 2):
        close = rng.uniform(size=n) < 0.7
        other = (axis + shift) % 3
        inset = half - rng.uniform(2e-5, 2e-4, close.sum())
        p[rows[close], other[close]] = rng.choice([-1.0, 1.0], close.sum()) * inset
    gap = np.minimum(half - np.abs(p[rows, (axis + 1) % 3]), half - np.abs(p[rows, (axis + 2) % 3]))
    p[rows, axis] = sign * (half + rng.uniform(-0.4, 1.0, n) * np.minimum(gap, 1e-4))
    normals = np.zeros((n, 3))
    normals[rows, axis] = sign
    return p, normals


def grid_patch(half_width: float = 0.006, n: int = 10) -> np.ndarray:
    """An n×n GelSight-like grid of points in the sensor's contact plane z = 0 (sensor frame)."""
    u = np.linspace(-half_width, half_width, n)
    uu, vv = np.meshgrid(u, u)
    return np.stack([uu.ravel(), vv.ravel(), np.zeros(n * n)], axis=1)
