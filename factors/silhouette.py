"""Silhouette factor: SilRef's ray–point formulation (SilRef eq. 1) between camera C and object X.

A detection mask becomes unit rays ``r_j`` through the camera centre
(:class:`manipgraph.records.SilhouetteRays`, camera frame), one per mask pixel
— all of them, as ``manipgraph.frontends.silhouette.mask_to_rays`` gives by
default: boundary pixels alone would leave the interior points unexplained.  The model's
surface samples ``p_i`` (object frame) are carried into the camera frame,
``q_i = W_T_C⁻¹ W_T_O p_i``, and only the visible ones ``P*`` (back-face
culling and self-occlusion, :meth:`ObjectModel.visible`) take part.  The
distance of a point from a ray is that from its projection on the ray,
``‖(r·q) r − q‖``.  SilRef eq. 1 sums both directions, each averaged:

    ½ mean_{q ∈ P*} min_r ‖(r·q) r − q‖  +  ½ mean_{r ∈ R} min_{q ∈ P*} ‖(r·q) r − q‖

so every ray is explained by a visible point and every visible point by a
ray.  SilRef's visible points come from rendering, one per pixel, so a ray that
meets the object has a visible point exactly on it.  This factor reproduces
that without a renderer: the rays are cast against the model mesh at the
current poses, a ray that hits is explained (zero residual, zero Jacobian),
and a ray that misses is matched to its nearest visible surface sample.
Likewise a rendered point inside the detected mask lies on its own pixel's
ray; here a visible sample counts as inside — explained — when its direction
is within half a pixel diagonal of its nearest ray (the rays' median
nearest-neighbour angle / √2), and one outside is matched to its nearest ray.
Without these two rules each direction would keep a floor at the truth (the
sample spacing, the pixel footprint) that is one-sided at the silhouette's
edge and biases depth.  Choose ``n_samples`` so that the samples on the
visible side are about as dense as the rays; they stand in for the rendered
contour.

In Gauss–Newton form:

* the distance becomes the 2-vector ``Bᵣᵀ q`` of the point's offset across the
  ray (``Bᵣ`` a fixed orthonormal basis of the plane ⊥ r), smooth at zero
  where the norm is not;
* the averages become the weights ``1/√(2|R|)`` and ``1/√(2|P*|)`` on the rows,
  so the whitened cost is ``(1/σ²)`` times SilRef's loss with squared
  distances, independent of how many pixels or samples there are — ``σ``
  (the record's ``sigma``, metres) is the RMS ray–point distance of the
  silhouette as a whole, not a per-pixel noise.

Correspondences (nearest ray of each visible point outside the mask, nearest
visible point of each missing ray), the hits and the visible set are
recomputed at every evaluation — hence at every linearization — and held
constant in the Jacobian.  "Nearest" is by angle between the ray and the point's direction
(k-d trees on unit vectors), which ranks as the ray–point distance does while
the object's depth extent is small against its distance.

Jacobians.  A row ``bᵀ q`` with ``q = W_T_C⁻¹ W_T_O p_O`` has, for right
perturbations [ω; v], the rows ``[b × q, −b]`` for C and ``[p_O × g, g]`` with
``g = R_COᵀ b`` for X (the contraction of
:func:`manipgraph.se3.relative_points`'s point Jacobians with ``b``), computed
only for the pairs that are not zero.

Occluders.  Parts of the scene between the camera and the object (a
gripper's fingers in front of a palm camera) hide the object from the mask;
a visible sample they hide is not missing from the mask, it is not seen.
``occluders`` — boxes in the camera frame
(:class:`manipgraph.geometry.OrientedBox`, e.g. the fingers at the gripper's
measured opening) — removes from ``P*`` every sample whose ray from the
camera centre enters a box before reaching it, the simulator's occlusion
(:func:`manipgraph.sim.templates.camera_mask`) through the same geometry.
Visibility is piecewise constant in the poses, so the Jacobians are those of
the samples left.

Residual dimension, fixed at construction: ``2·(|R| + n_samples)`` — two rows
per ray, then two rows per model sample.  The rows of a ray that hits the
object and of a sample that is inside the mask or not visible (or hidden by an
occluder) at the current poses are zero with zero Jacobian.
"""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from manipgraph import se3
from manipgraph.errors import FactorError, ModelError
from manipgraph.factors.base import Factor, RobustKind, check_record, custom_factor, distinct_keys, noise_model
from manipgraph.factors.vision import VisibleSurface, camera_in_object
from manipgraph.geometry import OrientedBox
from manipgraph.objects.model import raycasting_scene
from manipgraph.records import SilhouetteRays

SILHOUETTE = "silhouette"
DEFAULT_SAMPLES = 1000


def silhouette(C_key: int, X_key: int, rays: SilhouetteRays, model, *, n_samples: int = DEFAULT_SAMPLES,
               seed: int = 0, robust: RobustKind | None = None, robust_k: float = 1.345,
               image: tuple[np.ndarray, tuple[int, int]] | None = None, point_weight: float = 1.0,
               scale: float | None = None, occluders: Sequence[OrientedBox] = ()) -> Factor:
    """Silhouette rays ``rays.d_C`` against the visible surface of ``model`` (``n_samples`` samples, ``seed``).

    ``point_weight`` ∈ [0, 1] multiplies the rows of SilRef's second half (its cost by the square), the points
    that the mask does not explain.  1 is SilRef's loss.  Below 1 the mask is
    trusted more where it says "object" than where it says "background", as a
    segmentation that loses parts of the object (the in-hand RGB+GelSight
    paper's black backgrounds, refraction and reflection) requires: a point
    outside such a mask may sit in a lost part, while a mask pixel off the
    object is still a conflict.  0 keeps only the rays.

    ``scale`` (metres; None: SilRef's squares) gives each ray–point pair a
    Geman–McClure cost ``c² d²/(c² + d²)`` of its distance ``d`` instead of
    ``d²`` (Geman & McClure 1987; the redescending kernel of robust
    estimation): a visible point a few ``c`` from every ray, or a mask pixel a
    few ``c`` from the object, costs about ``c²`` whatever its distance, so the
    loss counts the area the mask and the object do not share rather than
    squaring how far into a lost part of the mask (too much background
    removed) or into a grown rim (too little removed) it lies, while a pair
    within ``c`` keeps SilRef's quadratic pull.  The residual is the
    square-root form ``e' = c e / √(c² + |e|²)`` of the pair's 2-vector offset
    ``e`` (so ``|e'|²`` is the cost), with its exact Jacobian
    ``c/√(c² + |e|²) · (I − e eᵀ/(c² + |e|²)) ∂e``.

    ``image = (K, (H, W))`` bounds the view: samples that project outside the
    image count as not visible, so an object cut by the image border (a palm
    camera close to a long object) is not pulled into the frame.  Without it
    the whole object is assumed in view (SilRef's setting).
    """
    keys = distinct_keys(SILHOUETTE, C_key=C_key, X_key=X_key)
    check_record(rays, SilhouetteRays, SILHOUETTE, "rays")
    if not (isinstance(point_weight, (int, float)) and 0.0 <= point_weight <= 1.0):
        raise FactorError(f"{SILHOUETTE}: point_weight must be a number in [0, 1], got {point_weight!r}")
    if scale is not None and not (isinstance(scale, (int, float)) and np.isfinite(scale) and scale > 0.0):
        raise FactorError(f"{SILHOUETTE}: scale must be a positive number of metres or None, got {scale!r}")
    if isinstance(occluders, (str, bytes)) or not isinstance(occluders, Sequence):
        raise FactorError(f"{SILHOUETTE}: occluders must be a sequence of manipgraph.geometry.OrientedBox "
                          f"(camera frame), got {type(occluders).__name__}")
    boxes = []
    for i, box in enumerate(occluders):
        if not isinstance(box, OrientedBox):
            raise FactorError(f"{SILHOUETTE}: occluders[{i}] must be a manipgraph.geometry.OrientedBox, "
                              f"got {type(box).__name__}")
        boxes.append(box.checked(f"{SILHOUETTE}: occluders[{i}]", FactorError))
    surface = VisibleSurface(model, n_samples, seed, SILHOUETTE)
    kernel = SilhouetteResidual(rays.d_C, surface, keys, image, point_weight=float(point_weight),
                                scale=None if scale is None else float(scale), occluders=tuple(boxes))
    noise = noise_model(sigmas=[rays.sigma], dim=kernel.dim, robust=robust, robust_k=robust_k,
                        field=f"{SILHOUETTE}: rays.sigma")
    return custom_factor(keys, [se3.POSE_DIM, se3.POSE_DIM], noise, kernel.evaluate, SILHOUETTE)


class SilhouetteResidual:
    """The vectorised residual and Jacobians of :func:`silhouette` (one call per evaluation)."""

    def __init__(self, d_C: np.ndarray, surface: VisibleSurface, keys,
                 image: tuple[np.ndarray, tuple[int, int]] | None = None, point_weight: float = 1.0,
                 scale: float | None = None, occluders: tuple[OrientedBox, ...] = ()):
        self.d_C = np.ascontiguousarray(d_C, dtype=float)
        self.occluders = occluders
        self.point_weight = point_weight
        self.scale = scale
        self.image = None
        if image is not None:
            K, shape = image
            K = np.asarray(K, dtype=float)
            if K.shape != (3, 3) or len(shape) != 2 or min(shape) < 1:
                raise ModelError(f"{surface.family}: image must be (K (3×3), (H, W)), got {K.shape}, {shape}")
            self.image = (K, (int(shape[0]), int(shape[1])))
        self.B = ray_bases(self.d_C)
        self.ray_tree = cKDTree(self.d_C)
        spacing = np.median(self.ray_tree.query(self.d_C, k=2)[0][:, 1]) if len(self.d_C) > 1 else 0.0
        self.inside = spacing / np.sqrt(2.0)
        mesh = getattr(surface.model, "mesh", None)
        if mesh is None or not hasattr(mesh, "faces"):
            raise ModelError(f"{surface.family}: model has no triangle mesh (model.mesh) to cast the rays against")
        self.scene = raycasting_scene(mesh)
        self.surface = surface
        self.keys = keys
        self.n_rays, self.n_points = self.d_C.shape[0], len(surface)
        self.dim = 2 * (self.n_rays + self.n_points)

    def hits(self, O_T_C: gtsam.Pose3) -> np.ndarray:
        """Boolean (|R|,): which rays meet the object at the relative pose ``O_T_C``."""
        rays = np.empty((self.n_rays, 6), dtype=np.float32)
        rays[:, :3] = se3.translation(O_T_C)
        rays[:, 3:] = self.d_C @ se3.rotation(O_T_C).T
        return self.scene.test_occlusions(o3d.core.Tensor(rays)).numpy()

    def in_view(self, q_C: np.ndarray) -> np.ndarray:
        """Boolean (N,): camera-frame points in front of the camera that project inside the image."""
        K, (H, W) = self.image
        z = q_C[:, 2]
        uvw = q_C @ K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = uvw[:, 0] / z, uvw[:, 1] / z
        return (z > 0) & (u >= -0.5) & (u <= W - 0.5) & (v >= -0.5) & (v <= H - 0.5)

    def evaluate(self, values: gtsam.Values, want_H: bool):
        W_T_C, W_T_O = values.atPose3(self.keys[0]), values.atPose3(self.keys[1])
        visible = np.flatnonzero(self.surface.checked_mask(camera_in_object(W_T_C, W_T_O), self.keys))
        missed = np.flatnonzero(~self.hits(W_T_O.between(W_T_C)))
        q_C = se3.relative_points(W_T_O, W_T_C, self.surface.points_O[visible])
        if self.image is not None:
            in_view = self.in_view(q_C)
            if in_view.any():  # an estimate that leaves the view entirely keeps every visible sample
                visible, q_C = visible[in_view], q_C[in_view]
        if self.occluders:
            seen = ~np.any([box.hides(q_C) for box in self.occluders], axis=0)
            if seen.any():  # likewise an estimate wholly behind the occluders
                visible, q_C = visible[seen], q_C[seen]
        p_O = self.surface.points_O[visible]
        u_C = q_C / np.maximum(np.linalg.norm(q_C, axis=1, keepdims=True), 1e-12)
        gap, ray_of_point = self.ray_tree.query(u_C)
        outside = np.flatnonzero(gap > self.inside)
        point_of_ray = cKDTree(u_C).query(self.d_C[missed])[1]

        # One (ray basis, visible point) pair per non-zero 2-row block: the missed rays, then the points outside.
        block = np.concatenate([missed, self.n_rays + visible[outside]])
        point = np.concatenate([point_of_ray, outside])
        weight = np.concatenate([np.full(missed.size, 1.0 / np.sqrt(2.0 * self.n_rays)),
                                 np.full(outside.size, self.point_weight / np.sqrt(2.0 * visible.size))])
        basis = self.B[np.concatenate([missed, ray_of_point[outside]])]
        q = q_C[point]
        B = weight[:, None, None] * basis
        if self.scale is not None and block.size:  # the kernel maps each pair's rows (and Jacobian) by f, M
            e = np.einsum("nkj,nj->nk", basis, q)
            s2 = self.scale ** 2 + np.einsum("nk,nk->n", e, e)
            f = self.scale / np.sqrt(s2)
            r_B = f[:, None, None] * B
        else:
            r_B = B
        r = np.zeros((self.dim // 2, 2))
        r[block] = np.einsum("nkj,nj->nk", r_B, q)
        if not want_H:
            return r.ravel(), None
        if r_B is not B:
            B = f[:, None, None] * (np.eye(2) - e[:, :, None] * e[:, None, :] / s2[:, None, None]) @ B
        H_C, H_X = np.zeros((2, self.dim // 2, 2, se3.POSE_DIM))
        H_C[block, :, :3] = np.cross(B, q[:, None, :])
        H_C[block, :, 3:] = -B
        g = B @ se3.rotation(W_T_C.between(W_T_O))
        H_X[block, :, :3] = np.cross(p_O[point][:, None, :], g)
        H_X[block, :, 3:] = g
        return r.ravel(), [H_C.reshape(-1, se3.POSE_DIM), H_X.reshape(-1, se3.POSE_DIM)]


def ray_bases(d: np.ndarray) -> np.ndarray:
    """(N, 2, 3): rows ``b1, b2`` an orthonormal basis of the plane perpendicular to each unit ray ``d``."""
    helper = np.zeros_like(d)
    helper[np.arange(d.shape[0]), np.argmin(np.abs(d), axis=1)] = 1.0
    b1 = np.cross(d, helper)
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    return np.stack([b1, np.cross(d, b1)], axis=1)
