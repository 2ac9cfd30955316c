"""Camera factors between the camera extrinsic ``W_T_C`` (key C) and the object pose ``W_T_O`` (key X).

**Vision pose** (Tiago GelSight thesis: GDR-Net poses; pre-touch Rubik's cube
thesis: Kinect detections).  A detection ``C_T_O`` with its 6×6 body-frame
covariance is exactly GTSAM's ``BetweenFactorPose3(C, X, C_T_O)``:
``r = Log(C_T_O⁻¹ · W_T_C⁻¹ W_T_O)``.  With the extrinsic known
(:func:`vision_pose_known`) the same residual is a prior on X at ``W_T_C · C_T_O``
with the same body-frame covariance: no camera variable, which a long recording
would otherwise tie every step to.

**Vision centroid** (RGB-D/proximity thesis, §2.4 and §4.1).  An RGB-D
pipeline publishes the centre of mass of the object's segmented point cloud.
That cloud holds only the surfaces the camera sees — at most three faces of a
cube — so the published centroid is biased toward the camera (the thesis
reports ~0.5 cm on its 2.5 cm cubes).  The factor therefore predicts the
centroid of the model's *visible* surface samples rather than the object
origin:

    c_O = mean{ p_i : p_i visible from the camera centre  W_T_O⁻¹ t_WC },
    r   = W_T_C⁻¹ W_T_O c_O − p_C.

The visible set is recomputed from the current poses at every evaluation (so
at every linearization) and is held constant in the Jacobian, which is then
that of a point fixed in O seen from C (:func:`manipgraph.se3.relative_points`).
A change of the visible set moves ``c_O`` by a step, which Gauss–Newton and
LM absorb at the next linearization.

:class:`VisibleSurface` — model samples plus their visibility — is shared by
the silhouette and calibration-touch factors.
"""

from __future__ import annotations

import gtsam
import numpy as np

from manipgraph import se3
from manipgraph.errors import FactorError, ModelError
from manipgraph.factors.base import Factor, RobustKind, check_record, custom_factor, distinct_keys, noise_model
from manipgraph.records import CentroidObservation, PoseDetection

VISION_POSE = "vision_pose"
VISION_CENTROID = "vision_centroid"
DEFAULT_SAMPLES = 2000


class VisibleSurface:
    """``n`` surface samples ``points_O`` / ``normals_O`` of an object model and their visibility from a camera.

    ``model`` follows the :mod:`manipgraph.objects` contract
    (``surface_samples(n, seed)``, ``visible(camera_p_O, points, normals)``).
    """

    def __init__(self, model, n_samples: int, seed: int, family: str):
        for method in ("surface_samples", "visible"):
            if not callable(getattr(model, method, None)):
                raise ModelError(f"{family}: model must be a manipgraph ObjectModel with surface_samples() and "
                                 f"visible(), got {type(model).__name__}; use manipgraph.objects.get(name)")
        if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) or n_samples < 1:
            raise FactorError(f"{family}: n_samples must be a positive int, got {n_samples!r}")
        points, normals = model.surface_samples(int(n_samples), seed)
        self.points_O = np.ascontiguousarray(points, dtype=float)
        self.normals_O = np.ascontiguousarray(normals, dtype=float)
        if self.points_O.shape != (n_samples, 3) or self.normals_O.shape != (n_samples, 3):
            raise ModelError(f"{family}: model.surface_samples({n_samples}) returned shapes {self.points_O.shape} "
                             f"and {self.normals_O.shape}; expected ({n_samples}, 3) twice")
        self.model = model
        self.family = family

    def __len__(self) -> int:
        return self.points_O.shape[0]

    def mask(self, camera_p_O: np.ndarray) -> np.ndarray:
        """Boolean (n,): which samples the camera centre ``camera_p_O`` (object frame) sees."""
        return np.asarray(self.model.visible(camera_p_O, self.points_O, self.normals_O), dtype=bool)

    def checked_mask(self, camera_p_O: np.ndarray, keys) -> np.ndarray:
        """:meth:`mask`, refusing a pose at which the camera sees no sample (inside or at the object)."""
        mask = self.mask(camera_p_O)
        if not mask.any():
            raise FactorError(f"{self.family}: no model point is visible from the camera at "
                              f"{np.round(camera_p_O, 4).tolist()} m (object frame) for keys "
                              f"{[gtsam.DefaultKeyFormatter(k) for k in keys]}; the camera is inside or at the object "
                              "at this estimate — initialise C and X so that the camera looks at the object")
        return mask

    def centroid(self, camera_p_O: np.ndarray, keys) -> np.ndarray:
        """Centroid (3,) in frame O of the samples visible from ``camera_p_O``."""
        return self.points_O[self.checked_mask(camera_p_O, keys)].mean(axis=0)

    def predict_centroid(self, W_T_C: gtsam.Pose3, W_T_O: gtsam.Pose3, keys, want_H: bool):
        """The visible centroid in the camera frame ``W_T_C⁻¹ W_T_O c_O`` (3,) and, when ``want_H``, its
        Jacobians ``[∂/∂C, ∂/∂X]`` (3×6 each) with the visible set held constant."""
        c_O = self.centroid(camera_in_object(W_T_C, W_T_O), keys)[None]
        if not want_H:
            return se3.relative_points(W_T_O, W_T_C, c_O)[0], None
        pred, J_X, J_C = se3.relative_points(W_T_O, W_T_C, c_O, jacobian=True)
        return pred[0], [J_C[0], J_X[0]]


def camera_in_object(W_T_C: gtsam.Pose3, W_T_O: gtsam.Pose3) -> np.ndarray:
    """The camera centre in the object frame, ``W_T_O⁻¹ t_WC`` (3,)."""
    return np.asarray(W_T_O.transformTo(W_T_C.translation()), dtype=float)


def vision_pose(C_key: int, X_key: int, detection: PoseDetection, *, robust: RobustKind | None = None,
                robust_k: float = 1.345) -> Factor:
    """A camera-frame pose detection ``C_T_O`` between the camera extrinsic C and the object X."""
    keys = distinct_keys(VISION_POSE, C_key=C_key, X_key=X_key)
    check_record(detection, PoseDetection, VISION_POSE, "detection")
    noise = noise_model(covariance=detection.covariance, dim=se3.POSE_DIM, robust=robust, robust_k=robust_k,
                        field=f"{VISION_POSE}: detection.covariance")
    return Factor(VISION_POSE, gtsam.BetweenFactorPose3(keys[0], keys[1], detection.C_T_O, noise))


def vision_pose_known(X_key: int, W_T_C: gtsam.Pose3, detection: PoseDetection, *,
                      robust: RobustKind | None = None, robust_k: float = 1.345) -> Factor:
    """A detection ``C_T_O`` by a camera at the known pose ``W_T_C``: a prior on X at ``W_T_C · C_T_O``."""
    check_record(detection, PoseDetection, VISION_POSE, "detection")
    if not isinstance(W_T_C, gtsam.Pose3):
        raise FactorError(f"{VISION_POSE}: W_T_C must be a gtsam.Pose3, got {type(W_T_C).__name__}")
    noise = noise_model(covariance=detection.covariance, dim=se3.POSE_DIM, robust=robust, robust_k=robust_k,
                        field=f"{VISION_POSE}: detection.covariance")
    return Factor(VISION_POSE, gtsam.PriorFactorPose3(X_key, W_T_C.compose(detection.C_T_O), noise))


def vision_centroid(C_key: int, X_key: int, observation: CentroidObservation, model, *,
                    n_samples: int = DEFAULT_SAMPLES,
                    seed: int = 0, robust: RobustKind | None = None, robust_k: float = 1.345) -> Factor:
    """The centroid ``p_C`` of the object points the camera sees, predicted from the visible model samples.

    ``n_samples`` surface samples (``seed``) of ``model`` represent the surface;
    the camera frame looks along +z, so ``p_C`` must lie in front of it.
    """
    keys = distinct_keys(VISION_CENTROID, C_key=C_key, X_key=X_key)
    check_centroid(observation, VISION_CENTROID)
    surface = VisibleSurface(model, n_samples, seed, VISION_CENTROID)
    noise = noise_model(covariance=observation.covariance, dim=3, robust=robust, robust_k=robust_k,
                        field=f"{VISION_CENTROID}: observation.covariance")
    p_C = observation.p_C

    def evaluate(values: gtsam.Values, want_H: bool):
        pred, Hs = surface.predict_centroid(values.atPose3(keys[0]), values.atPose3(keys[1]), keys, want_H)
        return pred - p_C, Hs

    return custom_factor(keys, [se3.POSE_DIM, se3.POSE_DIM], noise, evaluate, VISION_CENTROID)


def check_centroid(observation, family: str) -> CentroidObservation:
    """A validated :class:`CentroidObservation` that lies in front of the camera (z > 0)."""
    check_record(observation, CentroidObservation, family, "observation")
    if observation.p_C[2] <= 0.0:
        raise FactorError(f"{family}: observation.p_C has z = {observation.p_C[2]:.4g} m ≤ 0: a centroid the camera "
                          "sees lies in front of it (camera frame z forward); check the frame of p_C")
    return observation
