"""Tactile patch factor: a dense GelSight contact patch lies on the object surface, point by point.

Variables: gripper pose ``W_T_G`` (key G), object pose ``W_T_O`` (key X), and
optionally an uncertain mount ``G_T_S`` (key S).  Measurement:
:class:`manipgraph.records.TactilePatch`, the points ``p_S`` of a tactile depth
image in the sensor frame (the in-hand RGB+GelSight paper and the Tiago
GelSight thesis both turn the GelSight depth image into such a point cloud;
the thesis registers it to the model with ICP, here every point is one
point-to-surface row of one factor, ``d(p_O,i)`` with σ = ``patch.sigma``).

Per-point robustness (IRLS inside the factor).  GTSAM's robust noise models
weigh a whole factor by one scalar; a GelSight patch that straddles an edge of
the object (the failure the Tiago GelSight thesis reports near the rim of the
can) needs a weight per point.  With ``point_kernel`` set, each evaluation
computes ``w_i = ψ(u_i)/u_i`` from the point's own whitened residual
``u_i = d_i/σ`` (Huber: ``min(1, k/|u|)``; Cauchy: ``1/(1 + (u/k)²)``) and returns
``√w_i·d_i`` with Jacobian rows ``√w_i·∂d_i/∂ξ``: the weights are **held
constant in the Jacobian**, as iteratively reweighted least squares does, so
each Gauss–Newton step solves the weighted problem at the current weights.  The
factor's error ``½Σ w_i u_i²`` is then a bounded-influence cost that grows
monotonically with each |u_i| (Huber: ``½k|u|`` beyond k; Cauchy: bounded by
``½k²``).  Because the weights move with the state, a numerical derivative of
this error is not the IRLS Jacobian: check Jacobians with ``point_kernel=None``,
or compare against the unweighted rows scaled by ``√w``.
"""

from __future__ import annotations

from typing import Literal

import gtsam
import numpy as np

from manipgraph import kernels
from manipgraph.chain import SensorChain, SensorPoints
from manipgraph.errors import FactorError
from manipgraph.factors.base import (
    Factor,
    RobustKind,
    check_model,
    check_positive,
    check_record,
    custom_factor,
    noise_model,
)
from manipgraph.records import TactilePatch

TACTILE_PATCH = "tactile_patch"
PointKernel = Literal["huber", "cauchy"]
MIN_SPREAD_M = 1e-6  # a patch whose points all lie within this radius is one point: use tactile_contact


def point_weights(u: np.ndarray, kernel: PointKernel, k: float) -> np.ndarray:
    """IRLS weights ``ψ(u)/u`` of whitened residuals ``u`` for the Huber or Cauchy kernel with threshold ``k``."""
    a = np.abs(u)
    if kernel == "huber":
        return np.minimum(1.0, k / np.maximum(a, 1e-300))
    return 1.0 / (1.0 + (a / k) ** 2)


def tactile_patch(G_key: int, X_key: int, patch: TactilePatch, model, *, mount: gtsam.Pose3 | int,
                  point_kernel: PointKernel | None = "huber", point_k: float = 1.345,
                  robust: RobustKind | None = None, robust_k: float = 1.345) -> Factor:
    """All points of one tactile patch on the object surface, as one factor of ``len(patch.p_S)`` rows.

    ``point_kernel`` ('huber', 'cauchy' or None for plain least squares) and
    ``point_k`` (whitened units) set the per-point IRLS weights; ``robust``
    additionally wraps the whole factor in a GTSAM kernel.
    """
    check_record(patch, TactilePatch, TACTILE_PATCH, "patch")
    chain = SensorChain(TACTILE_PATCH, G_key, X_key, mount)
    check_model(model, TACTILE_PATCH)
    if point_kernel not in (None, "huber", "cauchy"):
        raise FactorError(f"{TACTILE_PATCH}: point_kernel must be 'huber', 'cauchy' or None, got {point_kernel!r}")
    k = check_positive(point_k, "point_k", TACTILE_PATCH)
    spread = float(np.max(np.linalg.norm(patch.p_S - patch.p_S.mean(axis=0), axis=1)))
    if spread < MIN_SPREAD_M:
        raise FactorError(f"{TACTILE_PATCH}: all {len(patch.p_S)} points of patch.p_S coincide "
                          f"(spread {spread:.3g} m); "
                          "a patch needs extent — use tactile_contact for a single contact point")
    points = SensorPoints(patch.p_S)
    sigma = patch.sigma
    noise = noise_model(sigmas=[sigma], dim=len(patch.p_S), robust=robust, robust_k=robust_k,
                        field=f"{TACTILE_PATCH} noise")

    def evaluate(values: gtsam.Values, want_H: bool):
        frames = chain.frames(values)
        p_O = points.in_object(frames)
        d, grad = model.sdf_and_gradient_unchecked(p_O)
        s = None
        if point_kernel is not None:
            s = np.empty(len(d))
            kernels.irls_reweight(d, sigma, point_kernel == "cauchy", k, s)
        return d, (points.rows(frames, grad, s) if want_H else None)

    return custom_factor(chain.keys, chain.dims, noise, evaluate, TACTILE_PATCH, reweights=point_kernel is not None)
