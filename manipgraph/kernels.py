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


# Kinematic trees (manipgraph.robots.model).  A *plan* is the list of joints that one query runs, parents
# before children: ``steps`` (S, 4) int64 rows (parent step or -1 for the root link, kind 0 fixed / 1 revolute /
# 2 prismatic, driving actuated joint, output slot or -1) and ``geometry`` (S, 17) float64 rows (the parent →
# child transform at zero as its top 3 × 4 block, row-major; the unit axis in the child frame; the mimic
# multiplier and offset: the joint's value is ``multiplier · q[driver] + offset``, 1 and 0 when actuated).
# Few arguments on purpose: a compiled call's overhead grows with every array it is passed.


@_jit
def _first_bad_joint(Q: np.ndarray, limits: np.ndarray, check_limits: bool) -> int:
    """Flat index of the first non-finite (or, with ``check_limits``, outside ``limits`` (n, 2)) entry of ``Q``;
    -1 if none."""
    B, n = Q.shape
    for b in range(B):
        for i in range(n):
            x = Q[b, i]
            if not np.isfinite(x) or (check_limits and (x < limits[i, 0] or x > limits[i, 1])):
                return b * n + i
    return -1


@_jit
def _tree_pass(q: np.ndarray, steps: np.ndarray, geometry: np.ndarray, frames: np.ndarray, w: np.ndarray,
               p: np.ndarray) -> None:
    """The pose (3 × 4) after every step into ``frames`` (S, 3, 4); for a movable joint, its world axis ``w[s]``
    and origin ``p[s]``."""
    for s in range(steps.shape[0]):
        parent, kind = steps[s, 0], steps[s, 1]
        g, T = geometry[s], frames[s]
        if parent < 0:
            for r in range(3):
                for c in range(4):
                    T[r, c] = g[4 * r + c]
        else:
            P = frames[parent]
            for r in range(3):  # T = P · O
                for c in range(4):
                    T[r, c] = P[r, 0] * g[c] + P[r, 1] * g[4 + c] + P[r, 2] * g[8 + c] + (P[r, 3] if c == 3 else 0.0)
        if kind == 0:
            continue
        value = g[15] * q[steps[s, 2]] + g[16]
        ax, ay, az = g[12], g[13], g[14]
        for r in range(3):
            w[s, r] = T[r, 0] * ax + T[r, 1] * ay + T[r, 2] * az
            p[s, r] = T[r, 3]
        if kind == 2:
            for r in range(3):
                T[r, 3] += value * w[s, r]
            continue
        # Rodrigues: T[:, :3] ← T[:, :3] · (I + sin θ [a]× + (1 − cos θ) [a]×²)
        st, vt = np.sin(value), 1.0 - np.cos(value)
        R00, R01, R02 = 1.0 - vt * (ay * ay + az * az), vt * ax * ay - st * az, vt * ax * az + st * ay
        R10, R11, R12 = vt * ax * ay + st * az, 1.0 - vt * (ax * ax + az * az), vt * ay * az - st * ax
        R20, R21, R22 = vt * ax * az - st * ay, vt * ay * az + st * ax, 1.0 - vt * (ax * ax + ay * ay)
        for r in range(3):
            a0, a1, a2 = T[r, 0], T[r, 1], T[r, 2]
            T[r, 0] = a0 * R00 + a1 * R10 + a2 * R20
            T[r, 1] = a0 * R01 + a1 * R11 + a2 * R21
            T[r, 2] = a0 * R02 + a1 * R12 + a2 * R22


@_jit
def _store(T: np.ndarray, out: np.ndarray) -> None:
    for r in range(3):
        for c in range(4):
            out[r, c] = T[r, c]
    out[3, 0], out[3, 1], out[3, 2], out[3, 3] = 0.0, 0.0, 0.0, 1.0


@_jit
def tree_fk(Q: np.ndarray, limits: np.ndarray, check_limits: bool, steps: np.ndarray, geometry: np.ndarray,
            out: np.ndarray) -> int:
    """Root → link poses of the plan's output slots for each configuration ``Q`` (B, n) into ``out``
    (B, K, 4, 4); returns -1, or the flat index of the first bad entry of ``Q`` (non-finite, or outside
    ``limits`` with ``check_limits``) before computing anything."""
    bad = _first_bad_joint(Q, limits, check_limits)
    if bad >= 0:
        return bad
    S = steps.shape[0]
    frames, w, p = np.empty((S, 3, 4)), np.empty((S, 3)), np.empty((S, 3))
    for b in range(Q.shape[0]):
        _tree_pass(Q[b], steps, geometry, frames, w, p)
        for s in range(S):
            if steps[s, 3] >= 0:
                _store(frames[s], out[b, steps[s, 3]])
    return -1


@_jit
def tree_jacobian(Q: np.ndarray, limits: np.ndarray, check_limits: bool, steps: np.ndarray, geometry: np.ndarray,
                  out_T: np.ndarray, out_J: np.ndarray) -> int:
    """Pose ``out_T`` (B, 4, 4) and body Jacobian ``out_J`` (B, 6, n) in [ω; v] of the link after the plan's
    last step (a root → link path): ``T(q + dq) ≈ T(q) Exp(J dq)``.  A revolute joint with world axis w at p
    gives the column ``Rᵀ [w; w × (p_L − p)]``, a prismatic one ``Rᵀ [0; w]``, added to its driver's column
    times the multiplier.  Returns as :func:`tree_fk`."""
    bad = _first_bad_joint(Q, limits, check_limits)
    if bad >= 0:
        return bad
    S = steps.shape[0]
    frames, w, p = np.empty((S, 3, 4)), np.empty((S, 3)), np.empty((S, 3))
    for b in range(Q.shape[0]):
        _tree_pass(Q[b], steps, geometry, frames, w, p)
        T, J = frames[S - 1], out_J[b]
        _store(T, out_T[b])
        J[:, :] = 0.0
        for s in range(S):
            kind = steps[s, 1]
            if kind == 0:
                continue
            wx, wy, wz = w[s, 0], w[s, 1], w[s, 2]
            if kind == 1:
                dx, dy, dz = T[0, 3] - p[s, 0], T[1, 3] - p[s, 1], T[2, 3] - p[s, 2]
                vx, vy, vz = wy * dz - wz * dy, wz * dx - wx * dz, wx * dy - wy * dx
            else:
                vx, vy, vz = wx, wy, wz
                wx, wy, wz = 0.0, 0.0, 0.0
            k, mult = steps[s, 2], geometry[s, 15]
            for r in range(3):
                J[r, k] += mult * (T[0, r] * wx + T[1, r] * wy + T[2, r] * wz)
                J[3 + r, k] += mult * (T[0, r] * vx + T[1, r] * vy + T[2, r] * vz)
    return -1
