"""Kinematic factors: the gripper pose G from joint readings (seeds 003, 004).

Model: the encoders read ``q_meas = q + b + ε`` with ε ~ N(0, Σq) and b a
constant joint offset; the gripper (tool link) pose is
``W_T_G = W_T_Base · FK(q)``.  To first order
``FK(q_meas − b) = FK(q + ε) ≈ FK(q) · Exp(J ε)``, so the tool-frame pose error
has covariance ``J Σq Jᵀ`` (J the body Jacobian at ``q_meas − b``, GTSAM order
[ω; v]).  A floor ``sigma_floor`` (rad, m) is added to its diagonal: with fewer
than six joints, or at a singular configuration, ``J Σq Jᵀ`` is rank-deficient.

The gripper frame G is the tool link's frame, or a tool-centre point fixed in it: ``tcp`` is ``L_T_G``
(link → TCP, e.g. the point between the fingertips), and ``FK``, ``J`` above are those of ``L · tcp``.

* :func:`kinematic_pose_factor` — base and offsets known: exactly a
  ``PriorFactorPose3`` on G at ``W_T_Base · FK(q_meas)``.
* :func:`kinematic_base_factor` — joint offsets known, base pose a variable:
  exactly a ``BetweenFactorPose3`` from the base to G with ``FK(q_meas)`` and
  the covariance of :func:`kinematic_noise` (an arm whose mounting is calibrated
  online, as in the two-arm Rubik's cube cell).
* :func:`kinematic_calibration_factor` — base pose (Pose3) and joint offsets
  (Vector of n) are variables: a ``CustomFactor`` with residual
  ``r = Local(W_T_Base · FK(q_meas − b), G)`` and analytic Jacobians.  Its noise
  model is J Σq Jᵀ evaluated once at construction (at ``q_meas − b0``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from manipgraph import se3
from manipgraph import validate as V
from manipgraph.errors import FactorError, MeasurementError
from manipgraph.factors.base import Factor, RobustKind, custom_factor, distinct_keys, noise_model

if TYPE_CHECKING:  # the model is passed in; importing it here would pull torch into every factor import
    from manipgraph.robots.model import RobotModel

KINEMATIC = "kinematic"

DEFAULT_SIGMA_FLOOR = 1e-6  # rad and m


def kinematic_noise(robot: RobotModel, q: np.ndarray, sigma_q: ArrayLike, link: str | None = None,
                    sigma_floor: float = DEFAULT_SIGMA_FLOOR, *, robust: RobustKind | None = None,
                    robust_k: float = 1.345, tcp: gtsam.Pose3 | None = None
                    ) -> tuple[gtsam.Pose3, gtsam.noiseModel.Base]:
    """``(B_T_G, N(0, J Σq Jᵀ + σ_floor² I))`` at q; ``sigma_q`` (n,) sigmas or (n, n) covariance;
    ``robust`` wraps the Gaussian in a kernel, as for every factor; ``tcp`` (``L_T_G``) the tool-centre point
    on ``link`` that G stands for (module docstring)."""
    if not np.isfinite(sigma_floor) or sigma_floor <= 0:
        raise FactorError(f"sigma_floor must be a positive number of rad / m, got {sigma_floor}")
    sigmas = np.asarray(sigma_q, dtype=float)
    sigmas = np.sqrt(np.abs(np.diag(sigmas))) if sigmas.ndim == 2 else sigmas
    V.plausible(sigmas, f"{KINEMATIC}: sigma_q", V.JOINT_SIGMA, FactorError)
    B_T_G, cov = robot.pose_covariance(q, sigma_q, link, check_tcp(tcp))
    return B_T_G, noise_model(covariance=cov + sigma_floor ** 2 * np.eye(6), robust=robust, robust_k=robust_k,
                              field=f"{KINEMATIC} noise")


def check_tcp(tcp: gtsam.Pose3 | None) -> gtsam.Pose3 | None:
    """A tool-centre-point offset ``L_T_G``: None, or a proper Pose3 with a translation plausible on a link (m)."""
    return None if tcp is None else V.pose(tcp, f"{KINEMATIC}: tcp (L_T_G, link → tool-centre point)",
                                           error=FactorError, quantity=V.LOCAL_LENGTH)


def one_reading(robot: RobotModel, q_meas: ArrayLike) -> np.ndarray:
    """One joint reading (n,), validated by the robot model; a batch (B, n) is refused, not truncated."""
    if np.ndim(q_meas) != 1:
        raise MeasurementError(f"q_meas: one joint reading of shape ({robot.n_joints},) per factor, got shape "
                               f"{np.shape(q_meas)}; build one factor per reading")
    return robot.check_joints(q_meas)[0]


def kinematic_pose_factor(G_key: int, robot: RobotModel, q_meas: ArrayLike, sigma_q: ArrayLike, *,
                          W_T_Base: gtsam.Pose3 | None = None, link: str | None = None,
                          sigma_floor: float = DEFAULT_SIGMA_FLOOR, robust: RobustKind | None = None,
                          robust_k: float = 1.345, tcp: gtsam.Pose3 | None = None) -> Factor:
    """Prior on G at ``W_T_Base · FK(q_meas) · tcp`` with noise J Σq Jᵀ (body frame of G)."""
    q = one_reading(robot, q_meas)
    if W_T_Base is not None:
        V.pose(W_T_Base, f"{KINEMATIC}: W_T_Base (the arm base in the world)", error=FactorError)
    B_T_G, noise = kinematic_noise(robot, q, sigma_q, link, sigma_floor, robust=robust, robust_k=robust_k, tcp=tcp)
    W_T_G = B_T_G if W_T_Base is None else W_T_Base.compose(B_T_G)
    return Factor(KINEMATIC, gtsam.PriorFactorPose3(distinct_keys(KINEMATIC, G_key=G_key)[0], W_T_G, noise))


def kinematic_base_factor(G_key: int, base_key: int, B_T_G: gtsam.Pose3, noise: gtsam.noiseModel.Base) -> Factor:
    """Factor between the arm base (Pose3 variable) and the tool pose G: ``G = Base · B_T_G`` up to ``noise``.

    ``(B_T_G, noise)`` is what :func:`kinematic_noise` returns for one joint reading."""
    keys = distinct_keys(KINEMATIC, base_key=base_key, G_key=G_key)
    if not isinstance(B_T_G, gtsam.Pose3) or not isinstance(noise, gtsam.noiseModel.Base):
        raise FactorError(f"{KINEMATIC}: B_T_G must be a gtsam.Pose3 and noise a gtsam noise model "
                          "(both as kinematic_noise returns them)")
    if noise.dim() != 6:
        raise FactorError(f"{KINEMATIC}: noise must be 6-dimensional ([ω; v] of the tool pose), got {noise.dim()}")
    return Factor(KINEMATIC, gtsam.BetweenFactorPose3(keys[0], keys[1], B_T_G, noise))


def kinematic_calibration_factor(G_key: int, base_key: int, offset_key: int, robot: RobotModel,
                                 q_meas: ArrayLike, sigma_q: ArrayLike, *, link: str | None = None,
                                 b0: ArrayLike | None = None, sigma_floor: float = DEFAULT_SIGMA_FLOOR,
                                 robust: RobustKind | None = None, robust_k: float = 1.345,
                                 tcp: gtsam.Pose3 | None = None) -> Factor:
    """Factor on (G: Pose3, W_T_Base: Pose3, b: Vector(n)) for one joint reading.

    Residual ``r = Log((W_T_Base · FK(q_meas − b))⁻¹ · G)`` (6,), Jacobians
    (A = W_T_Base · F, E = A⁻¹ G, Jr⁻¹ = the Logmap derivative at E)::

        ∂r/∂G    = Jr⁻¹
        ∂r/∂Base = −Jr⁻¹ Ad(E⁻¹) Ad(F⁻¹)
        ∂r/∂b    =  Jr⁻¹ Ad(E⁻¹) J_F(q_meas − b)

    ``b0`` (default zeros) is where the noise model's Jacobian is evaluated.
    """
    q = one_reading(robot, q_meas)
    keys = distinct_keys(KINEMATIC, G_key=G_key, base_key=base_key, offset_key=offset_key)
    b0_ = np.zeros(robot.n_joints) if b0 is None else np.asarray(b0, dtype=float)
    if b0_.shape != (robot.n_joints,) or not np.all(np.isfinite(b0_)):
        raise FactorError(f"b0 must be {robot.n_joints} finite joint offsets {list(robot.joint_names)}, "
                          f"got shape {b0_.shape}")
    _, noise = kinematic_noise(robot, robot.check_joints(q - b0_, check_limits=False)[0], sigma_q, link,
                               sigma_floor, robust=robust, robust_k=robust_k, tcp=tcp)

    def evaluate(values: gtsam.Values, want_H: bool):
        return _calibration_error(robot, link, tcp, q, keys, values, want_H)

    return custom_factor(keys, [6, 6, robot.n_joints], noise, evaluate, KINEMATIC)


def joint_offset_prior(offset_key: int, sigma_b: ArrayLike, n: int, mean: ArrayLike | None = None
                       ) -> Factor:
    """Prior N(mean, diag σ_b²) on the joint-offset vector b (rad / m), mean zeros by default."""
    mu = np.zeros(n) if mean is None else np.asarray(mean, dtype=float)
    if mu.shape != (n,) or not np.all(np.isfinite(mu)):
        raise FactorError(f"joint_offset_prior needs a finite mean of shape ({n},), got shape {mu.shape}")
    noise = noise_model(sigmas=sigma_b, dim=n, field="joint_offset_prior sigma_b")
    return Factor(KINEMATIC, gtsam.PriorFactorVector(distinct_keys(KINEMATIC, offset_key=offset_key)[0], mu, noise))


def _calibration_error(robot: RobotModel, link: str | None, tcp: gtsam.Pose3 | None, q_meas: np.ndarray,
                       keys: list[int], values: gtsam.Values, want_H: bool):
    G_key, base_key, offset_key = keys
    G = values.atPose3(G_key)
    W_T_Base = values.atPose3(base_key)
    b = np.asarray(values.atVector(offset_key), dtype=float)
    if b.shape != q_meas.shape:
        raise FactorError(f"joint-offset variable {gtsam.DefaultKeyFormatter(offset_key)} has {b.size} entries, "
                          f"robot '{robot.name}' has {q_meas.size} joints")
    F, J_F = robot.jacobian(q_meas - b, link, tcp, check_limits=False)
    E = W_T_Base.compose(F).between(G)
    r = se3.logmap(E)
    if not want_H:
        return r, None
    Jr_inv = np.asarray(gtsam.Pose3.LogmapDerivative(E))
    Jr_inv_Ad = Jr_inv @ se3.adjoint(E.inverse())
    return r, [Jr_inv, -Jr_inv_Ad @ se3.adjoint(F.inverse()), Jr_inv_Ad @ J_F]
