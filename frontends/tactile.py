"""GelSight depth image → contact points in the sensor frame.

Pad frame S (one convention for both directions): origin at the centre of the
undeformed gel surface, +z out of the pad towards the object, +x along image
columns, +y along image rows.  Pixel (row v, column u) of an (H, W) image sits
at ``x = (u − (W−1)/2)·pitch``, ``y = (v − (H−1)/2)·pitch``; an indentation of
``depth`` metres means the object surface is at ``z = −depth``.

* :func:`depth_image_to_patch` — the in-hand RGB+GelSight paper's path from a
  dense depth image to points: every ``stride``-th pixel is kept (the paper's
  "extra sampling process to reduce its density"), non-contact (≤ ``min_depth``)
  and saturated (≥ ``max_depth``, true depth unknown) pixels are dropped.
The reverse, simulating a depth image from a model, is
:func:`manipgraph.sim.tactile.render_tactile_depth`.
"""

from __future__ import annotations

import numpy as np

from manipgraph.errors import MeasurementError
from manipgraph.frontends.camera import image_shape
from manipgraph.records import TactileDepthImage, TactilePatch


def pad_grid(shape: tuple[int, int], pixel_pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates ``(x, y)`` (each (H, W), metres) of the pad frame S."""
    H, W = image_shape(shape)
    v, u = np.mgrid[0:H, 0:W].astype(float)
    return (u - (W - 1) / 2.0) * pixel_pitch, (v - (H - 1) / 2.0) * pixel_pitch


def variance_inflation(spacing: float, correlation_length: float) -> float:
    """``f ≥ 1``: how many grid points of ``spacing`` (metres) share one independent error when the noise has a
    Gaussian autocorrelation of ``correlation_length`` ℓ (module docstring); 1 for ℓ = 0."""
    if not (np.isfinite(spacing) and spacing > 0.0):
        raise MeasurementError(f"spacing must be a positive length in metres, got {spacing!r}")
    if not (np.isfinite(correlation_length) and correlation_length >= 0.0):
        raise MeasurementError(f"correlation_length must be a length ≥ 0 m, got {correlation_length!r}")
    if correlation_length == 0.0:
        return 1.0
    reach = int(np.ceil(8.0 * correlation_length / spacing))  # the terms beyond 8ℓ are below 1e-14
    k = np.arange(-reach, reach + 1)
    return float(np.sum(np.exp(-0.5 * (k * spacing / correlation_length) ** 2)) ** 2)


def depth_image_to_patch(image: TactileDepthImage, sigma: float, *, stride: int = 1, min_depth: float = 0.0
                         ) -> TactilePatch:
    """Contact points ``p_S`` of a GelSight depth image as a :class:`TactilePatch`.

    ``sigma`` is the pixel depth noise (metres); the patch's per-point σ is ``sigma · √f`` with ``f``
    the :func:`variance_inflation` of the kept pixels' spacing (``stride · pixel_pitch``) under the
    image's ``correlation_length``.  Raises :class:`MeasurementError` when fewer than 3 pixels are in contact.
    """
    if not isinstance(stride, (int, np.integer)) or stride < 1:
        raise MeasurementError(f"stride must be an int ≥ 1, got {stride!r}")
    if not (np.isfinite(min_depth) and 0.0 <= min_depth < image.max_depth):
        raise MeasurementError(f"min_depth must lie in [0, max_depth={image.max_depth}) m, got {min_depth!r}")
    x, y = pad_grid(image.depth.shape, image.pixel_pitch)
    depth = image.depth[::stride, ::stride]
    contact = (depth > min_depth) & (depth < image.max_depth)
    if contact.sum() < 3:
        raise MeasurementError(f"depth image ({image.sensor}): only {int(contact.sum())} pixel(s) in contact after "
                               f"stride {stride} (need ≥ 3); the sensor touches nothing — do not build a patch")
    p_S = np.stack([x[::stride, ::stride][contact], y[::stride, ::stride][contact], -depth[contact]], axis=1)
    inflation = variance_inflation(stride * image.pixel_pitch, image.correlation_length)
    return TactilePatch(p_S=p_S, sigma=sigma * np.sqrt(inflation), sensor=image.sensor, stamp=image.stamp)


