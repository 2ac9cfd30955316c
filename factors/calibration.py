"""Calibration touch: a touched centroid against the seen one corrects the camera extrinsic C.

RGB-D/proximity thesis, §4.1 and Algorithm 1 (scene calibration).  The robot
touches a cube and gets its centre ``p_W`` in the robot frame (the centre of
mass of the four touched face points); the camera saw the same cube's point
cloud centroid ``p_C``.  The thesis closes the loop with a translation
(1–2 cubes) or an SVD rigid fit (≥ 3 cubes) so that ``W_T_C · p_C ≈ p_W``, and
attributes its remaining 0.49 cm to the seen centroid being biased toward the
visible faces.

As a factor, ``W_T_C · p_C − p_W`` has a covariance ``R_WC Σ_C R_WCᵀ + Σ_W``
that moves with the camera rotation, which a fixed GTSAM noise model cannot
hold.  The factor therefore carries the touched object as a variable
(``target``) and stacks the two exact residuals with the records' own
covariances (block diagonal, 6×6):

    r = [ W_T_C⁻¹ ĉ_W − p_C ;  o_W − p_W ]

where ``o_W`` is the object centre and ``ĉ_W`` where the camera's centroid
should be.  At the optimum ``W_T_C · p_C = ĉ_W`` and ``o_W = p_W``, the
thesis's condition.  ``target`` is

* a **Point3** key (no ``model``): the centroid itself, ``ĉ_W = o_W = L`` — the
  thesis's assumption that the seen centroid is the object centre;
* a **Pose3** key X with the object ``model``: ``o_W = t(W_T_O)`` and ``ĉ_W =
  W_T_O c_O`` with ``c_O`` the centroid of the model samples visible from the
  camera (:class:`manipgraph.factors.vision.VisibleSurface`), so the
  visible-side bias is modelled rather than absorbed into C.  The touch
  observes the cube's position only: constrain its orientation separately
  (the thesis aligns its cubes with the robot axes — a rotation prior).

Each cube gives three constraints on C net of its own variable, so three
non-collinear cubes fix all six degrees of freedom, as the SVD fit needs.
"""

from __future__ import annotations

import gtsam
import numpy as np
from scipy.linalg import block_diag

from manipgraph import se3
from manipgraph.factors.base import Factor, RobustKind, check_record, custom_factor, distinct_keys, noise_model
from manipgraph.factors.vision import DEFAULT_SAMPLES, VisibleSurface, check_centroid
from manipgraph.records import CentroidObservation, TouchedCentroid

CALIBRATION_TOUCH = "calibration_touch"


def calibration_touch(C_key: int, target_key: int, touched: TouchedCentroid, seen: CentroidObservation, *, model=None,
                      n_samples: int = DEFAULT_SAMPLES, seed: int = 0, robust: RobustKind | None = None,
                      robust_k: float = 1.345) -> Factor:
    """A touched centroid ``touched.p_W`` and the seen centroid ``seen.p_C`` of the same object.

    ``target`` is a Point3 centroid key when ``model`` is None, else the object
    pose key X (``n_samples`` surface samples of ``model``, ``seed``).
    """
    keys = distinct_keys(CALIBRATION_TOUCH, C_key=C_key, target_key=target_key)
    check_record(touched, TouchedCentroid, CALIBRATION_TOUCH, "touched")
    check_centroid(seen, CALIBRATION_TOUCH)
    noise = noise_model(covariance=block_diag(seen.covariance, touched.covariance), dim=6, robust=robust,
                        robust_k=robust_k, field=f"{CALIBRATION_TOUCH}: seen/touched covariance")
    p_C, p_W = seen.p_C, touched.p_W

    if model is None:
        def evaluate(values: gtsam.Values, want_H: bool):
            W_T_C, L_W = values.atPose3(keys[0]), values.atPoint3(keys[1])
            r = np.empty(6)
            r[3:] = L_W - p_W
            if not want_H:
                r[:3] = se3.inverse_transform_points(W_T_C, L_W[None])[0] - p_C
                return r, None
            q_C, J_q = se3.inverse_transform_points(W_T_C, L_W[None], jacobian=True)
            r[:3] = q_C[0] - p_C
            H_C, H_L = np.zeros((6, 6)), np.zeros((6, 3))
            H_C[:3] = J_q[0]
            H_L[:3], H_L[3:] = se3.rotation(W_T_C).T, np.eye(3)
            return r, [H_C, H_L]

        return custom_factor(keys, [se3.POSE_DIM, 3], noise, evaluate, CALIBRATION_TOUCH)

    surface = VisibleSurface(model, n_samples, seed, CALIBRATION_TOUCH)

    def evaluate(values: gtsam.Values, want_H: bool):
        W_T_C, W_T_O = values.atPose3(keys[0]), values.atPose3(keys[1])
        pred, Hs = surface.predict_centroid(W_T_C, W_T_O, keys, want_H)
        r = np.concatenate([pred - p_C, se3.translation(W_T_O) - p_W])
        if not want_H:
            return r, None
        H_C, H_X = np.zeros((6, 6)), np.zeros((6, 6))
        H_C[:3], H_X[:3] = Hs
        H_X[3:, se3.TRANS] = se3.rotation(W_T_O)
        return r, [H_C, H_X]

    return custom_factor(keys, [se3.POSE_DIM, se3.POSE_DIM], noise, evaluate, CALIBRATION_TOUCH)
