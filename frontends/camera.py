"""Pinhole camera helpers a front-end needs: pixel rays and depth image → points.

Pinhole convention (OpenCV): pixel (row v, column u) has its centre at image
coordinates (u, v); ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]``; the camera
looks along +z of frame C.  Depth images hold the z coordinate in metres and
0 where nothing was hit.  Rendering such images from a model is simulation
(:mod:`manipgraph.sim.camera`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from manipgraph.errors import MeasurementError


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


class DepthPoints(np.ndarray):
    """Points ``p_C`` (N, 3) of a depth image in its camera's frame: each lies on its pixel's ray from the camera
    centre (the origin of C), its noise along that ray — what :class:`~manipgraph.frontends.icp.IcpRegistration`
    reads to use the range residual (``noise="ray"``) without being told.

    A row selection (a crop, a mask, a stride) is still such a cloud; the result of any arithmetic (a transform
    into another frame, a shift) is a plain array, since its points are no longer seen from the origin."""

    def __array_wrap__(self, array, context=None, return_scalar=False):
        out = np.asarray(array).view(np.ndarray)
        return out[()] if return_scalar else out


def depth_to_points(depth: ArrayLike, K: ArrayLike, stride: int = 1) -> DepthPoints:
    """Points ``p_C`` (N, 3) of the valid (> 0) pixels of a depth image (z, metres), every ``stride``-th row/column,
    as :class:`DepthPoints` (an array that knows it was seen along rays from the camera centre)."""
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
    return np.ascontiguousarray(d_C * (z[valid] / d_C[:, 2])[:, None]).view(DepthPoints)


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
