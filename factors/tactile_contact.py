"""Tactile contact factor: contact points (and normals) measured by a sensor on the gripper lie on the object.

Variables: gripper pose ``W_T_G`` (key G), object pose ``W_T_O`` (key X) and,
for an uncertain sensor mount, ``G_T_S`` (key S); otherwise the mount is a
fixed :class:`gtsam.Pose3`.  Measurement: :class:`manipgraph.records.ContactPoints`,
points ``p_S`` and optional outward surface normals ``n_S`` in the sensor frame.

Residual, per contact i, with ``p_O = W_T_O⁻¹ W_T_G G_T_S p_S``:

* ``d(p_O,i)`` — the signed distance to the model surface (σ = ``contacts.sigma``):
  SilRef eq. 2, in which contact points are pulled onto the model surface,
  written with the SDF instead of a nearest-model-point search;
* with normals, ``n_O,i − ∇d/|∇d|`` (3 rows, σ = ``sigma_normal``): the measured
  normal, rotated into O, against the model's outward normal at the point.  For
  small errors its norm is the angle between them (2 effective degrees of
  freedom; the component along the normal is second order).

Where a contact rests within a few σ of an edge of the model (the surface turning under it: outside, where the
distance field rounds the edge, or inside, where the nearest face switches), its rows constrain sliding along
the face through the edge alone — a one-sided limit that a Gaussian linearisation reports as a two-sided
measurement.  The factor's ``diagnose`` (:class:`~manipgraph.factor.Factor`) says so in the estimators'
reports at the estimate, with the remedy (:func:`near_edge`).

Coplanar contacts (a parallel grasp) need no special treatment here.  SilRef
(eq. 3) projects coplanar contacts onto their plane and down-weights the
out-of-plane distance because its L2 loss drifts along unconstrained axes; in a
factor graph the Jacobian rows span exactly the directions the contacts
observe, the others stay at their prior (see ``tests/factors/test_observability.py``).
The Tiago GelSight thesis fuses such contacts with the vision pose of the same
object; here they meet in one graph.

Jacobians are analytic: the distance rows come from :class:`~manipgraph.chain.SensorPoints`;
the normal rows chain the rotation of ``n_S`` (:func:`manipgraph.se3.rotate_vectors`) and
``∂(∇d/|∇d|)/∂p_O = (I − n̂n̂ᵀ) ∇²d / |∇d|`` times the point Jacobians of
:func:`manipgraph.se3.transform_points`, all through ``O_T_S`` and the adjoints of
:class:`~manipgraph.chain.Frames`.
The model exposes no Hessian, so ``∇²d`` is the central difference of the
model's own gradient (analytic for primitives; step ``HESSIAN_STEP``), one
batched query of 6N points.
"""

from __future__ import annotations

import gtsam
import numpy as np

from manipgraph import se3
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
from manipgraph.records import ContactPoints

TACTILE_CONTACT = "tactile_contact"
# A contact without a normal within this many of its σ of an edge (the surface turning by more than EDGE_ANGLE)
# rests on it: its distance row's sideways gradient is the edge's, not the face's (Factor.diagnose).
EDGE_SIGMAS = 3.0
EDGE_ANGLE = np.radians(30.0)
HESSIAN_STEP = 1e-7  # metres: resolves the rounded SDF near box edges (curvature 1/distance), well above round-off


def tactile_contact(G_key: int, X_key: int, contacts: ContactPoints, model, *, mount: gtsam.Pose3 | int,
                    sigma_normal: float | None = None, robust: RobustKind | None = None,
                    robust_k: float = 1.345) -> Factor:
    """Contact points on the object surface, observed by a sensor mounted at ``mount`` on the gripper.

    ``mount`` is ``G_T_S`` (a fixed :class:`gtsam.Pose3`) or the key of a Pose3
    variable.  ``sigma_normal`` (radians, roughly) is required exactly when
    ``contacts.n_S`` is given.  ``robust`` wraps the whole factor in a GTSAM
    kernel (one weight for all contacts of this measurement).
    """
    check_record(contacts, ContactPoints, TACTILE_CONTACT, "contacts")
    chain = SensorChain(TACTILE_CONTACT, G_key, X_key, mount)
    check_model(model, TACTILE_CONTACT)
    points = SensorPoints(contacts.p_S)
    n = contacts.p_S.shape[0]
    if contacts.n_S is None:
        if sigma_normal is not None:
            raise FactorError(f"{TACTILE_CONTACT}: sigma_normal given but contacts.n_S is None; "
                              "measure normals or drop sigma_normal")
        sigmas = np.full(n, contacts.sigma)
    else:
        if sigma_normal is None:
            raise FactorError(f"{TACTILE_CONTACT}: contacts.n_S is set, so give sigma_normal "
                              "(the normal noise, radians)")
        sigma_n = check_positive(sigma_normal, "sigma_normal", TACTILE_CONTACT)
        sigmas = np.concatenate([np.full(n, contacts.sigma), np.full(3 * n, sigma_n)])
    noise = noise_model(sigmas=sigmas, robust=robust, robust_k=robust_k, field=f"{TACTILE_CONTACT} noise")
    n_S = contacts.n_S

    def evaluate(values: gtsam.Values, want_H: bool):
        frames = chain.frames(values)
        p_O = points.in_object(frames)
        d, grad = model.sdf_and_gradient_unchecked(p_O)
        if n_S is None:
            return d, (points.rows(frames, grad) if want_H else None)
        norm = np.maximum(np.linalg.norm(grad, axis=1), 1e-12)
        nhat = grad / norm[:, None]
        n_O, dn_O = se3.rotate_vectors(frames.O_T_S, n_S, jacobian=True)
        r = np.concatenate([d, (n_O - nhat).ravel()])
        if not want_H:
            return r, None
        # ∂n̂/∂p_O (N, 3, 3) chained with ∂p_O/∂ξ (N, 3, 6), both w.r.t. a right perturbation of O_T_S.
        dnhat = (np.eye(3) - nhat[:, :, None] * nhat[:, None, :]) @ _gradient_jacobian(model, p_O) / norm[:, None, None]
        _, dp_O = se3.transform_points(frames.O_T_S, contacts.p_S, jacobian=True)
        J_normals = frames.to_keys((dn_O - dnhat @ dp_O).reshape(3 * n, se3.POSE_DIM))
        return r, [np.vstack([J_d, J_n]) for J_d, J_n in zip(points.rows(frames, grad), J_normals)]

    factor = custom_factor(chain.keys, chain.dims, noise, evaluate, TACTILE_CONTACT)
    remedy = ("start where the contacts sit on the face (e.g. from the planned grasp)" if n_S is not None else
              "give their normals (ContactPoints n_S with sigma_normal) or start where the contacts sit on the face "
              "(e.g. from the planned grasp)")

    def diagnose(values: gtsam.Values) -> str | None:
        at_edge = int(np.count_nonzero(near_edge(model, points.in_object(chain.frames(values)),
                                                 EDGE_SIGMAS * contacts.sigma)))
        if not at_edge:
            return None
        names = [gtsam.DefaultKeyFormatter(k) for k in chain.keys]
        return (f"{TACTILE_CONTACT} on {names}: {at_edge} of its {n} contacts lie within {EDGE_SIGMAS:g} σ of an "
                "edge of the model, where the surface turns: they constrain sliding along the face only through "
                f"that edge, so the covariance overstates what they observe; {remedy}")

    return Factor(TACTILE_CONTACT, factor.factor, diagnose=diagnose)


def near_edge(model, p_O: np.ndarray, radius: float) -> np.ndarray:
    """Whether the surface turns within ``radius`` of each point (N,): the direction of the distance field's
    gradient at the point and at any of the six points ``radius`` away along the axes differ by more than
    ``EDGE_ANGLE`` — an edge or corner nearby, outside (where the field rounds it) or inside (where the nearest
    face switches); never on a face or a surface whose radius of curvature is well above ``radius``."""
    n = p_O.shape[0]
    probes = (p_O[:, None, :] + radius * np.concatenate([np.eye(3), -np.eye(3)])[None]).reshape(6 * n, 3)
    grads = model.sdf_and_gradient(np.concatenate([p_O, probes]))[1]
    unit = grads / np.maximum(np.linalg.norm(grads, axis=1), 1e-12)[:, None]
    cos = np.einsum("nj,nkj->nk", unit[:n], unit[n:].reshape(n, 6, 3))
    return np.min(cos, axis=1) < np.cos(EDGE_ANGLE)


def _gradient_jacobian(model, p_O: np.ndarray) -> np.ndarray:
    """``∇²d`` (N, 3, 3) as the central difference of the model's analytic gradient (one query of 6N points)."""
    n = p_O.shape[0]
    offsets = HESSIAN_STEP * np.concatenate([np.eye(3), -np.eye(3)])
    probes = (p_O[:, None, :] + offsets[None]).reshape(6 * n, 3)
    g = model.sdf_and_gradient(probes)[1].reshape(n, 6, 3)
    return np.transpose((g[:, :3] - g[:, 3:]) / (2 * HESSIAN_STEP), (0, 2, 1))
