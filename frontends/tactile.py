"""GelSight depth image ↔ contact points in the sensor frame.

Pad frame S (one convention for both directions): origin at the centre of the
undeformed gel surface, +z out of the pad towards the object, +x along image
columns, +y along image rows.  Pixel (row v, column u) of an (H, W) image sits
at ``x = (u − (W−1)/2)·pitch``, ``y = (v − (H−1)/2)·pitch``; an indentation of
``depth`` metres means the object surface is at ``z = −depth``.

* :func:`depth_image_to_patch` — the in-hand RGB+GelSight paper's path from a
  dense depth image to points: every ``stride``-th pixel is kept (the paper's
  "extra sampling process to reduce its density"), non-contact (≤ ``min_depth``)
  and saturated (≥ ``max_depth``, true depth unknown) pixels are dropped.
* :func:`render_tactile_depth` — the reverse, as the Tiago GelSight thesis
  simulates its sensor: a grid of rays from behind the pad along +z against
  the model mesh ("the meshes surface of the can and a group of rays"), hits
  refined on the SDF by :class:`~manipgraph.frontends.sensor_models.Raycaster`.
  As in both sources the gel's elastic deformation is not modelled.
"""

from __future__ import annotations

import gtsam
import numpy as np

from manipgraph import se3
from manipgraph.errors import MeasurementError
from manipgraph.frontends.sensor_models import Raycaster, add_noise, image_shape
from manipgraph.records import TactileDepthImage, TactilePatch

# Rays start this far behind the deepest sensed indentation.
RAY_CLEARANCE = 0.01


def pad_grid(shape: tuple[int, int], pixel_pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates ``(x, y)`` (each (H, W), metres) of the pad frame S."""
    H, W = image_shape(shape)
    v, u = np.mgrid[0:H, 0:W].astype(float)
    return (u - (W - 1) / 2.0) * pixel_pitch, (v - (H - 1) / 2.0) * pixel_pitch


def depth_image_to_patch(image: TactileDepthImage, sigma: float, *, stride: int = 1, min_depth: float = 0.0
                         ) -> TactilePatch:
    """Contact points ``p_S`` of a GelSight depth image as a :class:`TactilePatch` (σ in metres, per point).

    Raises :class:`MeasurementError` when fewer than 3 pixels are in contact.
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
    return TactilePatch(p_S=p_S, sigma=sigma, sensor=image.sensor, stamp=image.stamp)


def render_tactile_depth(raycaster: Raycaster, S_T_O: gtsam.Pose3, shape: tuple[int, int], pixel_pitch: float,
                         max_depth: float, *, sigma: float = 0.0, rng: np.random.Generator | None = None,
                         sensor: str = "gelsight", stamp: float = 0.0) -> TactileDepthImage:
    """Simulated GelSight depth image of the model at ``S_T_O`` (pad frame S, see module docstring).

    Indentation saturates at ``max_depth``.  ``sigma`` > 0 adds Gaussian depth
    noise (metres) to the pixels in contact (needs ``rng``).  Raises
    :class:`MeasurementError` when the object reaches behind the ray origins
    (deeper than ``max_depth`` + 1 cm into the pad: a physically impossible pose).
    """
    x, y = pad_grid(shape, pixel_pitch)
    z0 = -(max_depth + RAY_CLEARANCE)
    origins_S = np.stack([x.ravel(), y.ravel(), np.full(x.size, z0)], axis=1)
    inside = raycaster.model.sdf(se3.inverse_transform_points(S_T_O, origins_S)) < 0.0
    if inside.any():
        raise MeasurementError(f"S_T_O: the object penetrates the pad deeper than max_depth + {RAY_CLEARANCE} m "
                               f"at {int(inside.sum())} pixel(s); move the object out along +z of the pad")
    directions_S = np.tile([0.0, 0.0, 1.0], (x.size, 1))
    t, hit, _ = raycaster.cast(S_T_O, origins_S, directions_S)
    indentation = np.where(hit, -(z0 + np.where(hit, t, 0.0)), 0.0)
    contact = indentation > 0.0
    indentation = np.clip(add_noise(indentation, contact, sigma, rng), 0.0, max_depth)
    return TactileDepthImage(depth=indentation.reshape(x.shape), pixel_pitch=pixel_pitch, max_depth=max_depth,
                             sensor=sensor, stamp=stamp)
