"""Simulated cameras: depth images and binary silhouettes of a model, by ray casting.

Both use the OpenCV pinhole convention of :mod:`manipgraph.frontends.camera`
(the front-ends read these images back with the same helpers).
"""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from manipgraph.errors import MeasurementError
from manipgraph.frontends.camera import image_shape, pixel_rays
from manipgraph.records import SilhouetteMask
from manipgraph.sim.raycast import Raycaster, add_noise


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


def render_silhouette(raycaster: Raycaster, C_T_O: gtsam.Pose3, K: np.ndarray, shape: tuple[int, int], *,
                      stamp: float = 0.0) -> SilhouetteMask:
    """Binary mask of the model at ``C_T_O`` (a pixel is set when its centre ray hits the mesh)."""
    d_C = pixel_rays(K, shape)
    flat = d_C.reshape(-1, 3)
    _, hit, _ = raycaster.cast(C_T_O, np.zeros_like(flat), flat)
    if not hit.any():
        raise MeasurementError("C_T_O: the object is not in the camera's view (no pixel hits it); "
                               "check the pose frames (C_T_O maps object points into the camera frame)")
    return SilhouetteMask(mask=hit.reshape(d_C.shape[:2]), K=K, stamp=stamp)
