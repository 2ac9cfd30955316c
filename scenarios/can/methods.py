"""The can-pose estimators compared on the same trials (Tiago GelSight thesis, §4.3).

* :func:`image` — the vision pipeline's estimate alone (the thesis's GDR-Net pose).
* :func:`seed_icp` — the thesis's method, eq. 4.7: open3d point-to-point ICP
  (§4.3.2: closest points, SVD) of the GelSight cloud placed by proprioception
  (origin) against the can's point cloud at the image pose (target), the inverse
  of the ICP transformation applied to the image pose:
  ``T_visuotactile = T_base→image · T_ICP⁻¹``.  As in the thesis the ICP sees
  the whole can cloud, caps included, with no degeneracy handling — which is
  why it drifts along and about the can axis and can snap a patch near the rim
  onto a cap.  (The library's :class:`~manipgraph.frontends.icp.IcpRegistration`
  resets unobserved directions and refines on the exact SDF; it is deliberately
  not used here, so the baseline is the thesis's.)  ``seed_icp_height_filter``
  is the same method on a grasp planned within ±20 mm of the middle (§4.3.5).
* :func:`graph` — one factor graph: the image detection as a vision-pose factor
  with its covariance (eq. 4.4's uniform error as a Gaussian of the same
  variance), each pad's proprioceptive pose as a prior with eq. 4.5's covariance
  carried to the pad frame, and each GelSight patch as a dense tactile-patch
  factor against the can's exact SDF (lateral surface and caps) with per-point
  IRLS weights — the thesis's future work ("a confidence rate for each degree of
  freedom", "a second tactile sensor on the other finger") in one solve.
  Directions no patch observes (yaw about the axis, height along it) keep the
  image's value up to second order, because the patch factor has no gradient
  there — except that a patch reaching the rim bounds the height.
"""

from __future__ import annotations

from functools import lru_cache

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from manipgraph import se3
from manipgraph.estimators.estimate import Estimate
from manipgraph.graph import Graph
from manipgraph.records import PoseDetection, TactilePatch
from manipgraph.scenarios.can.config import CanConfig
from manipgraph.scenarios.can.world import W_T_C, Observations, can_model
from manipgraph.scenarios.config import ObjectSpec
from manipgraph.tracking.graph import Observation, Touch, build, estimate

CAMERA_SIGMA = 1e-6  # m / rad: the camera extrinsic is known (the thesis neglects its error)
_MIN_SIGMA = 1e-6  # floor of a configured zero error, so every covariance stays positive definite


def uniform_covariance(translation: float, rotation: float) -> np.ndarray:
    """6×6 [ω; v] covariance of a uniform error ``U(±a)`` per axis: variance a²/3."""
    s = np.maximum(np.array([rotation] * 3 + [translation] * 3) / np.sqrt(3.0), _MIN_SIGMA)
    return np.diag(s ** 2)


def sensor_covariance(config: CanConfig, W_T_I: gtsam.Pose3, W_T_S: gtsam.Pose3) -> np.ndarray:
    """Covariance (pad body frame) of a proprioceptive pad pose.

    Eq. 4.5 draws the error in the can frame: ``W_T_S = W_T_O · Exp(ξ) · SS_T_S
    = W_T_O · SS_T_S · Exp(Ad(S_T_SS) ξ)``, so ``Σ_S = Ad(S_T_SS) Σ_ξ Ad(S_T_SS)ᵀ``;
    the pad's pose on the can, ``S_T_SS``, is taken from the image estimate.
    """
    Ad = se3.adjoint(W_T_S.between(W_T_I))
    return Ad @ uniform_covariance(config.support.translation, config.support.rotation) @ Ad.T


def image(config: CanConfig, obs: Observations) -> gtsam.Pose3:
    """The image pose estimate, unchanged."""
    return obs.W_T_I


@lru_cache(maxsize=2)
def _can_cloud(spec: ObjectSpec, n_points: int):
    from manipgraph.frontends.icp import model_cloud

    return model_cloud(can_model(spec), n_points, seed=0)


def seed_icp(config: CanConfig, obs: Observations) -> gtsam.Pose3:
    """Eq. 4.7 on the first pad; the image pose when the pad has no contact."""
    import open3d as o3d

    touch = obs.touches[0]
    if touch.patch is None:
        return obs.W_T_I
    # The sensor cloud in the image can's frame I: there the target is the model cloud itself.
    p_I = se3.inverse_transform_points(obs.W_T_I, se3.transform_points(touch.W_T_S, touch.patch.p_S))
    reg = o3d.pipelines.registration
    s = config.seed_icp
    result = reg.registration_icp(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p_I)),
                                  _can_cloud(config.object, s.model_points), s.max_correspondence_distance, np.eye(4),
                                  reg.TransformationEstimationPointToPoint(),
                                  reg.ICPConvergenceCriteria(1e-6, 1e-6, s.max_iterations))
    I_T_icp = se3.from_matrix(result.transformation)  # moves the sensor cloud onto the image can
    return obs.W_T_I.compose(I_T_icp.inverse())


def observation(config: CanConfig, obs: Observations, pads: int, stamp: float = 0.0) -> Observation:
    """The trial as one tracking step: the image detection in the camera frame and the first ``pads`` pads in
    contact, each with its proprioceptive pose and eq. 4.5's covariance carried to the pad frame.

    With ``second_sensor_error='shared'`` both pads hang off one pad-pose body (the second through the known
    finger geometry, its ``mount``); otherwise each pad is its own body with its own prior.
    """
    g = config.graph
    shared = config.placement.second_sensor_error == "shared"
    first = obs.touches[0].W_T_S
    touches = []
    for i, touch in enumerate(obs.touches[:pads]):
        if touch.patch is None:
            continue
        prior = first if shared else touch.W_T_S
        touches.append(Touch(prior, sensor_covariance(config, obs.W_T_I, prior),
                             TactilePatch(touch.patch.p_S, _patch_sigma(g.patch_sigma, touch.patch.sigma),
                                         touch.patch.sensor),
                             body=0 if shared else i, mount=first.between(touch.W_T_S) if shared else gtsam.Pose3(),
                             point_kernel=None if g.point_kernel == "none" else g.point_kernel, point_k=g.point_k))
    detection = PoseDetection(W_T_C.between(obs.W_T_I),
                              uniform_covariance(config.image.translation, config.image.rotation), stamp=stamp)
    return Observation(stamp, W_T_C, detection, tuple(touches), camera_sigma=CAMERA_SIGMA)


def graph(config: CanConfig, obs: Observations, pads: int = 1) -> gtsam.Pose3:
    """The factor-graph estimate ``W_T_O`` of :func:`graph_estimate`."""
    return graph_estimate(config, obs, pads).pose(X(0))


def graph_estimate(config: CanConfig, obs: Observations, pads: int = 1) -> Estimate:
    """The factor-graph estimate from the image pose and the first ``pads`` GelSight patches (``X(0)``: the can).

    The tracking graph of :mod:`manipgraph.tracking.graph` on the trial as one step, solved in two stages:
    the patches are first fitted to the can's lateral surface alone, then to the full can, caps included
    (``initial_fit='lateral_surface'``): from the image pose a patch near the rim can lie closer to a cap
    than to the side wall, and the full can's SDF would pull it onto the cap — the thesis's 90° failure
    (§4.3.3); the final solve adds what the rim says about the height.  A recording of the trial exported by
    :mod:`.export` and read back by ``manipgraph track`` runs exactly this.  With an online ``estimator.kind``
    the estimator takes the trial as one tracking step from the same lateral-surface fit.
    """
    return estimate(can_model(config.object), [observation(config, obs, pads)], estimator=config.estimator,
                    initial_fit="lateral_surface")


def build_graph(config: CanConfig, obs: Observations, pads: int, model) -> Graph:
    """The trial's tracking graph against ``model`` (vision pose, pad-pose priors, one tactile-patch factor
    per pad in contact)."""
    return build(model, [observation(config, obs, pads)])


def _patch_sigma(configured: float | None, sensor: float) -> float:
    """The patch σ of the sensor model (docs/tactile-noise.md), raised to ``graph.patch_sigma`` when one is set."""
    return sensor if configured is None else max(configured, sensor)
