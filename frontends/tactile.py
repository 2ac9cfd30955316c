"""GelSight depth image → contact points in the sensor frame.

Pad frame S (one convention for both directions): origin at the centre of the
undeformed gel surface, +z out of the pad towards the object, +x along image
columns, +y along image rows.  Pixel (row v, column u) of an (H, W) image sits
at ``x = (u − (W−1)/2)·pitch``, ``y = (v − (H−1)/2)·pitch``; an indentation of
``depth`` metres means the object surface is at ``z = −depth``.

* :func:`depth_image_to_patch` — the in-hand RGB+GelSight paper's path from a
  dense depth image to points: every ``stride``-th pixel is kept (the paper's
  "extra sampling process to reduce its density"), non-contact (≤ ``min_depth``)
  and saturated (≥ ``max_depth``, true depth unknown) pixels are dropped, and so
  is every pixel next to one of them (below).

**Censoring.**  A depth image cannot say "−10 µm": where the object barely
touches, the noise decides whether a pixel reads a small indentation or zero
(and at saturation whether it reads ``max_depth``).  A pixel kept *because* it
reads more than zero is kept when its noise is positive: along the rim of a
contact the kept pixels read too deep by up to ~0.8 σ, all in the same sense,
and a patch of thousands of points turns that into a pose error of several of
its own σ (``docs/inhand-monte-carlo.md``, where it made the in-hand covariances
~15 % too small).  So a pixel is kept only when the pixels of the square ring
``k`` pixels around it all read clear of both limits, more than
``min_depth + 3σ`` and less than ``max_depth − 3σ`` (pixels beyond the image
count as clear: the pad's edge cuts the contact whatever the noise), with ``k``
the smallest ring whose noise is correlated below 0.1 with the pixel's
(``k·Δ ≥ ℓ·√(2 ln 10)``, Δ the kept pixels' spacing, ℓ the image's
correlation length; at least 1).  Its own true depth is then, all but surely,
clear of the limits too, its own reading does not decide whether it is kept,
and its residual is unbiased
(``tests/frontends/test_sensor_models.py``); what is lost is the rim where the
indentation is within a few σ of a limit, and ``k`` pixels more.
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


def censoring_ring(spacing: float, correlation_length: float) -> int:
    """The ring ``k`` (pixels of ``spacing``) whose pixels decide whether the centre pixel is kept: the smallest
    ``k ≥ 1`` with noise correlation ``exp(−(kΔ)²/2ℓ²) ≤ 0.1`` (module docstring, censoring)."""
    return max(1, int(np.ceil(correlation_length * np.sqrt(2.0 * np.log(10.0)) / spacing)))


def clear_of_censoring(clear: np.ndarray, k: int) -> np.ndarray:
    """Pixels of an (H, W) mask whose square ring at Chebyshev distance ``k`` is all ``clear`` (pixels that read
    clear of the censoring limits; beyond the image counts as clear)."""
    H, W = clear.shape
    padded = np.pad(clear, k, constant_values=True)
    ring = np.ones_like(clear)
    for dv in range(-k, k + 1):
        for du in range(-k, k + 1):
            if max(abs(dv), abs(du)) == k:
                ring &= padded[k + dv:k + dv + H, k + du:k + du + W]
    return ring


def depth_image_to_patch(image: TactileDepthImage, sigma: float, *, stride: int = 1, min_depth: float = 0.0
                         ) -> TactilePatch:
    """Contact points ``p_S`` of a GelSight depth image as a :class:`TactilePatch`.

    ``sigma`` is the pixel depth noise (metres); the patch's per-point σ is ``sigma · √f`` with ``f``
    the :func:`variance_inflation` of the kept pixels' spacing (``stride · pixel_pitch``) under the
    image's ``correlation_length``.  Only pixels clear of censoring are kept (module docstring).  Raises
    :class:`MeasurementError` when fewer than 3 pixels are kept.
    """
    if not isinstance(stride, (int, np.integer)) or stride < 1:
        raise MeasurementError(f"stride must be an int ≥ 1, got {stride!r}")
    if not (isinstance(sigma, (int, float, np.floating)) and np.isfinite(sigma) and sigma > 0.0):
        raise MeasurementError(f"sigma must be the pixel depth noise, a positive number of metres, got {sigma!r}")
    if not (np.isfinite(min_depth) and 0.0 <= min_depth < image.max_depth):
        raise MeasurementError(f"min_depth must lie in [0, max_depth={image.max_depth}) m, got {min_depth!r}")
    x, y = pad_grid(image.depth.shape, image.pixel_pitch)
    depth = image.depth[::stride, ::stride]
    measured = (depth > min_depth) & (depth < image.max_depth)
    clear = (depth > min_depth + 3.0 * sigma) & (depth < image.max_depth - 3.0 * sigma)
    spacing = stride * image.pixel_pitch
    contact = measured & clear_of_censoring(clear, censoring_ring(spacing, image.correlation_length))
    if contact.sum() < 3:
        raise MeasurementError(f"depth image ({image.sensor}): only {int(contact.sum())} pixel(s) in contact and "
                               f"clear of the contact's rim after stride {stride} (need ≥ 3; {int(measured.sum())} "
                               "read an indentation); the sensor touches nothing or only grazes it — do not build "
                               "a patch")
    p_S = np.stack([x[::stride, ::stride][contact], y[::stride, ::stride][contact], -depth[contact]], axis=1)
    inflation = variance_inflation(spacing, image.correlation_length)
    return TactilePatch(p_S=p_S, sigma=sigma * np.sqrt(inflation), sensor=image.sensor, stamp=image.stamp)


