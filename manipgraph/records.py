"""Typed, validated measurement records — one per measurement kind of the factor catalogue.

A record is what a producer (a scenario, a front-end, a log reader) hands to a
factor.  Validation happens at construction, so a bad measurement is rejected
with a message naming the field before it can reach GTSAM:

* NaN / inf, wrong shapes, complex / boolean / non-numeric / ragged arrays,
  non-unit directions, negative ranges, improper rotations → :class:`MeasurementError`;
* values implausible for their physical quantity (:mod:`manipgraph.validate`): a
  length that looks like millimetres (a contact point 400 units from its sensor),
  a joint angle or rotation σ that looks like degrees, a contact σ of 0.3 m, a
  pose σ of metres or of 1e-15 → a :class:`MeasurementError` naming the conversion
  in :mod:`manipgraph.units` or the mistake;
* out-of-order timestamps → rejected by :func:`stamps_in_order` and by the log readers
  (:mod:`manipgraph.io.bag`).

Arrays are copied and made read-only, so a record cannot change after it was
validated.  Frames are in the field names (``p_S``: points in the sensor frame).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np

from manipgraph import validate as V
from manipgraph.errors import MeasurementError

_UNIT_TOL = 1e-6
INDENTATION = V.Quantity("a GelSight indentation depth", "m", 0.05, V.MM_HINT)
_PIXEL_PITCH = V.Quantity("a tactile pixel pitch", "m", 0.01, V.MM_HINT)


def _array(value, name: str, shape: tuple, quantity: V.Quantity | None = None) -> np.ndarray:
    """A read-only float64 copy of ``shape`` (``-1`` = any length ≥ 0): :func:`manipgraph.validate.array`."""
    return V.array(value, name, shape, quantity=quantity)


def _nonempty(arr: np.ndarray, name: str, minimum: int = 1) -> None:
    if arr.shape[0] < minimum:
        raise MeasurementError(f"{name}: needs at least {minimum} entries, got {arr.shape[0]}")


def _unit_vectors(arr: np.ndarray, name: str) -> None:
    norms = np.linalg.norm(arr, axis=-1)
    if np.any(norms < 1e-12):
        raise MeasurementError(f"{name}: zero-length direction at index {int(np.argmin(norms))}")
    if np.any(np.abs(norms - 1.0) > _UNIT_TOL):
        i = int(np.argmax(np.abs(norms - 1.0)))
        raise MeasurementError(f"{name}: directions must be unit vectors (index {i} has norm {norms[i]:.6g}); "
                               "normalise them first")


def _number(value, name: str) -> float:
    """A finite real number or a MeasurementError naming the field (never a bare TypeError/ValueError)."""
    return V.number(value, name)


def trusted(cls, **fields):
    """A record of ``cls`` built from ``fields`` that the caller has checked as its constructor would (every
    field given, already converted): a reader that validates a block of messages at once
    (:func:`manipgraph.validate.covariances_accepted`) builds each record without checking it a second time."""
    record = object.__new__(cls)
    for name, value in fields.items():
        object.__setattr__(record, name, value)
    return record


def _stamp(value: float, name: str = "stamp") -> float:
    t = V.number(value, name)
    if t < 0.0:
        raise MeasurementError(f"{name}: timestamp must be a finite number of seconds ≥ 0, got {value!r}")
    return t


@dataclass(frozen=True)
class PoseDetection:
    """An object pose seen by a camera, ``C_T_O``, with a 6×6 body-frame covariance ([ω; v]).

    The covariance's σ must be plausible for a pose measurement (rotation ≤ π rad, translation ≤ 2 m, both
    ≥ :data:`manipgraph.validate.SIGMA_FLOOR`) except along ``unobserved``: (k, 6) orthonormal rows in [ω; v],
    directions deliberately given a weak prior's huge variance (the unobserved directions of an ICP
    measurement, :class:`manipgraph.frontends.icp.PoseMeasurement`)."""

    C_T_O: gtsam.Pose3
    covariance: np.ndarray
    stamp: float = 0.0
    unobserved: np.ndarray | None = None

    def __post_init__(self):
        object.__setattr__(self, "C_T_O", V.pose(self.C_T_O, "C_T_O"))
        exempt = None if self.unobserved is None else _array(self.unobserved, "unobserved", (-1, 6))
        object.__setattr__(self, "unobserved", exempt)
        object.__setattr__(self, "covariance", V.covariance(self.covariance, "covariance", 6,
                                                            (V.POSE_SIGMA_R, V.POSE_SIGMA_T), exempt=exempt))
        object.__setattr__(self, "stamp", _stamp(self.stamp))


@dataclass(frozen=True)
class CentroidObservation:
    """Centroid of the object points a camera sees, ``p_C`` (camera frame), with 3×3 covariance.

    It is the centroid of the *visible* surface, not of the object: the
    vision-centroid factor predicts it from the model points visible at the
    current pose, so the visible-side bias is modelled.
    """

    p_C: np.ndarray
    covariance: np.ndarray
    stamp: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "p_C", _array(self.p_C, "p_C", (3,), V.SCENE_LENGTH))
        object.__setattr__(self, "covariance", V.covariance(self.covariance, "covariance", 3, (V.POINT_COV_SIGMA,)))
        object.__setattr__(self, "stamp", _stamp(self.stamp))


@dataclass(frozen=True)
class SilhouetteRays:
    """Unit rays through the silhouette pixels of a mask, in the camera frame (SilRef eq. 1)."""

    d_C: np.ndarray
    sigma: float
    stamp: float = 0.0

    def __post_init__(self):
        d = _array(self.d_C, "d_C", (-1, 3))
        _nonempty(d, "d_C")
        _unit_vectors(d, "d_C")
        object.__setattr__(self, "d_C", d)
        object.__setattr__(self, "sigma", _positive(self.sigma, "sigma"))
        object.__setattr__(self, "stamp", _stamp(self.stamp))


@dataclass(frozen=True)
class SilhouetteMask:
    """A binary object mask with its pinhole intrinsics ``K`` (pixels)."""

    mask: np.ndarray
    K: np.ndarray
    stamp: float = 0.0

    def __post_init__(self):
        m = np.array(self.mask, copy=True)
        if m.ndim != 2 or m.dtype != bool:
            raise MeasurementError(f"mask: expected a 2-D boolean array, got shape {m.shape} dtype {m.dtype}")
        if not m.any():
            raise MeasurementError("mask: no pixel is set; an empty silhouette carries no object")
        m.setflags(write=False)
        K = _array(self.K, "K", (3, 3))
        if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
            raise MeasurementError("K: expected pinhole intrinsics [[fx, s, cx], "
                                   "[0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        object.__setattr__(self, "mask", m)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "stamp", _stamp(self.stamp))


@dataclass(frozen=True)
class ContactPoints:
    """Contact points ``p_S`` (and optional outward surface normals ``n_S``) in a sensor frame S."""

    p_S: np.ndarray
    sigma: float
    n_S: np.ndarray | None = None
    sensor: str = "contact"
    stamp: float = 0.0

    def __post_init__(self):
        p = _array(self.p_S, "p_S", (-1, 3), V.LOCAL_LENGTH)
        _nonempty(p, "p_S")
        object.__setattr__(self, "p_S", p)
        if self.n_S is not None:
            n = _array(self.n_S, "n_S", (p.shape[0], 3))
            _unit_vectors(n, "n_S")
            object.__setattr__(self, "n_S", n)
        object.__setattr__(self, "sigma", _positive(self.sigma, "sigma", V.POINT_SIGMA))
        object.__setattr__(self, "stamp", _stamp(self.stamp))


@dataclass(frozen=True)
class TactileDepthImage:
    """A GelSight-style depth image (metres of indentation per pixel).

    ``correlation_length`` (metres, 0 = independent pixels) is the length ℓ of the
    pixel noise's Gaussian autocorrelation ``ρ(r) = exp(−r²/2ℓ²)``: neighbouring
    GelSight pixels see the same gel and share their error, which sets how many
    of the points are independent (``docs/tactile-noise.md``).
    """

    depth: np.ndarray
    pixel_pitch: float
    max_depth: float
    sensor: str = "gelsight"
    stamp: float = 0.0
    correlation_length: float = 0.0

    def __post_init__(self):
        d = _array(self.depth, "depth", (-1, -1))
        if d.size == 0:
            raise MeasurementError("depth: empty image")
        if d.min() < 0.0:
            raise MeasurementError("depth: indentation must be ≥ 0 m")
        V.plausible(d, "depth", INDENTATION)
        object.__setattr__(self, "depth", d)
        object.__setattr__(self, "pixel_pitch", _positive(self.pixel_pitch, "pixel_pitch", _PIXEL_PITCH))
        object.__setattr__(self, "max_depth", _positive(self.max_depth, "max_depth", INDENTATION))
        object.__setattr__(self, "stamp", _stamp(self.stamp))
        ell = float(self.correlation_length)
        if not (np.isfinite(ell) and 0.0 <= ell <= 0.01):
            raise MeasurementError(f"correlation_length: a length in metres in [0, 0.01] (0: independent pixels), "
                                   f"got {self.correlation_length!r}; convert millimetres with manipgraph.units.mm()")
        object.__setattr__(self, "correlation_length", ell)


@dataclass(frozen=True)
class TactilePatch:
    """A dense tactile contact patch as points ``p_S`` in the sensor frame (from a depth image)."""

    p_S: np.ndarray
    sigma: float
    sensor: str = "gelsight"
    stamp: float = 0.0

    def __post_init__(self):
        p = _array(self.p_S, "p_S", (-1, 3), V.LOCAL_LENGTH)
        _nonempty(p, "p_S", minimum=3)
        object.__setattr__(self, "p_S", p)
        object.__setattr__(self, "sigma", _positive(self.sigma, "sigma", V.POINT_SIGMA))
        object.__setattr__(self, "stamp", _stamp(self.stamp))


@dataclass(frozen=True)
class ProximityBeams:
    """Proximity / ToF / IR beam readings in a sensor frame S.

    Beam ``i`` starts at ``origin_S[i]`` along unit ``direction_S[i]`` and
    reads ``range[i]`` metres.  ``returned[i]`` False means "no return": the
    whole beam up to ``max_range`` is free space (its ``range`` is ignored).
    """

    origin_S: np.ndarray
    direction_S: np.ndarray
    range: np.ndarray
    sigma: float
    max_range: float
    returned: np.ndarray | None = None
    sensor: str = "tof"
    stamp: float = 0.0

    def __post_init__(self):
        o = _array(self.origin_S, "origin_S", (-1, 3), V.LOCAL_LENGTH)
        _nonempty(o, "origin_S")
        d = _array(self.direction_S, "direction_S", (o.shape[0], 3))
        _unit_vectors(d, "direction_S")
        r = _array(self.range, "range", (o.shape[0],), V.RANGE)
        if np.any(r < 0.0):
            raise MeasurementError(f"range: negative range at index {int(np.argmin(r))} ({r.min():.4g} m); "
                                   "ranges are ≥ 0 m")
        max_range = _positive(self.max_range, "max_range", V.RANGE)
        returned = r < max_range if self.returned is None else _flags(self.returned, "returned")
        if returned.shape != r.shape:
            raise MeasurementError(f"returned: expected shape ({r.shape[0]},), got {returned.shape}")
        if np.any(r[returned] > max_range):
            raise MeasurementError(f"range: a returned reading exceeds max_range {max_range} m; "
                                   "mark it returned=False or convert units")
        returned.setflags(write=False)
        for name, arr in (("origin_S", o), ("direction_S", d), ("range", r)):
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "returned", returned)
        object.__setattr__(self, "max_range", max_range)
        object.__setattr__(self, "sigma", _positive(self.sigma, "sigma", V.POINT_SIGMA))
        object.__setattr__(self, "stamp", _stamp(self.stamp))


@dataclass(frozen=True)
class PointCloud:
    """A depth camera's points ``p_S`` in its sensor frame S (metres), e.g. from a ``sensor_msgs/PointCloud2``."""

    p_S: np.ndarray
    sensor: str = "camera"
    stamp: float = 0.0

    def __post_init__(self):
        p = _array(self.p_S, "p_S", (-1, 3), V.SCENE_LENGTH)
        _nonempty(p, "p_S")
        object.__setattr__(self, "p_S", p)
        object.__setattr__(self, "stamp", _stamp(self.stamp))


@dataclass(frozen=True)
class JointReading:
    """Encoder readings of an arm (radians / metres per joint) with per-joint standard deviations."""

    names: tuple[str, ...]
    q: np.ndarray
    sigma: np.ndarray
    stamp: float = 0.0

    def __post_init__(self):
        names = tuple(self.names)
        if len(set(names)) != len(names):
            raise MeasurementError(f"names: duplicate joint names in {names}")
        q = _array(self.q, "q", (len(names),), V.JOINT)
        scalar = np.isscalar(self.sigma) or isinstance(self.sigma, np.ndarray) and self.sigma.ndim == 0
        sigma = np.full(q.shape, V.number(self.sigma, "sigma")) if scalar else self.sigma
        s = _array(sigma, "sigma", (len(names),), V.JOINT_SIGMA)
        if np.any(s <= 0.0):
            raise MeasurementError("sigma: every joint standard deviation must be > 0")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "sigma", s)
        object.__setattr__(self, "stamp", _stamp(self.stamp))


@dataclass(frozen=True)
class Plane:
    """A supporting plane ``{p_W : n_W · p_W = offset}`` with unit normal pointing into free space."""

    n_W: np.ndarray
    offset: float

    def __post_init__(self):
        n = _array(self.n_W, "n_W", (3,))
        _unit_vectors(n[None], "n_W")
        off = V.number(self.offset, "offset", quantity=V.SCENE_LENGTH)
        object.__setattr__(self, "n_W", n)
        object.__setattr__(self, "offset", off)


@dataclass(frozen=True)
class TouchedCentroid:
    """An object centroid measured by touch in the robot/world frame, ``p_W``, with 3×3 covariance."""

    p_W: np.ndarray
    covariance: np.ndarray
    stamp: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "p_W", _array(self.p_W, "p_W", (3,), V.SCENE_LENGTH))
        object.__setattr__(self, "covariance", V.covariance(self.covariance, "covariance", 3, (V.POINT_COV_SIGMA,)))
        object.__setattr__(self, "stamp", _stamp(self.stamp))


Record = (PoseDetection | CentroidObservation | SilhouetteRays | SilhouetteMask | ContactPoints
          | TactileDepthImage | TactilePatch | ProximityBeams | PointCloud | JointReading | TouchedCentroid)


def _positive(value, name: str, quantity: V.Quantity | None = None) -> float:
    """A finite real number > 0, plausible as ``quantity``."""
    return V.number(value, name, positive=True, quantity=quantity)


def _flags(value, name: str) -> np.ndarray:
    """A boolean array (``returned`` flags): booleans only, never numbers read as truth values."""
    arr = np.array(value, copy=True)
    if arr.dtype != bool:
        raise MeasurementError(f"{name}: expected booleans (True = a return), got dtype {arr.dtype}")
    return arr


def stamps_in_order(stamps: Sequence[float], name: str = "stamps") -> np.ndarray:
    """Validate a sequence of timestamps: finite, ≥ 0 and non-decreasing."""
    s = _array(stamps, name, (-1,))
    if np.any(s < 0):
        raise MeasurementError(f"{name}: timestamps must be ≥ 0 s")
    if np.any(np.diff(s) < 0):
        i = int(np.argmax(np.diff(s) < 0))
        raise MeasurementError(f"{name}: out of order at index {i + 1} ({s[i + 1]} s after {s[i]} s)")
    return s
