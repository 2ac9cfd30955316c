"""A GelSight pad pressed on a model surface: the set-up of the Tiago GelSight thesis (α, δ, h, d)."""

import gtsam
import numpy as np

from manipgraph import se3

PAD_SHAPE = (60, 80)  # rows, columns
PAD_PITCH = 1.5e-4  # 9 × 12 mm pad
PAD_MAX_DEPTH = 2e-3


def pad_pose_on_surface(p_O: np.ndarray, n_O: np.ndarray, indent: float, alpha: float = 0.0) -> gtsam.Pose3:
    """``S_T_O`` of a pad pressed ``indent`` metres into the surface point ``p_O`` with outward normal ``n_O``.

    The pad's +z looks into the object (−n), its x axis is turned by ``alpha`` about that normal.
    """
    z = -np.asarray(n_O, dtype=float) / np.linalg.norm(n_O)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = helper - (helper @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    x, y = np.cos(alpha) * x + np.sin(alpha) * y, -np.sin(alpha) * x + np.cos(alpha) * y
    O_T_S = se3.pose(np.column_stack([x, y, z]), np.asarray(p_O) + indent * z)
    return O_T_S.inverse()


def can_pad_pose(phi: float, height: float, indent: float = 1e-3, alpha: float = 0.0) -> gtsam.Pose3:
    """A pad on the can's lateral surface at azimuth ``phi`` and ``height`` (the Tiago thesis's δ, h, d, α)."""
    n = np.array([np.cos(phi), np.sin(phi), 0.0])
    return pad_pose_on_surface(0.03 * n + np.array([0.0, 0.0, height]), n, indent, alpha)
