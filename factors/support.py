"""Supporting-surface factor: a standing object rests on a plane — its lowest point on or just above it.

Variable: the object pose ``W_T_O`` (key X).  Measurement:
:class:`manipgraph.records.Plane` ``{p_W : n_W·p_W = offset}``, ``n_W`` pointing
into free space.  SilRef eq. 4: project every model point on the normal,
``h_i = n_W·(W_T_O p_i) − offset``; the *critical point* is the lowest,
``h = min_i h_i``; penalise it with a Huber loss, by a factor β less when the
object hovers (``h > 0``) than when it penetrates (``h < 0``).  The Tiago
GelSight thesis stacks cans on a table and on each other, where the same
prior applies.

Model points: the vertices of the convex hull of ``model.mesh`` — the minimum
of a linear function over the object is attained there (exact for polytopes;
within the tessellation's chord error for round shapes).

Residual (1 row): with ``u = h/σ`` and the asymmetric Huber loss
``ρ(u) = Huber_k(u)·(1 if u < 0 else 1/β)``, the factor returns
``σ·sign(u)·√(2ρ(u))`` so that GTSAM's error ``½‖r/σ‖²`` is exactly ``ρ(u)``.
The asymmetric kernel is this factor's robust loss, so it takes no further
``robust`` option.  Its Jacobian is analytic, ``ρ-chain × n_Wᵀ ∂(W_T_O p*)/∂ξ``
at the critical vertex ``p*``; the min is not differentiable where two vertices
tie (a box resting flat on a face), where it uses one of them — a valid
subgradient.  SilRef does not state β; ``beta=10`` is this library's default.
"""

from __future__ import annotations

import gtsam
import numpy as np

from manipgraph import se3
from manipgraph.errors import FactorError, ModelError
from manipgraph.factors.base import Factor, check_key, check_positive, check_record, custom_factor, noise_model
from manipgraph.records import Plane

SUPPORTING_SURFACE = "supporting_surface"


def asymmetric_huber(u: float, k: float, beta: float) -> tuple[float, float]:
    """``(r̃, dr̃/du)`` with ``½r̃² = Huber_k(u)`` for ``u < 0`` and ``Huber_k(u)/β`` for ``u ≥ 0``."""
    s = 1.0 if u < 0.0 else 1.0 / np.sqrt(beta)
    a = abs(u)
    if a <= k:
        return s * u, s
    q = np.sqrt(2.0 * k * a - k * k)
    return s * np.sign(u) * q, s * k / q


def supporting_surface(X_key: int, plane: Plane, model, *, sigma: float, beta: float = 10.0,
                       huber_k: float = 1.345) -> Factor:
    """The object pose ``X_key`` rests on ``plane``: SilRef eq. 4 with scale ``sigma`` (metres).

    ``beta`` ≥ 1: hovering costs β times less than penetrating by the same
    height; ``huber_k`` is the Huber threshold in units of ``sigma``.
    """
    check_record(plane, Plane, SUPPORTING_SURFACE, "plane")
    key = check_key(X_key, "X_key", SUPPORTING_SURFACE)
    sigma = check_positive(sigma, "sigma", SUPPORTING_SURFACE)
    k = check_positive(huber_k, "huber_k", SUPPORTING_SURFACE)
    beta = check_positive(beta, "beta", SUPPORTING_SURFACE)
    if beta < 1.0:
        raise FactorError(f"{SUPPORTING_SURFACE}: beta must be ≥ 1 (hovering is penalised β times less than "
                          f"penetration), got {beta}")
    mesh = getattr(model, "mesh", None)
    if mesh is None or not hasattr(mesh, "convex_hull"):
        raise ModelError(f"{SUPPORTING_SURFACE}: model must be a manipgraph ObjectModel with a trimesh .mesh, "
                          f"got {type(model).__name__}; use manipgraph.objects.get(name)")
    p_O = np.ascontiguousarray(mesh.convex_hull.vertices, dtype=float)
    n_W, offset = plane.n_W, plane.offset
    noise = noise_model(sigmas=[sigma], dim=1, field=f"{SUPPORTING_SURFACE} noise")

    def evaluate(values: gtsam.Values, want_H: bool):
        W_T_O = values.atPose3(key)
        h = se3.transform_points(W_T_O, p_O) @ n_W - offset
        i = int(np.argmin(h))
        r, dr_du = asymmetric_huber(h[i] / sigma, k, beta)
        if not want_H:
            return np.array([sigma * r]), None
        _, J = se3.transform_points(W_T_O, p_O[i:i + 1], jacobian=True)
        return np.array([sigma * r]), [(dr_du * (n_W @ J[0]))[None, :]]

    return custom_factor([key], [se3.POSE_DIM], noise, evaluate, SUPPORTING_SURFACE)
