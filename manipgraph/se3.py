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

from manipgraph import validate as V
from manipgraph.errors import MeasurementError

POSE_DIM = 6
ROT = slice(0, 3)
TRANS = slice(3, 6)


def pose(R: ArrayLike | None = None, t: ArrayLike | None = None) -> gtsam.Pose3:
    """Build a Pose3 from a 3×3 rotation matrix and a translation in metres (both validated)."""
    R_ = np.eye(3) if R is None else V.array(R, "R", (3, 3))
    t_ = np.zeros(3) if t is None else V.array(t, "t", (3,), quantity=V.SCENE_LENGTH)
    V.rotation_matrix(R_, "R")
    return gtsam.Pose3(gtsam.Rot3(R_), t_)


def from_matrix(M: ArrayLike) -> gtsam.Pose3:
    """Pose3 from a 4×4 homogeneous matrix (bottom row exactly [0, 0, 0, 1])."""
    M_ = V.array(M, "M", (4, 4))
    if not np.array_equal(M_[3], [0.0, 0.0, 0.0, 1.0]):
        raise MeasurementError(f"M: bottom row must be [0, 0, 0, 1] for a rigid transform, got {M_[3].tolist()}")
    return pose(M_[:3, :3], M_[:3, 3])


def expmap(xi: ArrayLike) -> gtsam.Pose3:
    """``Exp(ξ)`` with ξ = [ω; v] (ω in radians: a rotation vector longer than 2π is refused as degrees)."""
    v = _vec6(xi, "xi")
    angle = float(np.linalg.norm(v[ROT]))
    if angle > 2.0 * np.pi:
        raise MeasurementError(f"xi: rotation angle |ω| = {angle:.4g} rad exceeds 2π; {V.DEG_HINT}")
    return gtsam.Pose3.Expmap(v)


def logmap(T: gtsam.Pose3) -> np.ndarray:
    """``Log(T)`` as ξ = [ω; v]."""
    return np.asarray(gtsam.Pose3.Logmap(T))


def retract(T: gtsam.Pose3, xi: ArrayLike) -> gtsam.Pose3:
    """Right perturbation ``T * Exp(ξ)`` (identical to ``T.retract(ξ)``; any rotation angle)."""
    return T.compose(gtsam.Pose3.Expmap(_vec6(xi, "xi")))


def local(T1: gtsam.Pose3, T2: gtsam.Pose3) -> np.ndarray:
    """ξ such that ``retract(T1, ξ) == T2``."""
    return logmap(T1.between(T2))


def interpolate(T0: gtsam.Pose3, T1: gtsam.Pose3, s: float) -> gtsam.Pose3:
    """The pose a fraction ``s`` along the constant-twist path from ``T0`` to ``T1``:
    ``T0 · Exp(s · Log(T0⁻¹ T1))`` (exact at ``s`` = 0 and 1)."""
    if s == 0.0:
        return T0
    if s == 1.0:
        return T1
    return T0.compose(gtsam.Pose3.Expmap(s * gtsam.Pose3.Logmap(T0.between(T1))))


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
    _points(p_B, "p_B")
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
    _points(p_A, "p_A")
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
    e, g, u = (V.array(a, name, (3,)) for a, name in ((eye, "eye"), (target, "target"), (up, "up")))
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
    Ad = adjoint(V.pose(W_T_B, "W_T_B", quantity=None))
    return Ad @ _mat6(cov_body, "cov_body") @ Ad.T


def cov_world_to_body(W_T_B: gtsam.Pose3, cov_world: ArrayLike) -> np.ndarray:
    """World-frame (left-perturbation) 6×6 covariance → body-frame (right) covariance."""
    Ad_inv = adjoint(V.pose(W_T_B, "W_T_B", quantity=None).inverse())
    return Ad_inv @ _mat6(cov_world, "cov_world") @ Ad_inv.T


def cov_camera_to_body(C_T_O: gtsam.Pose3, cov_C: ArrayLike) -> np.ndarray:
    """A pose covariance about the camera's axes → the library's body-frame covariance of ``C_T_O``.

    ``cov_C`` is 6×6 in [θ; t] order (rotation first), the rotation error δθ and the position error δt of O
    expressed along the axes of C (``R = Exp(δθ) R̂``, ``t = t̂ + δt``), as a detector reports it (e.g. a large
    depth σ along the optical axis z).  To first order the body-frame right perturbation is
    ``[ω; v] = [R̂ᵀ δθ; R̂ᵀ δt]``, so ``Σ_O = J Σ_C Jᵀ`` with ``J = diag(R̂ᵀ, R̂ᵀ)``.  C may be any parent frame.
    """
    R = rotation(V.pose(C_T_O, "C_T_O", quantity=None))
    J = np.zeros((6, 6))
    J[ROT, ROT] = J[TRANS, TRANS] = R.T
    return J @ _mat6(cov_C, "cov_C") @ J.T


def cov_body_to_camera(C_T_O: gtsam.Pose3, cov_body: ArrayLike) -> np.ndarray:
    """The inverse of :func:`cov_camera_to_body`: body-frame [ω; v] → [θ; t] about the camera's axes."""
    R = rotation(V.pose(C_T_O, "C_T_O", quantity=None))
    J = np.zeros((6, 6))
    J[ROT, ROT] = J[TRANS, TRANS] = R
    return J @ _mat6(cov_body, "cov_body") @ J.T


_ROS_ORDER = np.r_[3:6, 0:3]  # ROS [x, y, z, rot x, rot y, rot z] ↔ the library's [ω; v]


def cov_from_ros(cov_ros: ArrayLike, parent_T_child: gtsam.Pose3 | None = None) -> np.ndarray:
    """A ROS covariance (``geometry_msgs/PoseWithCovariance``: translation first, [v; θ]) in [ω; v] order.

    ``cov_ros`` is 6×6 or the message's flat row-major 36 numbers.  ROS expresses it about the axes of the
    header's (parent) frame; given the message's pose ``parent_T_child``, the result is also carried to the
    library's body frame (:func:`cov_camera_to_body`); without it only the order changes."""
    flat = V.array(cov_ros, "cov_ros", (-1,) if np.ndim(cov_ros) == 1 else (6, 6))
    if flat.ndim == 1 and flat.size != 36:
        raise MeasurementError(f"cov_ros: a flat ROS covariance has 36 entries (row-major 6×6), got {flat.size}")
    cov = flat.reshape(6, 6)[np.ix_(_ROS_ORDER, _ROS_ORDER)]
    return cov if parent_T_child is None else cov_camera_to_body(parent_T_child, cov)


def cov_to_ros(cov_body: ArrayLike, parent_T_child: gtsam.Pose3 | None = None) -> np.ndarray:
    """The inverse of :func:`cov_from_ros`: [ω; v] (body frame if ``parent_T_child`` is given) → ROS 6×6 [v; θ]."""
    cov = _mat6(cov_body, "cov_body")
    if parent_T_child is not None:
        cov = cov_body_to_camera(parent_T_child, cov)
    return cov[np.ix_(_ROS_ORDER, _ROS_ORDER)]


def position_covariance_world(W_T_B: gtsam.Pose3, cov_body: ArrayLike) -> np.ndarray:
    """3×3 covariance of the origin of B in world coordinates: ``R Σ_vv Rᵀ``."""
    R = rotation(W_T_B)
    return R @ _mat6(cov_body, "cov_body")[TRANS, TRANS] @ R.T


def random_pose(rng: np.random.Generator, sigma_rot: float = np.pi, sigma_t: float = 1.0) -> gtsam.Pose3:
    """A random pose ``Exp(ξ)`` with ξ ~ N(0, diag(σ_rot², σ_t²)) (seeded)."""
    xi = np.concatenate([rng.normal(0.0, sigma_rot, 3), rng.normal(0.0, sigma_t, 3)])
    return gtsam.Pose3.Expmap(xi)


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
    return V.array(xi, name, (6,), writeable=True)


def _mat6(M: ArrayLike, name: str) -> np.ndarray:
    if np.shape(M) != (6, 6):
        raise MeasurementError(f"{name} must be a 6×6 covariance in [ω; v] order, got shape {np.shape(M)}")
    return V.array(M, name, (6, 6))


def _points(p: np.ndarray, name: str) -> None:
    """Shape check of the point helpers' (N, 3) input (hot path: no copy, no finiteness scan)."""
    if np.ndim(p) != 2 or np.shape(p)[1] != 3:
        raise MeasurementError(f"{name} must be an (N, 3) array of points, got shape {np.shape(p)}; "
                               "pass a single point as p[None]")
