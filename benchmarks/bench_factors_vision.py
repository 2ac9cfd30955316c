"""Vision factors: silhouette linearize with 2,000 rays vs the same residual built by a per-ray Python loop;
vision-centroid linearize vs the built-in vision-pose between factor it complements."""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import C, X

import manipgraph as mg
from benchmarks._timing import median_time, row
from manipgraph import se3
from manipgraph.factors.silhouette import DEFAULT_SAMPLES, SILHOUETTE, SilhouetteResidual, silhouette
from manipgraph.factors.vision import VisibleSurface, camera_in_object, vision_centroid, vision_pose
from manipgraph.records import CentroidObservation, PoseDetection, SilhouetteRays

N_RAYS = 2000
REPEATS, LOOP_REPEATS = 30, 5


def run(quick: bool = False) -> list[dict]:
    repeats, loop_repeats = (2, 1) if quick else (REPEATS, LOOP_REPEATS)
    cube = mg.objects.get("rubiks_cube")
    W_T_O = se3.expmap([0.3, -0.5, 0.8, 0.5, 0.0, 0.03])
    W_T_C = se3.look_at(W_T_O.translation() + np.array([0.25, 0.15, 0.2]), W_T_O.translation())
    values = gtsam.Values()
    values.insert(C(0), W_T_C)
    values.insert(X(0), W_T_O.compose(se3.expmap([0.03, -0.02, 0.04, 0.003, -0.002, 0.002])))  # off the truth
    rows = []

    rays = SilhouetteRays(d_C=_silhouette_rays(cube, W_T_C, W_T_O), sigma=1e-3)
    f = silhouette(C(0), X(0), rays, cube)
    kernel = SilhouetteResidual(rays.d_C, VisibleSurface(cube, DEFAULT_SAMPLES, 0, SILHOUETTE), (C(0), X(0)))
    r_loop, _ = _per_ray_loop(kernel, values)
    if not np.allclose(r_loop, f.factor.unwhitenedError(values), atol=1e-12):
        raise AssertionError("the per-ray loop baseline does not reproduce the factor's residual")
    t_factor = median_time(lambda: f.factor.linearize(values), repeats)
    t_loop = median_time(lambda: _per_ray_loop(kernel, values), loop_repeats)
    rows.append(row(f"silhouette linearize {N_RAYS} rays, {DEFAULT_SAMPLES} samples", t_factor * 1e3, "ms",
                    "same residual + Jacobians, per-ray Python loop", t_loop * 1e3, lower_is_better=True))

    obs = CentroidObservation(p_C=W_T_C.transformTo(W_T_O.translation()), covariance=np.eye(3) * 1e-6)
    det = PoseDetection(C_T_O=W_T_C.between(W_T_O), covariance=np.eye(6) * 1e-4)
    between = vision_pose(C(0), X(0), det).factor
    t_between = median_time(lambda: between.linearize(values), repeats)
    for n in (500, 2000):
        centroid = vision_centroid(C(0), X(0), obs, cube, n_samples=n).factor
        t_centroid = median_time(lambda centroid=centroid: centroid.linearize(values), repeats)
        rows.append(row(f"vision centroid linearize, {n} samples", t_centroid * 1e3, "ms",
                        "vision pose (built-in BetweenFactorPose3) linearize", t_between * 1e3, lower_is_better=True))
    return rows


def _silhouette_rays(model, W_T_C, W_T_O) -> np.ndarray:
    """``N_RAYS`` unit rays (camera frame) toward visible surface points of the true pose."""
    surface = VisibleSurface(model, 5 * N_RAYS, 7, "truth")
    q_C = se3.relative_points(W_T_O, W_T_C, surface.points_O[surface.mask(camera_in_object(W_T_C, W_T_O))])
    return (q_C / np.linalg.norm(q_C, axis=1, keepdims=True))[:N_RAYS]


def _per_ray_loop(kernel: SilhouetteResidual, values: gtsam.Values):
    """The factor's residual and Jacobians with one Python iteration per ray and per sample (the baseline)."""
    W_T_C, W_T_O = values.atPose3(C(0)), values.atPose3(X(0))
    visible = np.flatnonzero(kernel.surface.mask(camera_in_object(W_T_C, W_T_O)))
    hits = kernel.hits(W_T_O.between(W_T_C))
    q_C, J_X, J_C = se3.relative_points(W_T_O, W_T_C, kernel.surface.points_O[visible], jacobian=True)
    u_C = q_C / np.linalg.norm(q_C, axis=1, keepdims=True)
    w_ray, w_point = 1.0 / np.sqrt(2.0 * kernel.n_rays), 1.0 / np.sqrt(2.0 * visible.size)
    r = np.zeros(kernel.dim)
    H = [np.zeros((kernel.dim, 6)), np.zeros((kernel.dim, 6))]
    for j in range(kernel.n_rays):
        if hits[j]:
            continue
        i = int(np.argmin(np.linalg.norm(u_C - kernel.d_C[j], axis=1)))
        r[2 * j:2 * j + 2] = w_ray * kernel.B[j] @ q_C[i]
        H[0][2 * j:2 * j + 2], H[1][2 * j:2 * j + 2] = w_ray * kernel.B[j] @ J_C[i], w_ray * kernel.B[j] @ J_X[i]
    for k, i in enumerate(visible):
        gaps = np.linalg.norm(kernel.d_C - u_C[k], axis=1)
        j = int(np.argmin(gaps))
        if gaps[j] > kernel.inside:
            row = 2 * (kernel.n_rays + i)
            r[row:row + 2] = w_point * kernel.B[j] @ q_C[k]
            H[0][row:row + 2], H[1][row:row + 2] = w_point * kernel.B[j] @ J_C[k], w_point * kernel.B[j] @ J_X[k]
    return r, H
