"""Pose-error metrics of the seed experiments, symmetry-aware where an object is symmetric.

All poses are ``gtsam.Pose3`` ``W_T_O`` (object in some common frame), metres and radians.

* ``position_error`` / ``rotation_error``: Δp = |p̂ − p| and the geodesic angle
  Δω = arccos((tr(R̂ R⁻¹) − 1) / 2), eq. (1) of the in-hand RGB+GelSight paper.
* ``add`` (ADD, mean distance of corresponding model points), ``add_s`` (ADD-S,
  mean distance to the nearest model point, eq. (5) of SilRef), ``add_symmetric``
  (ADD minimised over the symmetry group).
* ``per_axis_error``: (x, y, z, roll, pitch, yaw) of ``T_true⁻¹ · T_est`` (the Tiago GelSight thesis's
  per-axis errors, in the true object frame); ``rmsd`` over chosen axes (the pre-touch Rubik's cube thesis:
  RMSD over x and z).
* ``ate`` / ``rpe``: absolute and relative trajectory error (RMSE of translations, no
  alignment), as evo's ``evo_ape`` / ``evo_rpe`` compute them on TUM files (equal to 1e-6, tested).

With a :class:`~manipgraph.objects.Symmetry`, ``T_true`` is first replaced by its
symmetric equivalent ``T_true · S`` nearest in rotation to ``T_est``
(:func:`symmetric_equivalent`); symmetries rotate about axes through the object
origin, so Δp never changes.
"""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from manipgraph import se3
from manipgraph.errors import MeasurementError
from manipgraph.objects import ObjectModel, Symmetry, as_points

AXES = ("x", "y", "z", "roll", "pitch", "yaw")


def position_error(T_true: gtsam.Pose3, T_est: gtsam.Pose3) -> float:
    """Δp = |p̂ − p| in metres."""
    _poses(T_true, T_est)
    return float(np.linalg.norm(se3.translation(T_est) - se3.translation(T_true)))


def rotation_error(T_true: gtsam.Pose3, T_est: gtsam.Pose3, symmetry: Symmetry | None = None) -> float:
    """Δω = arccos((tr(R̂ R⁻¹) − 1)/2) in radians; with ``symmetry``, the minimum over the group."""
    T_ref = symmetric_equivalent(T_true, T_est, symmetry)
    return float(se3.rotation_angle(se3.rotation(T_est) @ se3.rotation(T_ref).T))


def symmetric_equivalent(T_true: gtsam.Pose3, T_est: gtsam.Pose3, symmetry: Symmetry | None) -> gtsam.Pose3:
    """``T_true · (S, 0)`` with the symmetry ``S`` that brings it nearest (geodesically) to ``T_est``."""
    _poses(T_true, T_est)
    if symmetry is None or symmetry.is_trivial:
        return T_true
    R = symmetry.closest(se3.rotation(T_true), se3.rotation(T_est))
    return se3.pose(_orthonormal(R), se3.translation(T_true))


def add(points_O: ObjectModel | ArrayLike, T_true: gtsam.Pose3, T_est: gtsam.Pose3) -> float:
    """ADD: mean ‖T_true p − T_est p‖ over model points (metres)."""
    p = _model_points(points_O)
    _poses(T_true, T_est)
    diff = se3.transform_points(T_true, p) - se3.transform_points(T_est, p)
    return float(np.mean(np.linalg.norm(diff, axis=1)))


def add_s(points_O: ObjectModel | ArrayLike, T_true: gtsam.Pose3, T_est: gtsam.Pose3) -> float:
    """ADD-S: mean distance from each estimated model point to the nearest true model point (metres)."""
    p = _model_points(points_O)
    _poses(T_true, T_est)
    dist, _ = cKDTree(se3.transform_points(T_true, p)).query(se3.transform_points(T_est, p))
    return float(np.mean(dist))


def add_symmetric(points_O: ObjectModel | ArrayLike, T_true: gtsam.Pose3, T_est: gtsam.Pose3,
                  symmetry: Symmetry, n_continuous: int = 360) -> float:
    """ADD minimised over the symmetry group (continuous axes sampled at ``n_continuous`` angles)."""
    p = _model_points(points_O)
    _poses(T_true, T_est)
    R_true, t_true = se3.rotation(T_true), se3.translation(T_true)
    p_est = se3.transform_points(T_est, p)
    best = np.inf
    for S in symmetry.representatives(n_continuous):
        diff = p @ (R_true @ S).T + t_true - p_est
        best = min(best, float(np.mean(np.linalg.norm(diff, axis=1))))
    return best


def per_axis_error(T_true: gtsam.Pose3, T_est: gtsam.Pose3, symmetry: Symmetry | None = None) -> np.ndarray:
    """(6,) [x, y, z (m), roll, pitch, yaw (rad)] of ``T_true⁻¹ · T_est`` (true object frame, gtsam rpy)."""
    delta = symmetric_equivalent(T_true, T_est, symmetry).between(T_est)
    return np.concatenate([se3.translation(delta), np.asarray(delta.rotation().rpy(), dtype=float)])


def rmsd(errors: ArrayLike, axes: Sequence[str] = ("x", "y", "z")) -> float:
    """Root-mean-square over the chosen ``axes`` of per-axis errors (6,) or (M, 6) from :func:`per_axis_error`."""
    e = np.asarray(errors, dtype=float)
    if e.shape[-1:] != (6,) or e.ndim > 2:
        raise MeasurementError(f"errors must have shape (6,) or (M, 6) ordered {AXES}, got {e.shape}")
    unknown = [a for a in axes if a not in AXES]
    if unknown or not axes:
        raise MeasurementError(f"axes must be a non-empty subset of {AXES}, got {list(axes)}")
    cols = [AXES.index(a) for a in axes]
    return float(np.sqrt(np.mean(e[..., cols] ** 2)))


def _model_points(points_O: ObjectModel | ArrayLike) -> np.ndarray:
    if isinstance(points_O, ObjectModel):
        return points_O.surface_samples()[0]
    return as_points(points_O, "points_O")


def _poses(*poses: gtsam.Pose3) -> None:
    for name, T in zip(("T_true", "T_est"), poses):
        if not isinstance(T, gtsam.Pose3):
            raise MeasurementError(f"{name} must be a gtsam.Pose3, got {type(T).__name__}")


def _orthonormal(R: np.ndarray) -> np.ndarray:
    """Remove the round-off of a product of rotations (SVD projection onto SO(3))."""
    U, _, Vt = np.linalg.svd(R)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def ate(reference: Sequence[gtsam.Pose3], estimate: Sequence[gtsam.Pose3]) -> float:
    """Absolute trajectory error: RMSE over poses of the translation of ``T_ref⁻¹ · T_est`` (metres), no
    alignment — evo's ``evo_ape tum REF EST`` (translation part) on matched stamps."""
    E = _matched_poses(reference, estimate)
    return float(np.sqrt(np.mean([np.sum(np.asarray(r.between(e).translation()) ** 2) for r, e in E])))


def rpe(reference: Sequence[gtsam.Pose3], estimate: Sequence[gtsam.Pose3], delta: int = 1) -> float:
    """Relative pose error over ``delta`` frames: RMSE of the translation of
    ``(T_ref,i⁻¹ T_ref,i+δ)⁻¹ (T_est,i⁻¹ T_est,i+δ)`` — evo's ``evo_rpe tum REF EST --delta δ`` (translation)."""
    E = _matched_poses(reference, estimate)
    if len(E) <= delta:
        raise MeasurementError(f"rpe: needs more than delta={delta} poses, got {len(E)}")
    sq = [np.sum(np.asarray(E[i][0].between(E[i + delta][0]).between(
        E[i][1].between(E[i + delta][1])).translation()) ** 2) for i in range(len(E) - delta)]
    return float(np.sqrt(np.mean(sq)))


def _matched_poses(reference, estimate) -> list[tuple[gtsam.Pose3, gtsam.Pose3]]:
    if len(reference) != len(estimate) or not len(reference):
        raise MeasurementError(f"trajectories: {len(reference)} reference and {len(estimate)} estimated poses; "
                               "they must match one to one and be non-empty")
    return list(zip(reference, estimate))
