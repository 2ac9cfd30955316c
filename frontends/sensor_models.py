"""Ray casting against an object model, and the pinhole depth camera built on it.

Every forward sensor model of the front-ends — the GelSight depth image of the
Tiago GelSight thesis (rays from the pad, "the Open3D raytracing function"),
the ToF beams of the pre-touch Rubik's cube thesis, the rendered silhouettes
of SilRef and the simulated depth clouds the feature matcher is tested on —
casts rays against ``model.mesh`` through one :class:`Raycaster`.

Hits are **refined on the model's SDF**: open3d casts against the tessellated
mesh (a 96-section cylinder is off by up to ~15 µm on the can), so each hit is
moved along its ray by Newton steps ``t ← t − d(p)/(∇d·r)``.  For analytic
primitives the hit is then exact to rounding; for a mesh model it lands on the
model's own SDF zero set, so simulated data and the residuals that consume it
agree.  Three steps are taken (a step can cross an edge of a box or a can's
rim, where one step is not enough).  Grazing rays (|cos incidence| < 0.05, the
outermost silhouette pixels) keep the mesh hit.

Pinhole convention (OpenCV): pixel (row v, column u) has its centre at image
coordinates (u, v); ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]``; the camera
looks along +z of frame C.  Depth images hold the z coordinate in metres and
0 where nothing was hit.
"""

from __future__ import annotations

import gtsam
import numpy as np
import open3d as o3d
from numpy.typing import ArrayLike

from manipgraph import se3
from manipgraph.errors import MeasurementError
from manipgraph.objects.model import ObjectModel, as_points, raycasting_scene

# Newton refinement along the ray, applied only where the ray is not grazing the surface.
_NEWTON_STEPS = 3
_MIN_INCIDENCE_COS = 0.05


class Raycaster:
    """Rays against one object model placed at a pose ``X_T_O`` in the caller's frame X.

    Build it once per model and reuse it (building the open3d scene costs a
    few milliseconds for a primitive, more for a large mesh).
    """

    def __init__(self, model: ObjectModel):
        self.model = model
        self._scene = raycasting_scene(model.mesh)

    def cast(self, X_T_O: gtsam.Pose3, origins_X: ArrayLike, directions_X: ArrayLike
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First hit along each ray: ``(t (N,), hit (N,) bool, n_X (N, 3))``.

        ``t`` is the distance along the unit direction (``inf`` where ``hit`` is
        False) and ``n_X`` the outward surface normal at the hit (zeros where
        not hit), both in frame X.
        """
        o_X = as_points(origins_X, "origins_X")
        d_X = as_points(directions_X, "directions_X")
        if d_X.shape != o_X.shape:
            raise MeasurementError(f"directions_X must match origins_X: got {d_X.shape} for {o_X.shape}")
        norms = np.linalg.norm(d_X, axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-6):
            raise MeasurementError(f"directions_X must be unit vectors (row {int(np.argmax(np.abs(norms - 1.0)))} "
                                   f"has norm {norms[np.argmax(np.abs(norms - 1.0))]:.6g}); normalise them first")
        O_T_X = X_T_O.inverse()
        o_O = se3.transform_points(O_T_X, o_X)
        d_O = se3.rotate_vectors(O_T_X, d_X)
        rays = np.hstack([o_O, d_O]).astype(np.float32)
        t = self._scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(float)
        hit = np.isfinite(t)
        n_X = np.zeros_like(o_X)
        if hit.any():
            t_hit, grad = t[hit], None
            for _ in range(_NEWTON_STEPS):
                dist, grad = self.model.sdf_and_gradient(o_O[hit] + t_hit[:, None] * d_O[hit])
                slope = np.einsum("ij,ij->i", grad, d_O[hit])
                steep = np.abs(slope) > _MIN_INCIDENCE_COS
                t_hit = t_hit - np.where(steep, dist / np.where(steep, slope, 1.0), 0.0)
            t[hit] = t_hit
            g_unit = grad / np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-12)
            n_X[hit] = se3.rotate_vectors(X_T_O, g_unit)
        return t, hit, n_X


def pixel_rays(K: ArrayLike, shape: tuple[int, int]) -> np.ndarray:
    """Unit rays ``d_C`` (H, W, 3) through every pixel centre of an image of ``shape`` (H, W)."""
    K_ = _intrinsics(K)
    H, W = image_shape(shape)
    v, u = np.mgrid[0:H, 0:W].astype(float)
    return pixels_to_rays(K_, np.stack([u, v], axis=-1))


def pixels_to_rays(K: ArrayLike, uv: np.ndarray) -> np.ndarray:
    """Unit rays ``d_C`` (..., 3) through image points ``uv`` (..., 2) (column, row)."""
    K_inv = np.linalg.inv(_intrinsics(K))
    homo = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], axis=-1)
    rays = homo @ K_inv.T
    return rays / np.linalg.norm(rays, axis=-1, keepdims=True)


def render_depth(raycaster: Raycaster, C_T_O: gtsam.Pose3, K: ArrayLike, shape: tuple[int, int], *,
                 sigma: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """Depth image (H, W) in metres (z in frame C, 0 = no return) of the model at ``C_T_O``.

    ``sigma`` > 0 adds Gaussian noise (metres) along each pixel's ray; it needs ``rng``.
    """
    d_C = pixel_rays(K, shape).reshape(-1, 3)
    t, hit, _ = raycaster.cast(C_T_O, np.zeros_like(d_C), d_C)
    t = add_noise(t, hit, sigma, rng)
    depth = np.where(hit, t * d_C[:, 2], 0.0)
    return depth.reshape(image_shape(shape))


def depth_to_points(depth: ArrayLike, K: ArrayLike, stride: int = 1) -> np.ndarray:
    """Points ``p_C`` (N, 3) of the valid (> 0) pixels of a depth image (z, metres), every ``stride``-th row/column."""
    D = np.asarray(depth, dtype=float)
    if D.ndim != 2:
        raise MeasurementError(f"depth must be a 2-D image (H, W) in metres, got shape {D.shape}")
    if not np.all(np.isfinite(D)) or np.any(D < 0):
        raise MeasurementError("depth must be finite and ≥ 0 m (0 marks pixels without a return)")
    if not isinstance(stride, (int, np.integer)) or stride < 1:
        raise MeasurementError(f"stride must be an int ≥ 1, got {stride!r}")
    if D.max() > 20.0:
        raise MeasurementError(f"depth: {D.max():.4g} exceeds 20 m — this looks like millimetres; "
                               "convert with manipgraph.units.mm()")
    v, u = np.mgrid[0:D.shape[0]:stride, 0:D.shape[1]:stride]
    z = D[::stride, ::stride]
    valid = z > 0
    d_C = pixels_to_rays(K, np.stack([u[valid], v[valid]], axis=-1).astype(float))
    return d_C * (z[valid] / d_C[:, 2])[:, None]


def add_noise(t: np.ndarray, hit: np.ndarray, sigma: float, rng: np.random.Generator | None) -> np.ndarray:
    """``t`` with N(0, σ²) added where ``hit`` (seeded by ``rng``; σ = 0 returns ``t`` unchanged)."""
    if sigma < 0 or not np.isfinite(sigma):
        raise MeasurementError(f"sigma must be a finite noise level ≥ 0 m, got {sigma!r}")
    if sigma == 0:
        return t
    if rng is None:
        raise MeasurementError("sigma > 0 needs rng=np.random.default_rng(seed) (every simulation is seeded)")
    out = t.copy()
    out[hit] += rng.normal(0.0, sigma, int(hit.sum()))
    return out


def _intrinsics(K: ArrayLike) -> np.ndarray:
    K_ = np.asarray(K, dtype=float)
    if K_.shape != (3, 3) or not np.all(np.isfinite(K_)) or K_[0, 0] <= 0 or K_[1, 1] <= 0 \
            or not np.allclose(K_[2], [0.0, 0.0, 1.0]):
        raise MeasurementError("K: expected pinhole intrinsics [[fx, s, cx], [0, fy, cy], [0, 0, 1]] (pixels) "
                               f"with fx, fy > 0, got {K_.tolist() if K_.size == 9 else K_.shape}")
    return K_


def image_shape(shape: tuple[int, int]) -> tuple[int, int]:
    """Validated image ``(height, width)`` in pixels."""
    if len(shape) != 2 or any(not isinstance(s, (int, np.integer)) or s < 1 for s in shape):
        raise MeasurementError(f"shape must be (height, width) in pixels, two ints ≥ 1, got {shape!r}")
    return int(shape[0]), int(shape[1])
