"""Simulated GelSight depth images, as the Tiago GelSight thesis simulates its sensor.

A grid of rays from behind the pad along +z against the model mesh ("the
meshes surface of the can and a group of rays"), hits refined on the SDF by
:class:`~manipgraph.sim.raycast.Raycaster`.  As in the thesis the gel's
elastic deformation is not modelled.  The pad frame and pixel layout are those
of :mod:`manipgraph.frontends.tactile`, which reads the images back into points.

Pixel noise is Gaussian with a Gaussian autocorrelation of length ℓ
(``correlation_length``; 0: independent pixels), drawn exactly on the pixel
lattice whatever its pitch: the autocorrelation ``exp(−r²/2ℓ²)`` is separable,
so the image is ``σ · A_H Z A_Wᵀ`` with Z white and ``A_n`` the symmetric
square root of the n × n lattice correlation ``exp(−(iΔ − jΔ)²/2ℓ²)`` along
one image axis — the model :func:`manipgraph.frontends.tactile.variance_inflation`
accounts for.  (A Gaussian filter of white noise has the same autocorrelation
only where its kernel, ℓ/√2, spans several pixels; on an image rendered at a
coarse stride it is all but white, and the patch σ would then claim less than
the data holds.)
"""

from __future__ import annotations

from functools import lru_cache

import gtsam
import numpy as np

from manipgraph import se3
from manipgraph.errors import MeasurementError
from manipgraph.frontends.tactile import pad_grid
from manipgraph.records import TactileDepthImage
from manipgraph.sim.raycast import Raycaster, add_noise

# Rays start this far behind the deepest sensed indentation.
RAY_CLEARANCE = 0.01


def render_tactile_depth(raycaster: Raycaster, S_T_O: gtsam.Pose3, shape: tuple[int, int], pixel_pitch: float,
                         max_depth: float, *, sigma: float = 0.0, rng: np.random.Generator | None = None,
                         correlation_length: float = 0.0, sensor: str = "gelsight", stamp: float = 0.0
                         ) -> TactileDepthImage:
    """Simulated GelSight depth image of the model at ``S_T_O`` (pad frame S, see module docstring).

    Indentation saturates at ``max_depth``.  ``sigma`` > 0 adds Gaussian depth
    noise (metres) to the pixels in contact (needs ``rng``), correlated over
    ``correlation_length`` (metres, stamped on the image).  Raises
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
    if correlation_length == 0.0:  # independent pixels: one draw per pixel in contact
        indentation = add_noise(indentation, contact, sigma, rng)
    else:
        noise = correlated_noise(x.shape, pixel_pitch, sigma, correlation_length, rng).ravel()
        indentation = np.where(contact, indentation + noise, indentation)
    indentation = np.clip(indentation, 0.0, max_depth)
    return TactileDepthImage(depth=indentation.reshape(x.shape), pixel_pitch=pixel_pitch, max_depth=max_depth,
                             sensor=sensor, stamp=stamp, correlation_length=correlation_length)


def correlated_noise(shape: tuple[int, int], pixel_pitch: float, sigma: float, correlation_length: float,
                     rng: np.random.Generator | None) -> np.ndarray:
    """An (H, W) Gaussian noise image of standard deviation ``sigma`` and autocorrelation exp(−r²/2ℓ²)."""
    if not (np.isfinite(sigma) and sigma >= 0.0):
        raise MeasurementError(f"sigma must be a finite noise level ≥ 0 m, got {sigma!r}")
    if not (np.isfinite(correlation_length) and correlation_length >= 0.0):
        raise MeasurementError(f"correlation_length must be a length ≥ 0 m, got {correlation_length!r}")
    if sigma == 0.0:
        return np.zeros(shape)
    if rng is None:
        raise MeasurementError("sigma > 0 needs rng=np.random.default_rng(seed) (every simulation is seeded)")
    white = rng.normal(0.0, 1.0, shape)
    if correlation_length == 0.0:
        return sigma * white
    ratio = float(pixel_pitch / correlation_length)
    return sigma * _lattice_root(shape[0], ratio) @ white @ _lattice_root(shape[1], ratio).T


@lru_cache(maxsize=16)
def _lattice_root(n: int, pitch_over_length: float) -> np.ndarray:
    """Symmetric square root of the n × n correlation ``exp(−((i − j)·Δ/ℓ)²/2)`` (eigenvalues rounded below
    zero are clipped: the matrix is positive semi-definite, numerically singular when Δ ≪ ℓ)."""
    k = np.arange(n)
    lam, V = np.linalg.eigh(np.exp(-0.5 * ((k[:, None] - k[None, :]) * pitch_over_length) ** 2))
    return (V * np.sqrt(np.clip(lam, 0.0, None))) @ V.T
