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
from typing import NamedTuple

import gtsam
import numpy as np
import open3d as o3d
from scipy import ndimage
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
               scale: float | None = None, occluders: Sequence[OrientedBox] = (), faults: int = 0,
               fault_radius: float = 1.0, fault_margin_px: float = 0.0, fault_prior: float = 0.5,
               boundary_px: int = 0) -> Factor:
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

    ``faults`` > 0 and ``boundary_px`` > 0 (need ``image``) make the view's
    likelihood a max-mixture of "mask right" and the ways segmenters fail, so
    that a failed view stops pulling: charging the truth for every point of a
    lost part lets a pose whose silhouette happens to fall on the part kept
    win over it.  Two fault kinds, found at every evaluation:

    * a boundary grown or eroded as a whole (too little or too much
      background removed): one offset ``g`` per view, |g| ≤ ``boundary_px``
      pixels, excusing the missed rays within ``g`` pixels of the object's
      silhouette when grown and the unexplained points within ``−g`` pixels
      of the mask when eroded;
    * up to ``faults`` lost discs (the in-hand RGB+GelSight paper's black
      backgrounds, refraction, reflections: a compact part taken for
      background), found greedily, each centred on a visible sample's pixel,
      of radius ``fault_radius`` × the visible silhouette's larger
      half-extent (pixels, at the current pose) plus ``fault_margin_px`` (the
      boundary noise's reach), whose core (the radius less twice the margin)
      holds no mask pixel — a lost part holds no mask, so a disc cannot
      excuse an end of the object that overhangs an intact mask; a disc
      excuses the unexplained points inside it when their whitened cost
      exceeds ``ln((1 − p)/p)``, ``p`` = ``fault_prior`` the probability that
      a view lost a part.

    Of the offsets (each with its discs) the cheapest is the mixture's
    component.  Discs excuse points only: a mask pixel farther than the offset
    from the object is still a conflict.  The choices are held constant in the
    Jacobian, as the correspondences are; excused pairs are zero rows, so a
    view whose every pair is excused adds no information (a start prior then
    keeps the covariance finite).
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
    if not (isinstance(faults, (int, np.integer)) and faults >= 0):
        raise FactorError(f"{SILHOUETTE}: faults must be an int ≥ 0 (lost discs per view), got {faults!r}")
    if not (isinstance(boundary_px, (int, np.integer)) and boundary_px >= 0):
        raise FactorError(f"{SILHOUETTE}: boundary_px must be an int ≥ 0 (pixels), got {boundary_px!r}")
    if (faults or boundary_px) and image is None:
        raise FactorError(f"{SILHOUETTE}: faults > 0 or boundary_px > 0 needs image=(K, (H, W)): mask faults are "
                          "sized in pixels")
    if not (isinstance(fault_radius, (int, float)) and np.isfinite(fault_radius) and fault_radius > 0.0):
        raise FactorError(f"{SILHOUETTE}: fault_radius must be a positive fraction of the silhouette's half-extent, "
                          f"got {fault_radius!r}")
    if not (isinstance(fault_margin_px, (int, float)) and np.isfinite(fault_margin_px) and fault_margin_px >= 0.0):
        raise FactorError(f"{SILHOUETTE}: fault_margin_px must be a number of pixels ≥ 0, got {fault_margin_px!r}")
    if not (isinstance(fault_prior, (int, float)) and 0.0 < fault_prior < 1.0):
        raise FactorError(f"{SILHOUETTE}: fault_prior must be a probability in (0, 1), got {fault_prior!r}")
    boxes = []
    for i, box in enumerate(occluders):
        if not isinstance(box, OrientedBox):
            raise FactorError(f"{SILHOUETTE}: occluders[{i}] must be a manipgraph.geometry.OrientedBox, "
                              f"got {type(box).__name__}")
        boxes.append(box.checked(f"{SILHOUETTE}: occluders[{i}]", FactorError))
    surface = VisibleSurface(model, n_samples, seed, SILHOUETTE)
    kernel = SilhouetteResidual(rays.d_C, surface, keys, image, point_weight=float(point_weight),
                                scale=None if scale is None else float(scale), occluders=tuple(boxes),
                                faults=None if not (faults or boundary_px) else MaskFaults(
                                    int(faults), float(fault_radius), float(fault_margin_px),
                                    float(np.log((1.0 - fault_prior) / fault_prior)), int(boundary_px), rays.sigma))
    noise = noise_model(sigmas=[rays.sigma], dim=kernel.dim, robust=robust, robust_k=robust_k,
                        field=f"{SILHOUETTE}: rays.sigma")
    return custom_factor(keys, [se3.POSE_DIM, se3.POSE_DIM], noise, kernel.evaluate, SILHOUETTE)


#: At most this many visible samples are tried as a lost disc's centre per evaluation (evenly thinned).
FAULT_CENTRES = 256


class MaskFaults(NamedTuple):
    """The fault components of :func:`silhouette`'s per-view max-mixture: the boundary grown or eroded by
    ``boundary_px`` pixels at most (one offset per view), and ``count`` lost discs at most, of radius ``radius``
    × the silhouette's larger half-extent + ``margin_px``, a disc used when the points it excuses cost more than
    ``threshold`` (gtsam error units, noise ``sigma``)."""

    count: int
    radius: float
    margin_px: float
    threshold: float
    boundary_px: int
    sigma: float

    def discs(self, inside: np.ndarray, cost: np.ndarray) -> np.ndarray:
        """Boolean over the unexplained points (whitened costs ``cost``; 0 for a point excused already): those
        inside the lost discs chosen greedily; ``inside[c, j]``: point j lies in the disc about centre c."""
        out = np.zeros(inside.shape[1], dtype=bool)
        for _ in range(self.count):
            gain = inside @ np.where(out, 0.0, cost)
            best = int(np.argmax(gain))
            if gain[best] <= self.threshold:
                break
            out |= inside[best]
        return out

    def explained(self, ray_gap: np.ndarray, ray_cost: np.ndarray, point_gap: np.ndarray, point_cost: np.ndarray,
                  uv: np.ndarray, uv_gap: np.ndarray, out: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which missed rays and unexplained points the cheapest fault component excuses: over the boundary
        offsets g ∈ [−``boundary_px``, ``boundary_px``] (g > 0 grown: rays within g pixels of the object are
        excused; g < 0 eroded: points within −g pixels of the mask), each with its lost discs, the one of least
        cost left.  A disc is centred on a visible sample's pixel ``uv`` (inside the image) whose distance to
        the mask ``uv_gap`` leaves the disc's core — its radius less twice the margin — free of mask pixels: a
        lost part holds no mask, so a disc cannot excuse an end of the object that overhangs an intact mask.
        ``*_gap``: pixels to the object's silhouette / the mask, ``*_cost``: whitened costs, ``out``: the
        unexplained points' indices into ``uv``."""
        inside = np.zeros((0, len(out)), dtype=bool)
        if self.count and len(out):
            r = self.radius * 0.5 * float(np.max(np.ptp(uv, axis=0))) + self.margin_px
            thin = slice(None, None, max(1, -(-len(uv) // FAULT_CENTRES)))
            centres = uv[thin][uv_gap[thin] >= r - 2.0 * self.margin_px]
            inside = ((centres[:, None, :] - uv[out][None, :, :]) ** 2).sum(axis=2) <= r * r
        best = None
        for g in range(-self.boundary_px, self.boundary_px + 1):
            ray_ok = ray_gap <= g
            point_ok = point_gap <= -g
            if len(inside):
                point_ok |= self.discs(inside, np.where(point_ok, 0.0, point_cost))
            total = ray_cost[~ray_ok].sum() + point_cost[~point_ok].sum()
            if best is None or total < best[0]:
                best = (total, ray_ok, point_ok)
        return best[1], best[2]


class SilhouetteResidual:
    """The vectorised residual and Jacobians of :func:`silhouette` (one call per evaluation)."""

    def __init__(self, d_C: np.ndarray, surface: VisibleSurface, keys,
                 image: tuple[np.ndarray, tuple[int, int]] | None = None, point_weight: float = 1.0,
                 scale: float | None = None, occluders: tuple[OrientedBox, ...] = (),
                 faults: MaskFaults | None = None):
        self.d_C = np.ascontiguousarray(d_C, dtype=float)
        self.faults = faults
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
        if faults is not None:  # pixel distances: of each image pixel to the mask, and each ray's pixel
            K, (H, W) = self.image
            v, u = np.mgrid[0:H, 0:W]
            d = np.stack([u.ravel(), v.ravel(), np.ones(H * W)], axis=1) @ np.linalg.inv(K).T
            self.pixel_rays = d / np.linalg.norm(d, axis=1, keepdims=True)
            uvw = self.d_C @ K.T
            uv = np.rint(uvw[:, :2] / uvw[:, 2:]).astype(int)
            self.ray_px = np.clip(uv[:, 1], 0, H - 1) * W + np.clip(uv[:, 0], 0, W - 1)
            mask = np.zeros(H * W, dtype=bool)
            mask[self.ray_px] = True
            self.mask_distance = ndimage.distance_transform_edt(~mask.reshape(H, W)).ravel()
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

    def hits(self, O_T_C: gtsam.Pose3, d_C: np.ndarray | None = None) -> np.ndarray:
        """Boolean (N,): which rays (the mask's; or the unit directions ``d_C``) meet the object at the relative
        pose ``O_T_C``."""
        d_C = self.d_C if d_C is None else d_C
        rays = np.empty((len(d_C), 6), dtype=np.float32)
        rays[:, :3] = se3.translation(O_T_C)
        rays[:, 3:] = d_C @ se3.rotation(O_T_C).T
        return self.scene.test_occlusions(o3d.core.Tensor(rays)).numpy()

    def in_view(self, q_C: np.ndarray) -> np.ndarray:
        """Boolean (N,): camera-frame points in front of the camera that project inside the image."""
        K, (H, W) = self.image
        z = q_C[:, 2]
        uvw = q_C @ K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = uvw[:, 0] / z, uvw[:, 1] / z
        return (z > 0) & (u >= -0.5) & (u <= W - 0.5) & (v >= -0.5) & (v <= H - 0.5)

    def pixels(self, q_C: np.ndarray) -> np.ndarray:
        """(N, 2) pixel coordinates (u, v) of camera-frame points in front of the camera."""
        uvw = q_C @ self.image[0].T
        return uvw[:, :2] / np.maximum(uvw[:, 2:], 1e-12)

    def pair_cost(self, e: np.ndarray) -> np.ndarray:
        """Each ray–point pair's cost (m²) of its 2-vector offset ``e``: the kernel's, or the square."""
        d2 = np.einsum("nk,nk->n", e, e)
        return d2 if self.scale is None else self.scale ** 2 * d2 / (self.scale ** 2 + d2)

    def evaluate(self, values: gtsam.Values, want_H: bool):
        W_T_C, W_T_O = values.atPose3(self.keys[0]), values.atPose3(self.keys[1])
        visible = np.flatnonzero(self.surface.checked_mask(camera_in_object(W_T_C, W_T_O), self.keys))
        O_T_C = W_T_O.between(W_T_C)
        missed = np.flatnonzero(~self.hits(O_T_C))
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
        if self.faults is not None and (missed.size or outside.size):
            f = self.faults
            e_ray = np.einsum("nkj,nj->nk", self.B[missed], q_C[point_of_ray])
            e_out = np.einsum("nkj,nj->nk", self.B[ray_of_point[outside]], q_C[outside])
            ray_cost = 0.5 * self.pair_cost(e_ray) / (2.0 * self.n_rays * f.sigma ** 2)
            point_cost = 0.5 * self.point_weight ** 2 * self.pair_cost(e_out) / (2.0 * visible.size * f.sigma ** 2)
            H, W = self.image[1]
            uv = np.clip(self.pixels(q_C), -0.5, [W - 0.5, H - 0.5])  # the mask's extent is the image's part
            on_object = self.hits(O_T_C, self.pixel_rays).reshape(H, W)
            ray_gap = (ndimage.distance_transform_edt(~on_object).ravel()[self.ray_px[missed]] if on_object.any()
                       else np.full(missed.size, np.inf))
            at = np.rint(uv).astype(int)
            uv_gap = self.mask_distance[np.clip(at[:, 1], 0, H - 1) * W + np.clip(at[:, 0], 0, W - 1)]
            ray_ok, point_ok = f.explained(ray_gap, ray_cost, uv_gap[outside], point_cost, uv, uv_gap, outside)
            missed, point_of_ray, outside = missed[~ray_ok], point_of_ray[~ray_ok], outside[~point_ok]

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
