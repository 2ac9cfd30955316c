"""The one input-conversion path: arrays, numbers, poses and keys checked where they enter the library.

Every public entry point that takes numbers from a user (records, object models,
``se3`` constructors, front-ends) converts them here, so the same bad input
gets the same clear error everywhere, before GTSAM, open3d or numba sees it:

* **dtype** — complex, boolean, string, object and ragged inputs are refused
  (numpy would silently drop an imaginary part, read ``True`` as 1.0, or raise
  its own ``ValueError`` for a ragged list);
* **finiteness** — NaN / inf are refused with the index of the first one;
* **shape** — compared, never reshaped (``-1`` = any length);
* **plausibility by physical quantity** (:class:`Quantity`) — a length beyond
  the limit of its kind looks like millimetres, an angle beyond 2π like
  degrees, a standard deviation beyond the largest a sensor of that kind could
  have (or below anything a sensor resolves) like a unit or a variance/σ
  mix-up; each message says which conversion in :mod:`manipgraph.units` fixes it.

Poses are checked for a proper rotation (``RᵀR = I``, ``det R = +1``):
``gtsam.Rot3`` accepts any 3×3 matrix and would carry a shear into every factor.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from manipgraph.errors import ManipgraphError, MeasurementError

_ROTATION_TOL = 1e-6


@dataclass(frozen=True)
class Quantity:
    """A physical quantity's plausible magnitude range, and the remedy when a value falls outside it."""

    what: str
    unit: str
    high: float
    too_large: str
    low: float = 0.0
    too_small: str = ""


MM_HINT = "this looks like millimetres; convert with manipgraph.units.mm() (all interfaces are in metres)"
DEG_HINT = "this looks like degrees; convert with manipgraph.units.deg() (all interfaces are in radians)"
#: Smallest σ (m or rad) of a covariance: information above 1e26 next to any ordinary measurement (σ ~ 1 mm,
#: information 1e6) puts the normal equations' condition number past 1/ε of double precision.  Noise-free
#: simulations (σ ~ 1e-12) stay above it.
SIGMA_FLOOR = 1e-13
_SIGMA_SMALL = ("no sensor resolves that; a σ is a standard deviation in SI units (a covariance holds σ², "
                "not σ⁴) — check the units and that the variance was not squared twice")

LOCAL_LENGTH = Quantity("a length in a sensor, gripper or object frame", "m", 1.0, MM_HINT)
SCENE_LENGTH = Quantity("a length in a camera or world frame", "m", 20.0, MM_HINT)
RANGE = Quantity("a proximity / ToF range", "m", 5.0, MM_HINT)
JOINT = Quantity("a joint position (radians, or metres for a prismatic joint)", "rad", 2.0 * np.pi, DEG_HINT)
POINT_SIGMA = Quantity("the σ of a contact, tactile or proximity point", "m", 0.05,
                       "no contact sensor is that uncertain — give σ in metres (e.g. manipgraph.units.mm(1))")
POSE_SIGMA_T = Quantity("the translation σ of a pose measurement", "m", 2.0,
                        "that is metres-sized for a pose measurement — give σ in metres "
                        "(e.g. manipgraph.units.mm(5))", SIGMA_FLOOR, _SIGMA_SMALL)
POSE_SIGMA_R = Quantity("the rotation σ of a pose measurement", "rad", 1.0,
                        DEG_HINT + "; a direction the sensor does not observe goes in unobserved=", SIGMA_FLOOR,
                        _SIGMA_SMALL)
POINT_COV_SIGMA = Quantity("the σ of a measured position", "m", 2.0,
                           "that is metres-sized for a position measurement — give σ in metres "
                           "(e.g. manipgraph.units.mm(5))", SIGMA_FLOOR, _SIGMA_SMALL)
JOINT_SIGMA = Quantity("the σ of a joint encoder", "rad", 0.5,
                      "give σ in radians: degrees convert with manipgraph.units.deg(), milliradians with "
                      "manipgraph.units.mrad() (an encoder off by half a radian is a broken one)")
#: A held object's slip in one step: centimetres at most (a larger move is a regrasp, not a slip).
SLIP_SIGMA_T = Quantity("the translation σ of a slip per step", "m", 0.05, MM_HINT)
SLIP_SIGMA_R = Quantity("the rotation σ of a slip per step", "rad", 0.5, DEG_HINT)
#: The side of a tactile pad or the aperture of a sensor.
SENSOR_SIZE = Quantity("the size of a sensor pad", "m", 0.2, MM_HINT)


def array(value, name: str, shape: tuple[int, ...], *, error: type[ManipgraphError] = MeasurementError,
          quantity: Quantity | None = None, writeable: bool = False) -> np.ndarray:
    """A float64 copy of ``value`` of exactly ``shape`` (``-1``: any length), finite, plausible as ``quantity``.

    The copy is read-only unless ``writeable``.  Every refusal is an ``error`` naming ``name``."""
    arr = _real(value, name, error)
    if arr.ndim != len(shape) or any(s != -1 and s != a for s, a in zip(shape, arr.shape)):
        dims = ["N" if s == -1 else str(s) for s in shape]
        want = f"({dims[0]},)" if len(dims) == 1 else "(" + ", ".join(dims) + ")"
        raise error(f"{name}: expected shape {want}, got {arr.shape}; pass the array in that shape "
                    "(it is not reshaped for you)")
    finite(arr, name, error)
    if quantity is not None:
        plausible(arr, name, quantity, error)
    arr.setflags(write=writeable)
    return arr


def number(value, name: str, *, error: type[ManipgraphError] = MeasurementError,
           quantity: Quantity | None = None, positive: bool = False) -> float:
    """A finite real ``float`` (not a bool, complex or string), > 0 when ``positive``, plausible as ``quantity``."""
    real = isinstance(value, (int, float, np.integer, np.floating)) or (
        isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf")
    if not real or isinstance(value, (bool, np.bool_)):
        what = ("a boolean" if isinstance(value, (bool, np.bool_)) else "a complex number"
                if isinstance(value, (complex, np.complexfloating)) else repr(value))
        raise error(f"{name}: expected a number, got {what}; pass a real float (SI units)")
    v = float(value)
    if not np.isfinite(v) or (positive and v <= 0.0):
        raise error(f"{name}: must be {'a finite number > 0' if positive else 'finite'}, got {value!r}")
    if quantity is not None:
        plausible(np.array([v]), name, quantity, error)
    return v


def finite(arr: np.ndarray, name: str, error: type[ManipgraphError] = MeasurementError) -> None:
    """Refuse NaN / inf, naming the first offending index."""
    if not np.isfinite(arr.sum()) and not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise error(f"{name}: contains NaN or inf (first at index {tuple(int(i) for i in bad)}); "
                    "drop invalid samples before passing them")


def plausible(arr: np.ndarray, name: str, quantity: Quantity, error: type[ManipgraphError] = MeasurementError) -> None:
    """Refuse magnitudes outside ``quantity``'s plausible range, with its remedy."""
    if not arr.size:
        return
    mag = np.abs(arr)
    if float(mag.max()) > quantity.high:
        raise error(f"{name}: magnitude {float(mag.max()):.4g} {quantity.unit} exceeds {quantity.high:.4g} "
                    f"{quantity.unit}, implausible for {quantity.what}; {quantity.too_large}")
    if quantity.low and float(mag.min()) < quantity.low:
        raise error(f"{name}: magnitude {float(mag.min()):.3g} {quantity.unit} is below {quantity.low:g} "
                    f"{quantity.unit}, implausible for {quantity.what}; {quantity.too_small}")


def covariance(value, name: str, dim: int, sigmas: tuple[Quantity, ...] = (), *,
               exempt: np.ndarray | None = None, error: type[ManipgraphError] = MeasurementError) -> np.ndarray:
    """A symmetric positive-definite ``dim``×``dim`` covariance; ``sigmas`` gives the quantity of each block of
    three diagonal entries (e.g. ``(POSE_SIGMA_R, POSE_SIGMA_T)`` for [ω; v]) whose σ = √diag must be plausible.

    ``exempt`` (k, dim) holds orthonormal rows of directions deliberately left with a weak prior's huge
    variance (an ICP's unobserved directions): the check applies to the covariance with them projected out."""
    cov = array(value, name, (dim, dim), error=error)
    if not np.allclose(cov, cov.T, atol=1e-12 + 1e-9 * np.abs(cov).max()):
        raise error(f"{name}: covariance must be symmetric; it is not made symmetric for you")
    if np.linalg.eigvalsh(cov).min() <= 0.0:
        raise error(f"{name}: covariance must be positive definite (smallest eigenvalue ≤ 0); "
                    "use a large variance, not zero information, for unobserved directions")
    keep = np.ones(dim, dtype=bool)
    if exempt is not None and len(exempt):
        P = np.eye(dim) - exempt.T @ exempt
        cov_checked = P @ cov @ P
        keep = np.linalg.norm(P, axis=1) > 0.5  # axes mostly outside the exempt directions
    else:
        cov_checked = cov
    sigma = np.sqrt(np.abs(np.diag(cov_checked)))
    for k, quantity in enumerate(sigmas):
        rows = slice(3 * k, 3 * k + 3)
        plausible(sigma[rows][keep[rows]], f"{name} (σ of rows {3 * k}–{3 * k + 2})", quantity, error)
    return cov


def rotation_matrix(R: np.ndarray, name: str, error: type[ManipgraphError] = MeasurementError) -> None:
    """Refuse a 3×3 matrix that is not a proper rotation (RᵀR ≠ I or det R ≠ +1)."""
    if not np.allclose(R.T @ R, np.eye(3), atol=_ROTATION_TOL) or np.linalg.det(R) < 0:
        raise error(f"{name}: rotation is not orthonormal with det +1 (max |RᵀR − I| = "
                    f"{float(np.abs(R.T @ R - np.eye(3)).max()):.3g}, det {np.linalg.det(R):.4g}); build it from a "
                    "rotation (gtsam.Rot3.Rodrigues, manipgraph.se3.pose) or orthonormalise it first")


def covariances_accepted(cov: np.ndarray, sigmas: tuple[Quantity, ...] = ()) -> np.ndarray:
    """For an (N, d, d) stack: which matrices :func:`covariance` accepts (finite, symmetric, positive definite,
    σ plausible per block of ``sigmas``), by the same tests vectorised over the stack.  A reader checks a block
    of messages at once and passes a refused one through :func:`covariance` for its message."""
    cov = np.asarray(cov, dtype=float)
    ok = np.isfinite(cov).all(axis=(1, 2))
    if not ok.any():
        return ok
    safe = np.where(ok[:, None, None], cov, np.eye(cov.shape[1]))
    scale = np.abs(safe).max(axis=(1, 2))
    asym = np.abs(safe - safe.transpose(0, 2, 1)) - (1e-12 + 1e-9 * scale)[:, None, None] - 1e-5 * np.abs(
        safe.transpose(0, 2, 1))  # np.allclose(cov, cov.T, atol=…) in covariance
    ok &= (asym <= 0.0).all(axis=(1, 2))
    try:  # one factorisation of the stack when every matrix is positive definite (the usual case)
        np.linalg.cholesky(safe)
    except np.linalg.LinAlgError:
        ok &= np.linalg.eigvalsh(safe).min(axis=1) > 0.0
    sigma = np.sqrt(np.abs(np.diagonal(safe, axis1=1, axis2=2)))
    for k, quantity in enumerate(sigmas):
        block = sigma[:, 3 * k:3 * k + 3]
        ok &= block.max(axis=1) <= quantity.high
        if quantity.low:
            ok &= block.min(axis=1) >= quantity.low
    return ok


def rotations_accepted(R: np.ndarray) -> np.ndarray:
    """For an (N, 3, 3) stack: which matrices :func:`rotation_matrix` accepts (RᵀR = I, det R > 0), vectorised."""
    R = np.asarray(R, dtype=float)
    err = np.abs(R.transpose(0, 2, 1) @ R - np.eye(3)) - (_ROTATION_TOL + 1e-5 * np.eye(3))  # np.allclose(RᵀR, I)
    return np.isfinite(R).all(axis=(1, 2)) & (err <= 0.0).all(axis=(1, 2)) & (np.linalg.det(R) >= 0)


def pose(value, name: str, *, error: type[ManipgraphError] = MeasurementError,
         quantity: Quantity | None = SCENE_LENGTH) -> gtsam.Pose3:
    """A finite ``gtsam.Pose3`` with a proper rotation and a translation plausible as ``quantity``."""
    if not isinstance(value, gtsam.Pose3):
        raise error(f"{name}: expected a gtsam.Pose3, got {type(value).__name__}; "
                    "build one with manipgraph.se3.pose(R, t)")
    M = np.asarray(value.matrix())
    if not np.all(np.isfinite(M)):
        raise error(f"{name}: pose contains NaN or inf; drop the invalid sample")
    rotation_matrix(M[:3, :3], name, error)
    if quantity is not None:
        plausible(M[:3, 3], f"{name}.translation", quantity, error)
    return value


def points(value, name: str, *, error: type[ManipgraphError] = MeasurementError) -> np.ndarray:
    """An (N, 3) float64 array of finite points (no copy when ``value`` already is one), never reshaped."""
    arr = value if isinstance(value, np.ndarray) and value.dtype == np.float64 else _real(value, name, error)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise error(f"{name} must be an (N, 3) array of points in metres, got shape {arr.shape}; "
                    f"pass a single point as p[None] and reshape explicitly")
    if not np.isfinite(arr.sum()) and not np.isfinite(arr).all():  # a finite sum: all finite; rows scanned on failure
        rows = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
        raise error(f"{name} has {rows.size} row(s) with NaN or inf (first rows {rows[:5].tolist()}); "
                    f"drop or fix them before passing the points")
    return arr


def _real(value, name: str, error: type[ManipgraphError]) -> np.ndarray:
    """``value`` as a float64 array copy, refusing what float conversion would get wrong or raise on."""
    if value is None:
        raise error(f"{name}: expected real numbers, got None; pass the values (floats, SI units)")
    try:
        raw = np.array(value)
    except ValueError:  # numpy ≥ 1.24: a ragged nested sequence
        raise error(f"{name}: ragged input (rows of different lengths); pass a rectangular array of numbers") from None
    kind = raw.dtype.kind
    if kind == "c":
        raise error(f"{name}: complex values are not accepted; pass real numbers (np.real() if the imaginary part "
                    "is known to be zero)")
    if kind == "b":
        raise error(f"{name}: boolean values are not numbers here; pass real numbers (floats, SI units)")
    if kind not in "iuf":
        raise error(f"{name}: expected real numbers, got {'ragged or mixed' if kind == 'O' else 'non-numeric'} input "
                    f"(dtype {raw.dtype}); pass a rectangular array of floats")
    return raw.astype(float, copy=True)
