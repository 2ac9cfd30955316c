"""The two corrections of the camera extrinsic compared on the same trials (RGB-D/proximity thesis, §4.1).

* :func:`seed_translation_svd` — the thesis's update (Algorithm 1,
  ``calibrate_scene``): with fewer than three touched cubes the average
  translation from the seen centroids ``{C_o}`` to the touched ones ``{C_f}``,
  otherwise the least-squares rigid transform by SVD (Kabsch/Umeyama without
  scale, :func:`rigid_fit`); either is applied on the left, ``T_c ← [R, t] T_c``.
* :class:`GraphCalibration` — the extrinsic ``W_T_C`` (key C) as a variable of a
  pose graph with every cube's pose ``X(i)``:

  - a prior on C from the calibration's error model (AR tag: ~3 cm, ≤ 15°);
  - per cube, the placement it is known to have: resting flat on the table
    (roll, pitch, centre height) and aligned with the robot axes up to the
    placement yaw (the thesis gives its cubes "identical orientations");
  - per cube, its orientation seen in the cloud: the feature matcher (FPFH +
    RANSAC, ICP-refined with its covariance) as a vision-pose factor whose
    translation is left free (the same cloud's position is the centroid's),
    gated against the believed camera (a matcher failure is left out);
  - per cube, the vision-centroid factor: the visible-side bias modelled from
    the visible model samples;
  - per touched cube, its four contacts as tactile-contact factors on the pose
    of the gripper at each closing (key G, prior from the arm's kinematics, and
    along the closing axis the push of the centring error): a contact on a face
    observes the cube only across that face, so where along the face the finger
    landed — which Algorithm 1's ``COM(P0–P3)`` averages in — does not matter,
    and neither does the height the descent stopped at.

  The cubes' orientations fix the camera rotation without any touch; the touches
  then fix the rest, each weighted by its covariance.  A touched solve starts
  from the no-touch solution shifted by the thesis's translation update, and is
  solved by the configured estimator (``estimator``; Dogleg by default: the contacts are stiff (0.2 mm) and may
  sit at a face's edge, where LM's damping cannot shorten an overshooting step enough).  The calibration-touch
  factor (seen vs touched centroid) is not used: it would take the touch as
  Algorithm 1's centroid, whose along-face error is the seed's floor.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import C, G, X

from manipgraph import se3
from manipgraph.errors import EstimationError, MeasurementError
from manipgraph.estimator_config import EstimatorConfig
from manipgraph.estimators import BatchSmoother
from manipgraph.estimators.config import solve
from manipgraph.estimators.estimate import Estimate
from manipgraph.factors.base import noise_model
from manipgraph.factors.tactile_contact import tactile_contact
from manipgraph.factors.vision import vision_centroid, vision_pose
from manipgraph.frontends.matcher import FeatureMatcher
from manipgraph.graph import Graph
from manipgraph.records import CentroidObservation, ContactPoints, PoseDetection
from manipgraph.scenarios.calibration.world import S6, S14, Touch, gripper

FREE_TRANSLATION = 1.0  # m: σ of the vision pose's translation, left to the centroid factor of the same cloud
FLAT_SIGMA = 1e-3  # rad: roll / pitch of a cube resting on a face of the table
FREE_XY = 10.0  # m: σ of the placement prior across the table (the table says nothing about x, y)
HAND_ROT_SIGMA = 1e-3  # rad: orientation error of the hand as the arm's kinematics report it
NORMAL_RADIUS = 0.004  # m: neighbourhood of the cloud's normal estimate (about two pixels at 1 m)
MIN_INCIDENCE_COS = 0.2  # floor of cos θ in the area weights (grazing pixels are few and noisy)


# --------------------------------------------------------------------------- the thesis's update
def translation_update(C_o: np.ndarray, C_f: np.ndarray) -> gtsam.Pose3:
    """``[I, ave(C_f − C_o)]`` (Algorithm 1, lines 27–28) for (k, 3) seen and touched centroids, k ≥ 1."""
    C_o, C_f = _pairs(C_o, C_f, 1)
    return gtsam.Pose3(gtsam.Rot3(), (C_f - C_o).mean(axis=0))


def rigid_fit(C_o: np.ndarray, C_f: np.ndarray) -> gtsam.Pose3:
    """``[R, t]`` minimising ``Σ‖R C_o,i + t − C_f,i‖²`` (Algorithm 1, line 30: SVD, Kabsch/Umeyama, no scale).

    Needs k ≥ 3 non-collinear pairs; a reflection is never returned (the sign of
    the smallest singular direction is flipped when det < 0).
    """
    C_o, C_f = _pairs(C_o, C_f, 3)
    mu_o, mu_f = C_o.mean(axis=0), C_f.mean(axis=0)
    H = (C_o - mu_o).T @ (C_f - mu_f)
    U, s, Vt = np.linalg.svd(H)
    if s[1] < 1e-9 * max(s[0], 1e-300):
        raise MeasurementError("rigid_fit: the centroids are collinear (or coincide); the rotation about their "
                               "line is undetermined — touch a cube off that line")
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return se3.pose(R, mu_f - R @ mu_o)


def seed_correction(C_o: np.ndarray, C_f: np.ndarray) -> gtsam.Pose3:
    """The world-frame correction of ``calibrate_scene``: identity (k = 0), translation (k < 3), SVD (k ≥ 3)."""
    k = len(C_o)
    if k == 0:
        return gtsam.Pose3()
    return translation_update(C_o, C_f) if k < 3 else rigid_fit(C_o, C_f)


def seed_translation_svd(W_T_C_believed: gtsam.Pose3, seen_p_C: np.ndarray, touched_p_W: np.ndarray) -> gtsam.Pose3:
    """The corrected extrinsic ``[R, t] · T_c`` from the touched cubes' seen (camera frame) and touched centroids."""
    C_o = se3.transform_points(W_T_C_believed, np.asarray(seen_p_C, dtype=float).reshape(-1, 3))
    return seed_correction(C_o, np.asarray(touched_p_W, dtype=float).reshape(-1, 3)).compose(W_T_C_believed)


def _pairs(C_o, C_f, minimum: int) -> tuple[np.ndarray, np.ndarray]:
    C_o, C_f = np.asarray(C_o, dtype=float), np.asarray(C_f, dtype=float)
    if C_o.ndim != 2 or C_o.shape[1] != 3 or C_o.shape != C_f.shape:
        raise MeasurementError(f"C_o and C_f must both be (k, 3) centroids, got {C_o.shape} and {C_f.shape}")
    if len(C_o) < minimum:
        raise MeasurementError(f"need at least {minimum} centroid pair(s), got {len(C_o)}")
    return C_o, C_f


# --------------------------------------------------------------------------- the factor graph
def visible_area_centroid(p_C: np.ndarray, *, normal_radius: float = NORMAL_RADIUS,
                          min_cos: float = MIN_INCIDENCE_COS) -> np.ndarray:
    """The centroid of the visible surface *area* from a depth cloud (frame C, camera at the origin).

    A depth camera samples a face by its projected area, so the plain centre of
    mass leans toward the faces it sees head-on (~1.5 mm here), while the
    vision-centroid factor models the centroid of the visible area.  Each point
    stands for the surface patch its pixel covers, ``∝ z² / cos θ`` (θ: the
    incidence on the locally fitted normal, floored at ``min_cos``); the
    weighted mean estimates what the factor predicts.
    """
    import open3d as o3d

    p = np.asarray(p_C, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 10:
        raise MeasurementError(f"p_C: expected a depth cloud (N ≥ 10, 3) in metres, got shape {p.shape}")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius, max_nn=30))
    cloud.orient_normals_towards_camera_location(np.zeros(3))
    rays = p / np.linalg.norm(p, axis=1, keepdims=True)
    cos = np.abs(np.einsum("ij,ij->i", np.asarray(cloud.normals), rays))
    w = p[:, 2] ** 2 / np.maximum(cos, min_cos)
    return (w[:, None] * p).sum(axis=0) / w.sum()


@dataclass(frozen=True)
class CubeView:
    """What the camera gives the graph about one cube: the cloud's centroid and its matched orientation."""

    centroid: CentroidObservation
    detection: PoseDetection | None  # rotation from the matcher/ICP, translation free; None: no plausible match


def orientation_detection(matcher: FeatureMatcher, p_C: np.ndarray, sigma: float, W_R_C_believed: np.ndarray,
                          gate: float) -> PoseDetection | None:
    """The matcher's best plausible hypothesis for a cube cloud as a vision-pose measurement of its orientation.

    Of each hypothesis's 24 symmetric equivalents the one that the believed
    camera puts closest to the robot axes is taken (the calibration error is far
    below the cube's 90° symmetry); the best-ranked hypothesis within ``gate``
    (rad) of the axes is kept — a RANSAC/ICP failure lands tens of degrees off —
    and None is returned when none is.  The ICP rotation covariance is kept, the
    translation is freed so that the cloud's position enters the graph once,
    through its centroid.
    """
    for hypothesis in matcher.match(p_C, sigma):
        candidates = hypothesis.equivalents()
        angles = [se3.rotation_angle(W_R_C_believed @ se3.rotation(T)) for T in candidates]
        best = int(np.argmin(angles))
        if angles[best] > gate:
            continue
        C_T_O = candidates[best]
        S = se3.rotation(hypothesis.M_T_O).T @ se3.rotation(C_T_O)  # the symmetry applied (body frame of O)
        cov = np.zeros((6, 6))
        cov[:3, :3] = S.T @ hypothesis.measurement.covariance[:3, :3] @ S
        cov[3:, 3:] = FREE_TRANSLATION ** 2 * np.eye(3)
        return PoseDetection(C_T_O=C_T_O, covariance=cov)
    return None


def contact_center(P_W: np.ndarray, half_edge: float) -> np.ndarray:
    """Where Algorithm 1's contacts put the cube: x midway between P0 and P1 (the ±x faces), y midway between
    P2 and P3 (the ±y faces), resting on the table — the initial value of a touched cube, which keeps every
    contact on its own face of the SDF from the first iteration."""
    P = np.asarray(P_W, dtype=float)
    if P.shape != (4, 3):
        raise MeasurementError(f"P_W: expected Algorithm 1's four contacts (4, 3), got shape {P.shape}")
    return np.array([P[:2, 0].mean(), P[2:, 1].mean(), half_edge])


class GraphCalibration:
    """The extrinsic and the cubes in one graph; :meth:`solve` for any set of touched cubes."""

    def __init__(self, W_T_C_believed: gtsam.Pose3, prior_covariance: np.ndarray, views: Sequence[CubeView],
                 model, *, half_edge: float, yaw_sigma: float, table_sigma: float, arm_sigma: float,
                 contact_sigma: float, n_samples: int, estimator: EstimatorConfig):
        self.estimator = estimator
        self.W_T_C_believed = W_T_C_believed
        self.prior_covariance = np.asarray(prior_covariance, dtype=float)
        self.views = tuple(views)
        self.model = model
        self.half_edge = float(half_edge)
        self.rotation_noise = noise_model(sigmas=[FLAT_SIGMA, FLAT_SIGMA, max(yaw_sigma, FLAT_SIGMA)])
        self.table_noise = noise_model(sigmas=[FREE_XY, FREE_XY, table_sigma])
        self.arm_sigma = float(arm_sigma)
        self.contact_sigma = float(contact_sigma)
        self.n_samples = int(n_samples)
        self._untouched: gtsam.Pose3 | None = None  # the no-touch solution, the base of touched solves

    def solve(self, touches: Mapping[int, Touch]) -> tuple[gtsam.Pose3, np.ndarray]:
        """``(W_T_C, 6×6 body-frame covariance)`` given Algorithm 1's touches of some cubes (index → touch)."""
        est = self.estimate(touches)
        return est.pose(C(0)), est.covariance(C(0))

    def estimate(self, touches: Mapping[int, Touch]) -> Estimate:
        """The whole graph's estimate (``C(0)`` the extrinsic, ``X(i)`` the cubes) given the touches."""
        unknown = sorted(set(touches) - set(range(len(self.views))))
        if unknown:
            raise EstimationError(f"touches: cube indices {unknown} are not among the {len(self.views)} seen cubes")
        graph = Graph(self.model)
        W_T_C0 = self._initial_extrinsic(touches) if touches else self.W_T_C_believed
        graph.insert(C(0), W_T_C0, "camera extrinsic W_T_C")
        graph.add(gtsam.PriorFactorPose3(C(0), self.W_T_C_believed,
                                         noise_model(covariance=self.prior_covariance)))
        for i, view in enumerate(self.views):
            guess = contact_center(touches[i].P_W, self.half_edge) if i in touches else \
                se3.transform_points(W_T_C0, view.centroid.p_C[None])[0]
            graph.insert(X(i), gtsam.Pose3(gtsam.Rot3(), guess), f"cube {i} pose W_T_O")
            graph.add(gtsam.PoseRotationPrior3D(X(i), gtsam.Rot3(), self.rotation_noise))
            graph.add(gtsam.PoseTranslationPrior3D(X(i), np.array([guess[0], guess[1], self.half_edge]),
                                                   self.table_noise))
            if view.detection is not None:
                graph.add(vision_pose(C(0), X(i), view.detection))
            graph.add(vision_centroid(C(0), X(i), view.centroid, self.model, n_samples=self.n_samples, seed=i))
            if i in touches:
                self._add_touch(graph, i, touches[i])
        return solve(self.estimator, graph)

    def _initial_extrinsic(self, touches: Mapping[int, Touch]) -> gtsam.Pose3:
        """Where the touched solve starts: the no-touch solution (the cubes'
        orientations have fixed the camera rotation), shifted by the thesis's translation update from the seen
        centroids to the contact centres.  From the believed extrinsic itself — 15° off — a touched cube's
        contacts fight the cubes' orientations (LM stalled there in 3 of 150 trials); from here every cube
        starts within millimetres of its data."""
        if self._untouched is None:
            self._untouched = self.solve({})[0]
        seen = np.array([self.views[i].centroid.p_C for i in sorted(touches)])
        touched = np.array([contact_center(touches[i].P_W, self.half_edge) for i in sorted(touches)])
        return translation_update(se3.transform_points(self._untouched, seen), touched).compose(self._untouched)

    def _add_touch(self, graph: Graph, i: int, touch: Touch) -> None:
        """Both closings of Algorithm 1 on cube ``i``: a gripper pose G each, sensors 6 and 14 on the faces."""
        _, mounts = gripper()
        contact = ContactPoints(p_S=np.zeros((1, 3)), sigma=self.contact_sigma, sensor="finger_ir")
        for a, closing in enumerate(touch.closings):
            key = G(2 * i + a)
            sigmas = np.array([HAND_ROT_SIGMA] * 3 + [self.arm_sigma] * 3)
            sigmas[4] = np.hypot(self.arm_sigma, closing.push_sigma)  # the gripper's y is the closing axis
            graph.insert(key, closing.W_T_G, f"gripper at closing {a} on cube {i}")
            graph.add(gtsam.PriorFactorPose3(key, closing.W_T_G, noise_model(sigmas=sigmas)))
            for s in (S6, S14):
                graph.add(tactile_contact(key, X(i), contact, self.model, mount=mounts[s].B_T_S(closing.q)))

    def centers_C(self) -> np.ndarray:
        """Each cube's centre in the camera frame from its view alone, visible-side bias removed (k, 3): the
        reference of the offset metric, solved by LM whatever estimator the graph method is configured with."""
        out = []
        for i, view in enumerate(self.views):
            graph = Graph(self.model)
            graph.insert(C(0), gtsam.Pose3())
            graph.add(gtsam.PriorFactorPose3(C(0), gtsam.Pose3(), noise_model(sigmas=[1e-6], dim=6)))
            if view.detection is None:  # no orientation seen: the believed camera's axis-aligned one
                R_CO = self.W_T_C_believed.rotation().inverse()
                graph.add(gtsam.PoseRotationPrior3D(X(i), R_CO, self.rotation_noise))
            else:
                R_CO = view.detection.C_T_O.rotation()
                graph.add(vision_pose(C(0), X(i), view.detection))
            graph.insert(X(i), gtsam.Pose3(R_CO, view.centroid.p_C))
            graph.add(vision_centroid(C(0), X(i), view.centroid, self.model, n_samples=self.n_samples, seed=i))
            out.append(se3.translation(BatchSmoother(check_observability=False).solve(graph).pose(X(i))))
        return np.array(out)
