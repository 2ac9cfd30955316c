"""TUM trajectories (``t x y z qx qy qz qw``, one pose per line) and their per-pose covariances.

The format of the TUM RGB-D benchmark (Sturm et al., IROS 2012), read by evo
and most SLAM tools.  A trajectory file states its frame in a ``#`` comment
line (readers skip comments).  Covariances go beside it in an ``.npz`` with
``stamps`` (N,), ``covariance`` (N, 6, 6) and ``frame``: the body-frame
covariance of each pose in GTSAM's tangent order [ω; v] (rotation first, right
perturbation), so that ``W_T_O · Exp(ξ)`` with ``ξ ~ N(0, Σ)`` is the
uncertain pose.

Files are written to a temporary name and moved into place, so an interrupted
run never leaves half a file behind.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import gtsam
import numpy as np

from manipgraph.errors import MeasurementError
from manipgraph.records import stamps_in_order


def _atomic(path: Path, write) -> Path:
    path = Path(path)
    tmp = path.with_name(path.name + ".partial")
    write(tmp)
    os.replace(tmp, path)
    return path


def write_trajectory(path: str | Path, stamps: Sequence[float], poses: Sequence[gtsam.Pose3], *, frame: str) -> Path:
    """Write ``frame_T_B`` per stamp as TUM lines (17 significant digits: a float64 reads back exactly)."""
    t = stamps_in_order(stamps)
    if len(poses) != t.shape[0]:
        raise MeasurementError(f"poses: {len(poses)} poses for {t.shape[0]} stamps")
    rows = []
    for s, T in zip(t, poses):
        q = T.rotation().toQuaternion()
        rows.append([s, *np.asarray(T.translation(), dtype=float), q.x(), q.y(), q.z(), q.w()])

    def write(tmp: Path) -> None:
        np.savetxt(tmp, np.asarray(rows).reshape(-1, 8), fmt="%.17g",
                   header=f"frame: {frame} (each line: {frame}_T_body as t x y z qx qy qz qw)")

    return _atomic(path, write)


def read_trajectory(path: str | Path) -> tuple[np.ndarray, list[gtsam.Pose3]]:
    """Stamps and poses of a TUM file (``#`` lines skipped)."""
    path = Path(path)
    if not path.is_file():
        raise MeasurementError(f"trajectory: no file {path}")
    data = np.loadtxt(path, comments="#", ndmin=2)
    if data.size and data.shape[1] != 8:
        raise MeasurementError(f"trajectory {path}: expected 8 columns (t x y z qx qy qz qw), got {data.shape[1]}")
    data = data.reshape(-1, 8)
    if not np.all(np.isfinite(data)):
        raise MeasurementError(f"trajectory {path}: contains NaN or inf")
    t = stamps_in_order(data[:, 0], f"{path} stamps")
    poses = [gtsam.Pose3(gtsam.Rot3.Quaternion(r[7], r[4], r[5], r[6]), r[1:4]) for r in data]
    return t, poses


def write_covariances(path: str | Path, stamps: Sequence[float], covariances: Sequence[np.ndarray], *,
                      frame: str) -> Path:
    """``.npz`` with ``stamps``, ``covariance`` (N, 6, 6) and ``frame`` (see the module docstring)."""
    t = stamps_in_order(stamps)
    cov = np.asarray(covariances, dtype=float).reshape(-1, 6, 6)
    if cov.shape[0] != t.shape[0]:
        raise MeasurementError(f"covariances: {cov.shape[0]} for {t.shape[0]} stamps")
    note = f"body-frame covariance of {frame}_T_body, GTSAM tangent order [rx ry rz x y z], right perturbation"

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez(f, stamps=t, covariance=cov, frame=np.array(note))

    return _atomic(path, write)
