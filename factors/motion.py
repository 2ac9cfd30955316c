"""Motion factors between manipulation steps: a held object (grasp / slip) and a regrasp or handover.

**Grasp / slip** (pre-touch Rubik's cube thesis: the cube is assumed rigidly held
between turns; Tiago GelSight thesis: the in-hand pose is what the tactile
sensor refines).  While the object is held, its pose in the holding gripper
``G_T_O = W_T_G⁻¹ W_T_O`` stays constant up to slip:

    r = Local(H_t, H_{t+1}) = Log(H_t⁻¹ H_{t+1}),   H = G⁻¹ X,

over the keys ``X(t), X(t+1), G(t), G(t+1)`` with a 6×6 slip covariance in the
in-hand body frame ([ω; v], right perturbation of ``H_t``).  With
``E = H_t⁻¹ H_{t+1}`` and ``J⁻¹ = LogmapDerivative(E)`` the Jacobians for right
perturbations of each pose are

    ∂r/∂X_t = −J⁻¹ Ad(E⁻¹),   ∂r/∂X_{t+1} = J⁻¹,
    ∂r/∂G_t =  J⁻¹ Ad(H_{t+1}⁻¹),   ∂r/∂G_{t+1} = −J⁻¹ Ad(H_{t+1}⁻¹),

(derived from ``X Exp(δ) = …`` and ``Exp(a) T = T Exp(Ad(T⁻¹) a)``; checked
numerically in ``tests/factors/test_motion.py``).

**Regrasp / handover** (pre-touch Rubik's cube thesis, the regrasp error the
dead-reckoning baseline accumulates): the object moves only by the regrasp
disturbance, ``X(t+1) = X(t) Exp(ξ)`` with ξ ~ N(0, Σ) — exactly GTSAM's
``BetweenFactorPose3`` with an identity measurement.  When the disturbance is
specified in the new gripper's frame (the gripper that takes the object),
pass the nominal in-hand pose ``G_T_O`` and Σ is carried to the object frame
with ``Ad(G_T_O⁻¹)``.

**New grasp at a nominal in-hand pose** (the in-hand pose thesis: a grasp
planner puts the object at a planned pose in the hand): after the gripper lets
go and grasps again at a planned ``G_T_O``, what is known is the new in-hand
pose, not the object's world pose — the gripper carries it wherever the arm
goes.  The factor on ``G(t), X(t)`` is

    r = Local(G_T_O, G⁻¹X),

exactly GTSAM's ``BetweenFactorPose3(G, X, G_T_O)``, with the disturbance
given in the gripper's frame and carried to the object frame with
``Ad(G_T_O⁻¹)`` as for the regrasp.  It is the model of a regrasp whose object
does not stay where it was (``sim.scene.GraspScene.regrasp``); the regrasp /
handover factor above is the model of one where it does.
"""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np

from manipgraph import se3
from manipgraph import validate as V
from manipgraph.errors import FactorError
from manipgraph.factors.base import Factor, RobustKind, custom_factor, distinct_keys, noise_model

GRASP_SLIP = "grasp_slip"
REGRASP = "regrasp"
GRASP_PRIOR = "grasp_prior"


def grasp_slip(X_key: int, X_next_key: int, G_key: int, G_next_key: int, *,
               sigmas: Sequence[float] | np.ndarray | None = None, covariance: np.ndarray | None = None,
               robust: RobustKind | None = None, robust_k: float = 1.345) -> Factor:
    """The in-hand pose ``G⁻¹X`` is constant from step t to t+1 up to slip noise.

    ``sigmas`` (6, [ω; v], radians and metres) or ``covariance`` (6×6) is the
    slip per step, in the in-hand body frame.
    """
    keys = distinct_keys(GRASP_SLIP, X_key=X_key, X_next_key=X_next_key, G_key=G_key, G_next_key=G_next_key)
    gaussian = noise_model(sigmas=sigmas, covariance=covariance, dim=se3.POSE_DIM, field=f"{GRASP_SLIP}: noise")
    V.covariance(gaussian.covariance(), f"{GRASP_SLIP}: slip", se3.POSE_DIM, (V.SLIP_SIGMA_R, V.SLIP_SIGMA_T),
                 error=FactorError)
    noise = noise_model(sigmas=sigmas, covariance=covariance, dim=se3.POSE_DIM, robust=robust, robust_k=robust_k,
                        field=f"{GRASP_SLIP}: noise")

    def evaluate(values: gtsam.Values, want_H: bool):
        W_T_O, W_T_O_next, W_T_G, W_T_G_next = (values.atPose3(k) for k in keys)
        G_T_O = W_T_G.between(W_T_O)
        G_T_O_next = W_T_G_next.between(W_T_O_next)
        E = G_T_O.between(G_T_O_next)
        r = gtsam.Pose3.Logmap(E)
        if not want_H:
            return r, None
        J_log = gtsam.Pose3.LogmapDerivative(E)
        J_next = J_log @ se3.adjoint(G_T_O_next.inverse())
        return r, [-J_log @ se3.adjoint(E.inverse()), J_log, J_next, -J_next]

    return custom_factor(keys, [se3.POSE_DIM] * 4, noise, evaluate, GRASP_SLIP)


def regrasp(X_key: int, X_next_key: int, *, sigmas: Sequence[float] | np.ndarray | None = None,
            covariance: np.ndarray | None = None, G_T_O: gtsam.Pose3 | None = None,
            robust: RobustKind | None = None, robust_k: float = 1.345) -> Factor:
    """The object moves from step t to t+1 only by the regrasp disturbance (6, [ω; v]).

    Without ``G_T_O`` the disturbance ``sigmas``/``covariance`` is in the object
    body frame; with the nominal in-hand pose ``G_T_O`` it is in the new
    gripper's frame and is carried to the object frame.
    """
    keys = distinct_keys(REGRASP, X_key=X_key, X_next_key=X_next_key)
    field = f"{REGRASP}: noise"
    if G_T_O is None:
        noise = noise_model(sigmas=sigmas, covariance=covariance, dim=se3.POSE_DIM, robust=robust,
                            robust_k=robust_k, field=field)
    else:
        noise = _in_gripper_noise(REGRASP, G_T_O, sigmas, covariance, robust, robust_k)
    return Factor(REGRASP, gtsam.BetweenFactorPose3(keys[0], keys[1], gtsam.Pose3(), noise))


def grasp_prior(G_key: int, X_key: int, G_T_O: gtsam.Pose3, *, sigmas: Sequence[float] | np.ndarray | None = None,
                covariance: np.ndarray | None = None, robust: RobustKind | None = None,
                robust_k: float = 1.345) -> Factor:
    """The in-hand pose ``G⁻¹X`` is the nominal ``G_T_O`` up to the grasp's disturbance (6, [ω; v], in the
    gripper's frame): the factor of a new grasp at a planned pose (module docstring)."""
    keys = distinct_keys(GRASP_PRIOR, G_key=G_key, X_key=X_key)
    noise = _in_gripper_noise(GRASP_PRIOR, G_T_O, sigmas, covariance, robust, robust_k)
    return Factor(GRASP_PRIOR, gtsam.BetweenFactorPose3(keys[0], keys[1], G_T_O, noise))


def _in_gripper_noise(family: str, G_T_O, sigmas, covariance, robust: RobustKind | None,
                      robust_k: float) -> gtsam.noiseModel.Base:
    """A disturbance given in the gripper's frame, carried to the object's body frame with ``Ad(G_T_O⁻¹)``."""
    field = f"{family}: noise"
    if not isinstance(G_T_O, gtsam.Pose3) or not np.all(np.isfinite(G_T_O.matrix())):
        raise FactorError(f"{family}: G_T_O must be a finite gtsam.Pose3 (the nominal in-hand pose), got {G_T_O!r}")
    cov_G = np.asarray(noise_model(sigmas=sigmas, covariance=covariance, dim=se3.POSE_DIM, field=field).covariance())
    Ad = se3.adjoint(G_T_O.inverse())
    return noise_model(covariance=Ad @ cov_G @ Ad.T, robust=robust, robust_k=robust_k, field=field)
