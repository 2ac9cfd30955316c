"""Proximity front-end: the IR calibration curve and its inverse, and ToF hits as points.

The ToF beam simulation is :class:`manipgraph.sim.tof.TofSensor`.

* :class:`ProximityCalibration` — the RGB-D/proximity thesis's calibration of
  its reflective IR sensors, ``y = a·bˣ + c`` (reading ``y``, distance ``x``,
  ``c`` the sensor's reading with no object present), fitted from
  (distance, reading) pairs, and its inverse, eq. (3.1),
  ``x = (log(y − c) − log a) / log b``.  **Here x is in metres**, so ``b`` is
  per metre: a thesis value ``b_cm`` (x in centimetres) is ``b = b_cm**100``.
  A reading within ``noise_floor`` of ``c`` is "no object" (the thesis adds a
  point only "when a sensor measurement is received above the noise floor").
* :func:`beam_ends` — every beam's end point; :func:`beam_points` — the returned hits as a point
  cloud in the sensor frame
  (what the pre-touch thesis registers to a reference model with ICP).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import curve_fit

from manipgraph.errors import MeasurementError
from manipgraph.records import ProximityBeams

# IR reflective proximity works at centimetre range; a larger distance is a unit error.
_MAX_IR_DISTANCE_M = 1.0

@dataclass(frozen=True)
class ProximityCalibration:
    """``reading = a·bˣ + c`` with x in metres (``b`` per metre, ``b > 0``, ``b ≠ 1``)."""

    a: float
    b: float
    c: float

    def __post_init__(self):
        for name in ("a", "b", "c"):
            if not np.isfinite(getattr(self, name)):
                raise MeasurementError(f"ProximityCalibration.{name} must be finite, got {getattr(self, name)!r}")
        if self.a == 0.0:
            raise MeasurementError("ProximityCalibration.a must be non-zero (a = 0 is a constant reading)")
        if not (self.b > 0.0 and self.b != 1.0):
            raise MeasurementError(f"ProximityCalibration.b must be > 0 and ≠ 1, got {self.b!r}")

    def reading(self, distance: ArrayLike) -> np.ndarray:
        """Sensor reading at ``distance`` metres."""
        return self.a * np.exp(np.log(self.b) * _distances(distance, "distance")) + self.c

    def distance(self, reading: ArrayLike) -> np.ndarray:
        """Distance in metres from a reading, eq. (3.1).  Readings on the wrong side of ``c`` are refused."""
        y = _finite(reading, "reading")
        ratio = (y - self.c) / self.a
        if np.any(ratio <= 0.0):
            i = int(np.flatnonzero(ratio <= 0.0)[0])
            raise MeasurementError(f"reading[{i}] = {y.flat[i]:.6g} is at or beyond the no-object value "
                                   f"c = {self.c:.6g}: "
                                   "no distance corresponds to it; treat it as 'no return' (see beams())")
        return np.log(ratio) / np.log(self.b)

    def range_sigma(self, distance: ArrayLike, reading_sigma: float) -> np.ndarray:
        """Range standard deviation (m) from reading noise by first-order propagation: σ_y / |dy/dx|."""
        x = _distances(distance, "distance")
        slope = self.a * np.log(self.b) * np.exp(np.log(self.b) * x)
        return reading_sigma / np.abs(slope)

    @classmethod
    def fit(cls, distance: ArrayLike, reading: ArrayLike, c: float | None = None) -> ProximityCalibration:
        """Least-squares fit (scipy ``curve_fit``) from (distance [m], reading) pairs.

        ``c`` may be fixed to the measured no-object reading, as the thesis does
        ("the average of ten sensor readings when no object was present").
        """
        x = _distances(distance, "distance").ravel()
        y = _finite(reading, "reading").ravel()
        if x.shape != y.shape:
            raise MeasurementError(f"distance and reading must pair up: got {x.shape} and {y.shape}")
        need = 3 if c is None else 2
        if np.unique(x).size < need + 1:
            raise MeasurementError(f"fit needs readings at ≥ {need + 1} distinct distances, got {np.unique(x).size}")
        order = np.argsort(x)
        near, far = y[order[0]], y[order[-1]]
        sign = 1.0 if near > far else -1.0
        c0 = far - sign * 0.05 * abs(near - far) if c is None else float(c)
        above = sign * (y - c0) > 0
        if above.sum() < 2:
            raise MeasurementError("fit: the readings do not decay towards c; check that c is the no-object reading")
        k0, log_a0 = np.polyfit(x[above], np.log(sign * (y[above] - c0)), 1)
        p0 = [sign * np.exp(log_a0), k0]
        try:
            if c is None:
                (a, k, c_fit), _ = curve_fit(lambda x_, a_, k_, c_: a_ * np.exp(k_ * x_) + c_, x, y, p0=p0 + [c0],
                                             maxfev=10000)
            else:
                (a, k), _ = curve_fit(lambda x_, a_, k_: a_ * np.exp(k_ * x_) + c0, x, y, p0=p0, maxfev=10000)
                c_fit = c0
        except RuntimeError as exc:
            raise MeasurementError(f"fit: least squares did not converge ({exc}); "
                                   "check the calibration pairs") from None
        return cls(a=float(a), b=float(np.exp(k)), c=float(c_fit))

    def beams(self, reading: ArrayLike, origin_S: ArrayLike, direction_S: ArrayLike, *, sigma: float,
              max_range: float, noise_floor: float, sensor: str = "ir", stamp: float = 0.0) -> ProximityBeams:
        """Readings → :class:`ProximityBeams`: within ``noise_floor`` of ``c`` (or farther than
        ``max_range``) is "no return"; otherwise the range is eq. (3.1)."""
        y = _finite(reading, "reading").ravel()
        if not (np.isfinite(noise_floor) and noise_floor >= 0.0):
            raise MeasurementError(f"noise_floor must be a reading difference ≥ 0, got {noise_floor!r}")
        returned = (y - self.c) / np.sign(self.a) > noise_floor
        rng_m = np.full(y.shape, float(max_range))
        if returned.any():
            rng_m[returned] = self.distance(y[returned])
        if np.any(rng_m[returned] < 0.0):
            i = int(np.flatnonzero(returned)[np.argmin(rng_m[returned])])
            raise MeasurementError(f"reading[{i}] = {y[i]:.6g} maps to a negative distance ({rng_m[i]:.4g} m): "
                                   "the sensor is in contact or miscalibrated; refit the curve")
        returned &= rng_m <= max_range
        rng_m[~returned] = max_range
        return ProximityBeams(origin_S=origin_S, direction_S=direction_S, range=rng_m, sigma=sigma,
                              max_range=max_range, returned=returned, sensor=sensor, stamp=stamp)


def beam_ends(beams: ProximityBeams) -> np.ndarray:
    """End points ``p_S`` (N, 3) of every beam, ``origin + range·direction`` (a beam with no return ends at
    ``max_range``)."""
    return beams.origin_S + beams.range[:, None] * beams.direction_S


def beam_points(beams: ProximityBeams) -> np.ndarray:
    """Hit points ``p_S`` (M, 3) of the returned beams."""
    return beam_ends(beams)[beams.returned]


def _finite(value: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.size == 0 or not np.all(np.isfinite(arr)):
        raise MeasurementError(f"{name} must be a non-empty array of finite numbers")
    return arr


def _distances(value: ArrayLike, name: str) -> np.ndarray:
    x = _finite(value, name)
    if np.any(x < 0.0):
        raise MeasurementError(f"{name} must be ≥ 0 m")
    if np.max(x) > _MAX_IR_DISTANCE_M:
        raise MeasurementError(f"{name}: {np.max(x):.4g} exceeds {_MAX_IR_DISTANCE_M} m for a proximity sensor — "
                               "this looks like centimetres or millimetres; convert with manipgraph.units.cm()/mm()")
    return x
