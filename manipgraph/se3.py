"""SE(3) helpers that speak GTSAM's conventions, written once.

Conventions (checked against gtsam itself in ``tests/core/test_se3.py``):

* A pose ``A_T_B`` is a :class:`gtsam.Pose3` mapping points in frame B to
  frame A: ``p_A = A_T_B * p_B``.
* Tangent vectors are ``ξ = [ω; v]`` (rotation first) and perturbations are on
  the **right**: ``T.retract(ξ) == T * Exp(ξ)``.  A 6×6 covariance of a pose is
  therefore expressed in the pose's own (body) frame, which is what
  ``gtsam.Marginals`` returns.
* The "world-frame" (left-perturbation) view of the same uncertainty is
  ``Ad(T) Σ Ad(T)ᵀ`` because ``T Exp(ξ) = Exp(Ad(T) ξ) T``.

The point Jacobians below are the blocks every custom factor chains: for
``q = T * p`` the derivative with respect to ξ is ``[-R [p]×, R]``.
"""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from manipgraph.errors import MeasurementError

POSE_DIM = 6
ROT = slice(0, 3)
TRANS = slice(3, 6)


def pose(R: ArrayLike | None = None, t: ArrayLike | None = None) -> gtsam.Pose3:
    """Build a Pose3 from a 3×3 rotation matrix and a translation in metres."""
    R_ = np.eye(3) if R is None else np.asarray(R, dtype=float)
    t_ = np.zeros(3) if t is None else np.asarray(t, dtype=float)
    if R_.shape != (3, 3) or t_.shape != (3,):
        raise MeasurementError(f"pose needs R of shape (3, 3) and t of shape (3,), got {R_.shape} and {t_.shape}")
    if not (np.all(np.isfinite(R_)) and np.all(np.isfinite(t_))):
        raise MeasurementError("pose: R and t must be finite (found NaN or inf)")
    if not np.allclose(R_.T @ R_, np.eye(3), atol=1e-6) or np.linalg.det(R_) < 0:
        raise MeasurementError("pose: R is not a rotation matrix (RᵀR ≠ I or det < 0); orthonormalise it first")
    return gtsam.Pose3(gtsam.Rot3(R_), t_)


def from_matrix(M: ArrayLike) -> gtsam.Pose3:
    """Pose3 from a 4×4 homogeneous matrix."""
    M_ = np.asarray(M, dtype=float)
    if M_.shape != (4, 4):
        raise MeasurementError(f"from_matrix needs a (4, 4) matrix, got shape {M_.shape}")
    return pose(M_[:3, :3], M_[:3, 3])


def expmap(xi: ArrayLike) -> gtsam.Pose3:
    """``Exp(ξ)`` with ξ = [ω; v]."""
    return gtsam.Pose3.Expmap(_vec6(xi, "xi"))


def logmap(T: gtsam.Pose3) -> np.ndarray:
    """``Log(T)`` as ξ = [ω; v]."""
    return np.asarray(gtsam.Pose3.Logmap(T))


def retract(T: gtsam.Pose3, xi: ArrayLike) -> gtsam.Pose3:
    """Right perturbation ``T * Exp(ξ)`` (identical to ``T.retract(ξ)``)."""
    return T.compose(expmap(xi))


def local(T1: gtsam.Pose3, T2: gtsam.Pose3) -> np.ndarray:
    """ξ such that ``retract(T1, ξ) == T2``."""
    return logmap(T1.between(T2))


def skew(v: ArrayLike) -> np.ndarray:
    """Cross-product matrix ``[v]×`` for one (3,) vector or a batch (N, 3) → (N, 3, 3)."""
    v_ = np.asarray(v, dtype=float)
    S = np.zeros(v_.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v_[..., 2], v_[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v_[..., 2], -v_[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v_[..., 1], v_[..., 0]
    return S


def rotation(T: gtsam.Pose3) -> np.ndarray:
    return np.asarray(T.rotation().matrix())


def translation(T: gtsam.Pose3) -> np.ndarray:
    return np.asarray(T.translation(), dtype=float)


def transform_points(A_T_B: gtsam.Pose3, p_B: np.ndarray, jacobian: bool = False):
    """``p_A = A_T_B * p_B`` for (N, 3) points.

    With ``jacobian=True`` also returns ∂p_A/∂ξ of shape (N, 3, 6) for a right
    perturbation of ``A_T_B``: ``[-R [p_B]×, R]``.
    """
    R, t = rotation(A_T_B), translation(A_T_B)
    p_A = p_B @ R.T + t
    if not jacobian:
        return p_A
    J = np.empty((p_B.shape[0], 3, 6))
    J[:, :, ROT] = -R @ skew(p_B)
    J[:, :, TRANS] = R
    return p_A, J


def inverse_transform_points(A_T_B: gtsam.Pose3, p_A: np.ndarray, jacobian: bool = False):
    """``p_B = A_T_B⁻¹ * p_A`` for (N, 3) points.

    With ``jacobian=True`` also returns ∂p_B/∂ξ (N, 3, 6) for a right
    perturbation of ``A_T_B``: ``[[p_B]×, -I]``.
    """
    R, t = rotation(A_T_B), translation(A_T_B)
    p_B = (p_A - t) @ R
    if not jacobian:
        return p_B
    J = np.empty((p_A.shape[0], 3, 6))
    J[:, :, ROT] = skew(p_B)
    J[:, :, TRANS] = -np.eye(3)
    return p_B, J


def rotate_vectors(A_T_B: gtsam.Pose3, n_B: np.ndarray, jacobian: bool = False):
    """``n_A = R n_B`` for (N, 3) directions; Jacobian ``[-R [n_B]×, 0]`` (N, 3, 6)."""
    R = rotation(A_T_B)
    n_A = n_B @ R.T
    if not jacobian:
        return n_A
    J = np.zeros((n_B.shape[0], 3, 6))
    J[:, :, ROT] = -R @ skew(n_B)
    return n_A, J


def relative_points(W_T_A: gtsam.Pose3, W_T_B: gtsam.Pose3, p_A: np.ndarray, jacobian: bool = False):
    """Points given in frame A, expressed in frame B: ``p_B = W_T_B⁻¹ W_T_A p_A``.

    This is the chain of every sensor-on-gripper / point-on-object residual.
    With ``jacobian=True`` returns ``(p_B, J_A, J_B)``, each (N, 3, 6), for right
    perturbations of ``W_T_A`` and ``W_T_B``.
    """
    if not jacobian:
        return inverse_transform_points(W_T_B, transform_points(W_T_A, p_A))
    p_W, J_W_A = transform_points(W_T_A, p_A, jacobian=True)
    p_B, J_B = inverse_transform_points(W_T_B, p_W, jacobian=True)
    R_B = rotation(W_T_B)
    J_A = R_B.T @ J_W_A
    return p_B, J_A, J_B


def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> gtsam.Pose3:
    """Camera pose ``W_T_C`` at ``eye`` looking at ``target``: +z (optical axis) toward the target, +x image
    right (perpendicular to ``up``), +y image down — the pinhole/OpenCV camera frame."""
    e, g, u = (np.asarray(a, dtype=float) for a in (eye, target, up))
    z = g - e
    if np.linalg.norm(z) < 1e-12:
        raise MeasurementError("look_at: eye and target coincide; the viewing direction is undefined")
    z = z / np.linalg.norm(z)
    x = np.cross(z, u)
    if np.linalg.norm(x) < 1e-9 * max(np.linalg.norm(u), 1e-300):
        raise MeasurementError("look_at: up is parallel to the viewing direction; pass another up vector")
    x = x / np.linalg.norm(x)
    return pose(np.stack([x, np.cross(z, x), z], axis=1), e)


def adjoint(T: gtsam.Pose3) -> np.ndarray:
    """6×6 adjoint ``Ad(T)`` in [ω; v] ordering: ``T Exp(ξ) T⁻¹ = Exp(Ad(T) ξ)``."""
    return np.asarray(T.AdjointMap())


def cov_body_to_world(W_T_B: gtsam.Pose3, cov_body: ArrayLike) -> np.ndarray:
    """Body-frame (right-perturbation) 6×6 covariance → world-frame (left) covariance."""
    Ad = adjoint(W_T_B)
    return Ad @ _mat6(cov_body, "cov_body") @ Ad.T


def cov_world_to_body(W_T_B: gtsam.Pose3, cov_world: ArrayLike) -> np.ndarray:
    """World-frame (left-perturbation) 6×6 covariance → body-frame (right) covariance."""
    Ad_inv = adjoint(W_T_B.inverse())
    return Ad_inv @ _mat6(cov_world, "cov_world") @ Ad_inv.T


def position_covariance_world(W_T_B: gtsam.Pose3, cov_body: ArrayLike) -> np.ndarray:
    """3×3 covariance of the origin of B in world coordinates: ``R Σ_vv Rᵀ``."""
    R = rotation(W_T_B)
    return R @ _mat6(cov_body, "cov_body")[TRANS, TRANS] @ R.T


def random_pose(rng: np.random.Generator, sigma_rot: float = np.pi, sigma_t: float = 1.0) -> gtsam.Pose3:
    """A random pose ``Exp(ξ)`` with ξ ~ N(0, diag(σ_rot², σ_t²)) (seeded)."""
    xi = np.concatenate([rng.normal(0.0, sigma_rot, 3), rng.normal(0.0, sigma_t, 3)])
    return expmap(xi)


def perturb(T: gtsam.Pose3, cov_body: ArrayLike, rng: np.random.Generator) -> gtsam.Pose3:
    """Draw ``T Exp(ξ)`` with ξ ~ N(0, Σ) (body frame)."""
    xi = rng.multivariate_normal(np.zeros(6), _mat6(cov_body, "cov_body"))
    return retract(T, xi)


def rotation_angle(R: ArrayLike) -> float | np.ndarray:
    """Geodesic angle of a rotation matrix (or batch (N, 3, 3)) in radians, in [0, π]."""
    R_ = np.asarray(R, dtype=float)
    c = (np.trace(R_, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def _vec6(xi: ArrayLike, name: str) -> np.ndarray:
    v = np.asarray(xi, dtype=float)
    if v.shape != (6,):
        raise MeasurementError(f"{name} must have shape (6,) ([ω; v]), got {v.shape}")
    return v


def _mat6(M: ArrayLike, name: str) -> np.ndarray:
    m = np.asarray(M, dtype=float)
    if m.shape != (6, 6):
        raise MeasurementError(f"{name} must be a 6×6 covariance in [ω; v] order, got shape {m.shape}")
    return m
