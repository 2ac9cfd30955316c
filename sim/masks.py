"""Binarisation noise for simulated silhouettes.

:func:`corrupt_mask` imitates real binarisation as §IV of the in-hand
RGB+GelSight paper does for its training images: extra background removal
(erosion), less background removal (dilation), jagged boundaries (random flips
in the band around the edge) and mosaic processing (block pixelation at the
original size).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from manipgraph.errors import MeasurementError
from manipgraph.records import SilhouetteMask

_FOUR_CONNECTED = ndimage.generate_binary_structure(2, 1)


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
