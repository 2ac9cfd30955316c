"""Silhouettes: mask → camera rays (SilRef), the forward model, and binarisation noise.

* :func:`mask_to_rays` turns a :class:`SilhouetteMask` into the unit rays
  ``d_C`` of SilRef eq. (1), one per selected pixel centre (OpenCV pinhole
  convention, see :mod:`manipgraph.frontends.sensor_models`):
  ``pixels="all"`` (default) keeps every object pixel — SilRef's ray set, which
  its two-way ray–point loss needs so that every visible model point has a ray
  near it; ``pixels="boundary"`` keeps only object pixels with a 4-neighbour
  in the background (the image border does not count as background, because
  a silhouette cut by the border does not end there).
* :func:`render_silhouette` is the forward model: the mask of a model at
  ``C_T_O`` seen through ``K``, by casting one ray per pixel centre.
* :func:`corrupt_mask` imitates real binarisation as §IV of the in-hand
  RGB+GelSight paper does for its training images: extra background removal
  (erosion), less background removal (dilation), jagged boundaries (random
  flips in the band around the edge) and mosaic processing (block
  pixelation at the original size).
"""

from __future__ import annotations

from typing import Literal

import gtsam
import numpy as np
from scipy import ndimage

from manipgraph.errors import MeasurementError
from manipgraph.frontends.sensor_models import Raycaster, pixel_rays, pixels_to_rays
from manipgraph.records import SilhouetteMask, SilhouetteRays

_FOUR_CONNECTED = ndimage.generate_binary_structure(2, 1)


def mask_to_rays(mask: SilhouetteMask, sigma: float, *, pixels: Literal["all", "boundary"] = "all",
                 stride: int = 1) -> SilhouetteRays:
    """Unit rays ``d_C`` through the selected mask pixels; ``sigma`` is the ray–point distance σ (metres).

    ``stride`` keeps every ``stride``-th row and column of the selection (a
    deterministic thinning for large masks).
    """
    if pixels not in ("all", "boundary"):
        raise MeasurementError(f"pixels must be 'all' or 'boundary', got {pixels!r}")
    if not isinstance(stride, (int, np.integer)) or stride < 1:
        raise MeasurementError(f"stride must be an int ≥ 1, got {stride!r}")
    selected = mask.mask if pixels == "all" else boundary(mask.mask)
    keep = np.zeros_like(selected)
    keep[::stride, ::stride] = selected[::stride, ::stride]
    v, u = np.nonzero(keep)
    if v.size == 0:
        raise MeasurementError(f"mask: no {pixels} pixel survives stride {stride}; use a smaller stride")
    d_C = pixels_to_rays(mask.K, np.stack([u, v], axis=1).astype(float))
    return SilhouetteRays(d_C=d_C, sigma=sigma, stamp=mask.stamp)


def boundary(mask: np.ndarray) -> np.ndarray:
    """Object pixels with at least one 4-neighbour in the background (image border excluded)."""
    m = np.asarray(mask, dtype=bool)
    return m & ~ndimage.binary_erosion(m, structure=_FOUR_CONNECTED, border_value=1)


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


def corrupt_mask(mask: SilhouetteMask, rng: np.random.Generator, *, grow_px: int = 0, jagged: float = 0.0,
                 mosaic: int = 1) -> SilhouetteMask:
    """Binarisation noise of the in-hand RGB+GelSight paper §IV, applied in this order:

    * ``grow_px`` > 0 dilates by that many pixels (less background removal),
      < 0 erodes (extra background removal);
    * ``jagged`` ∈ [0, 1] flips each pixel of the band of half-width
      ``max(|grow_px|, 1)`` around the new edge with that probability;
    * ``mosaic`` = k > 1 pixelates in k×k blocks (block majority, original size).
    """
    if not isinstance(grow_px, (int, np.integer)):
        raise MeasurementError(f"grow_px must be an int (pixels), got {grow_px!r}")
    if not (0.0 <= jagged <= 1.0):
        raise MeasurementError(f"jagged must be a flip probability in [0, 1], got {jagged!r}")
    if not isinstance(mosaic, (int, np.integer)) or mosaic < 1:
        raise MeasurementError(f"mosaic must be an int block size ≥ 1, got {mosaic!r}")
    m = mask.mask.copy()
    if grow_px > 0:
        m = ndimage.binary_dilation(m, structure=_FOUR_CONNECTED, iterations=int(grow_px))
    elif grow_px < 0:
        m = ndimage.binary_erosion(m, structure=_FOUR_CONNECTED, iterations=int(-grow_px), border_value=1)
    if jagged > 0.0:
        width = max(abs(int(grow_px)), 1)
        band = (ndimage.binary_dilation(m, structure=_FOUR_CONNECTED, iterations=width)
                & ~ndimage.binary_erosion(m, structure=_FOUR_CONNECTED, iterations=width, border_value=1))
        m ^= band & (rng.random(m.shape) < jagged)
    if mosaic > 1:
        H, W = m.shape
        Hp, Wp = -(-H // mosaic) * mosaic, -(-W // mosaic) * mosaic
        padded = np.zeros((Hp, Wp), dtype=float)
        padded[:H, :W] = m
        blocks = padded.reshape(Hp // mosaic, mosaic, Wp // mosaic, mosaic).mean(axis=(1, 3)) >= 0.5
        m = np.repeat(np.repeat(blocks, mosaic, axis=0), mosaic, axis=1)[:H, :W]
    if not m.any():
        raise MeasurementError(f"corrupt_mask: the noise removed every object pixel (grow_px={grow_px}); "
                               "use a smaller erosion for this small silhouette")
    return SilhouetteMask(mask=m, K=mask.K, stamp=mask.stamp)
