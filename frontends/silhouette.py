"""Silhouettes: mask → camera rays (SilRef eq. 1).

* :func:`mask_to_rays` turns a :class:`SilhouetteMask` into the unit rays
  ``d_C`` of SilRef eq. (1), one per selected pixel centre (OpenCV pinhole
  convention, see :mod:`manipgraph.frontends.camera`):
  ``pixels="all"`` (default) keeps every object pixel — SilRef's ray set, which
  its two-way ray–point loss needs so that every visible model point has a ray
  near it; ``pixels="boundary"`` keeps only object pixels with a 4-neighbour
  in the background (the image border does not count as background, because
  a silhouette cut by the border does not end there).
Rendering and corrupting masks is simulation: :mod:`manipgraph.sim.camera`,
:mod:`manipgraph.sim.masks`.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from scipy import ndimage

from manipgraph.errors import MeasurementError
from manipgraph.frontends.camera import pixels_to_rays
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


