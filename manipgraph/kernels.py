"""Compiled inner loops (numba) of the hot paths: SDF queries and the surface factors' Jacobian rows.

A 1,000-point tactile patch is linearized thousands of times in a tracking
run; in numpy each of its dozen array operations costs a few microseconds of
call overhead on top of the arithmetic, which dominated a linearize (the measured
figures are in ``benchmarks/bench_factors_surface.py``'s output).  These loops do the
same arithmetic in one pass per point.  The
tests hold each to a reference: the primitive SDFs to closed forms, the mesh
grid to open3d's exact distance, both to central differences
(``tests/core/test_objects.py``); the rows to the
:mod:`manipgraph.se3` point-Jacobian chain (``tests/factors/test_tactile_contact.py``),
the weights to :func:`manipgraph.factors.tactile_patch.point_weights`
(``tests/core/test_kernels.py``).  Callers validate their inputs first: the
kernels assume finite float64 arrays of the documented shapes and write into
preallocated outputs; a NaN point yields NaN, never an out-of-range index.  ``cache=True`` keeps
the compiled code next to the module, so only the first process on a machine pays the compile time.
"""

from __future__ import annotations

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def box_sdf(p: np.ndarray, half: np.ndarray, d: np.ndarray, g: np.ndarray) -> None:
    """Signed distance ``d`` (N,) and gradient ``g`` (N, 3) of the box ``|x| ≤ half`` at points ``p`` (N, 3).

    Outside, the gradient is the unit vector from the nearest surface point;
    inside, the outward normal of the nearest face (the first axis on a tie).
    """
    for i in range(p.shape[0]):
        q0 = abs(p[i, 0]) - half[0]
        q1 = abs(p[i, 1]) - half[1]
        q2 = abs(p[i, 2]) - half[2]
        a0, a1, a2 = max(q0, 0.0), max(q1, 0.0), max(q2, 0.0)
        out = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        d[i] = out + min(max(q0, max(q1, q2)), 0.0)
        if out > 0.0:
            a0, a1, a2 = a0 / out, a1 / out, a2 / out
        elif q0 >= q1 and q0 >= q2:
            a0 = 1.0
        elif q1 >= q2:
            a1 = 1.0
        else:
            a2 = 1.0
        g[i, 0] = a0 if p[i, 0] >= 0.0 else -a0
        g[i, 1] = a1 if p[i, 1] >= 0.0 else -a1
        g[i, 2] = a2 if p[i, 2] >= 0.0 else -a2


@_jit
def cylinder_sdf(p: np.ndarray, radius: float, half_height: float, d: np.ndarray, g: np.ndarray) -> None:
    """Signed distance and gradient of the solid cylinder ``ρ ≤ radius, |z| ≤ half_height`` (axis z).

    The folded profile ``(ρ − radius, |z| − half_height)`` is a 2-D box; its
    gradient is revolved about the axis (radial direction (1, 0, 0) on the axis).
    """
    for i in range(p.shape[0]):
        x, y, z = p[i, 0], p[i, 1], p[i, 2]
        rho = np.sqrt(x * x + y * y)
        if rho < 1e-15:
            ux, uy = 1.0, 0.0
        else:
            ux, uy = x / rho, y / rho
        q0, q1 = rho - radius, abs(z) - half_height
        a0, a1 = max(q0, 0.0), max(q1, 0.0)
        out = np.sqrt(a0 * a0 + a1 * a1)
        d[i] = out + min(max(q0, q1), 0.0)
        if out > 0.0:
            a0, a1 = a0 / out, a1 / out
        elif q0 >= q1:
            a0 = 1.0
        else:
            a1 = 1.0
        g[i, 0] = a0 * ux
        g[i, 1] = a0 * uy
        g[i, 2] = a1 if z >= 0.0 else -a1


@_jit
def transform_points(R: np.ndarray, t: np.ndarray, p_S: np.ndarray, p_O: np.ndarray) -> None:
    """``p_O[i] = R p_S[:, i] + t`` for coordinate-major ``p_S`` (3, N) into ``p_O`` (N, 3)."""
    for i in range(p_S.shape[1]):
        x, y, z = p_S[0, i], p_S[1, i], p_S[2, i]
        for r in range(3):
            p_O[i, r] = R[r, 0] * x + R[r, 1] * y + R[r, 2] * z + t[r]


@_jit
def surface_rows(R: np.ndarray, p_S: np.ndarray, g_O: np.ndarray, scale: np.ndarray, adjoints_T: np.ndarray,
                 out: np.ndarray) -> None:
    """Jacobian rows of scalar residuals with object-frame gradients ``g_O`` (N, 3), mapped to every key.

    Per point: ``g_S = Rᵀ g_O``, ``j = scale·[p_S × g_S; g_S]`` (the row w.r.t. a
    right perturbation of ``O_T_S = (R, t)``), then ``out[:, i] = adjoints_T j``
    for the stacked transposed adjoints (6K, 6) of :class:`~manipgraph.chain.Frames`;
    ``out`` is (6K, N).
    """
    n = p_S.shape[1]
    j = np.empty((6, n))
    for i in range(n):
        gx, gy, gz = g_O[i, 0], g_O[i, 1], g_O[i, 2]
        s = scale[i]
        jx = s * (R[0, 0] * gx + R[1, 0] * gy + R[2, 0] * gz)
        jy = s * (R[0, 1] * gx + R[1, 1] * gy + R[2, 1] * gz)
        jz = s * (R[0, 2] * gx + R[1, 2] * gy + R[2, 2] * gz)
        x, y, z = p_S[0, i], p_S[1, i], p_S[2, i]
        j[0, i] = y * jz - z * jy
        j[1, i] = z * jx - x * jz
        j[2, i] = x * jy - y * jx
        j[3, i], j[4, i], j[5, i] = jx, jy, jz
    for r in range(adjoints_T.shape[0]):  # point loop innermost: vectorised
        a0, a1, a2, a3, a4, a5 = (adjoints_T[r, 0], adjoints_T[r, 1], adjoints_T[r, 2],
                                  adjoints_T[r, 3], adjoints_T[r, 4], adjoints_T[r, 5])
        for i in range(n):
            out[r, i] = a0 * j[0, i] + a1 * j[1, i] + a2 * j[2, i] + a3 * j[3, i] + a4 * j[4, i] + a5 * j[5, i]


@_jit
def irls_reweight(d: np.ndarray, sigma: float, cauchy: bool, k: float, scale: np.ndarray) -> None:
    """Square-root IRLS weights ``√(ψ(u)/u)`` at ``u = d/σ`` into ``scale``, and ``d`` scaled by them in place.

    Huber (``cauchy`` False) ``w = min(1, k/|u|)``, Cauchy ``w = 1/(1 + (u/k)²)``,
    as :func:`manipgraph.factors.tactile_patch.point_weights`.
    """
    for i in range(d.shape[0]):
        a = abs(d[i]) / sigma
        if cauchy:
            scale[i] = 1.0 / np.sqrt(1.0 + (a / k) ** 2)
        else:
            scale[i] = 1.0 if a <= k else np.sqrt(k / a)
        d[i] *= scale[i]


@_jit
def _grid_axis(x: float, origin: float, spacing: float, nodes: int) -> tuple[int, float, float]:
    """Cell index, fraction within the cell, and metres beyond the grid of coordinate ``x`` on one axis."""
    u = (x - origin) / spacing
    c = min(max(u, 0.0), nodes - 1.0)
    i = min(int(c), nodes - 2)
    return i, c - i, (u - c) * spacing


@_jit
def grid_sdf(p: np.ndarray, origin: np.ndarray, spacing: float, values: np.ndarray, d: np.ndarray,
             g: np.ndarray) -> None:
    """Trilinear interpolation of node ``values`` (nx, ny, nz) on the grid ``origin + spacing·(i, j, k)``.

    The gradient is the derivative of the interpolant.  Outside the grid a point is clamped onto it and
    ``d = |p − clamp(p)| + grid(clamp(p))`` (an upper bound of the distance); the gradient takes the
    clamped axes from the direction back to the grid, the others from the interpolant.  A non-finite
    point gives NaN (callers that skip validation detect it in their residuals).
    """
    nx, ny, nz = values.shape
    for n in range(p.shape[0]):
        if not (np.isfinite(p[n, 0]) and np.isfinite(p[n, 1]) and np.isfinite(p[n, 2])):
            d[n] = g[n, 0] = g[n, 1] = g[n, 2] = np.nan  # never an index from NaN
            continue
        i, fx, bx = _grid_axis(p[n, 0], origin[0], spacing, nx)
        j, fy, by = _grid_axis(p[n, 1], origin[1], spacing, ny)
        k, fz, bz = _grid_axis(p[n, 2], origin[2], spacing, nz)
        a00, a01 = float(values[i, j, k]), float(values[i, j + 1, k])
        a10, a11 = float(values[i + 1, j, k]), float(values[i + 1, j + 1, k])
        dz00, dz01 = values[i, j, k + 1] - a00, values[i, j + 1, k + 1] - a01
        dz10, dz11 = values[i + 1, j, k + 1] - a10, values[i + 1, j + 1, k + 1] - a11
        c00, c01, c10, c11 = a00 + fz * dz00, a01 + fz * dz01, a10 + fz * dz10, a11 + fz * dz11
        dy0, dy1 = c01 - c00, c11 - c10
        c0, c1 = c00 + fy * dy0, c10 + fy * dy1
        gx = (c1 - c0) / spacing
        gy = (dy0 + fx * (dy1 - dy0)) / spacing
        ez0, ez1 = dz00 + fy * (dz01 - dz00), dz10 + fy * (dz11 - dz10)
        gz = (ez0 + fx * (ez1 - ez0)) / spacing
        off = np.sqrt(bx * bx + by * by + bz * bz)
        d[n] = c0 + fx * (c1 - c0) + off
        if off > 0.0:
            gx = bx / off if bx != 0.0 else gx
            gy = by / off if by != 0.0 else gy
            gz = bz / off if bz != 0.0 else gz
        g[n, 0], g[n, 1], g[n, 2] = gx, gy, gz
