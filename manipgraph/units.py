"""Explicit unit conversion at the boundary.

manipgraph speaks SI everywhere (metres, radians, seconds).  Data that arrives
in millimetres or degrees is converted by one of these named functions, never
silently.  ``mm(5.0)`` reads "5 millimetres, in metres".
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

_MM = 1e-3
_CM = 1e-2


def mm(value: ArrayLike) -> np.ndarray | float:
    """Millimetres → metres."""
    return _scale(value, _MM)


def cm(value: ArrayLike) -> np.ndarray | float:
    """Centimetres → metres."""
    return _scale(value, _CM)


def mrad(value: ArrayLike) -> np.ndarray | float:
    """Milliradians → radians."""
    return _scale(value, 1e-3)


def deg(value: ArrayLike) -> np.ndarray | float:
    """Degrees → radians."""
    return _scale(value, np.pi / 180.0)


def to_mm(value_m: ArrayLike) -> np.ndarray | float:
    """Metres → millimetres (for reports)."""
    return _scale(value_m, 1.0 / _MM)


def to_cm(value_m: ArrayLike) -> np.ndarray | float:
    """Metres → centimetres (for reports)."""
    return _scale(value_m, 1.0 / _CM)


def to_deg(value_rad: ArrayLike) -> np.ndarray | float:
    """Radians → degrees (for reports)."""
    return _scale(value_rad, 180.0 / np.pi)


def _scale(value: ArrayLike, factor: float) -> np.ndarray | float:
    arr = np.asarray(value, dtype=float) * factor
    return float(arr) if arr.ndim == 0 else arr
