"""Global feature matcher: a cloud → ranked pose hypotheses of a model, no initial guess needed.

FPFH features + RANSAC (open3d ``registration_ransac_based_on_feature_matching``)
find coarse alignments; each is refined by the ICP front-end
(:class:`~manipgraph.frontends.icp.IcpRegistration`, so every hypothesis
carries its covariance).  This is the global registration the RGB-D/proximity
thesis uses on camera clouds of its calibration cubes and the pre-touch
Rubik's cube thesis on pre-touch scans matched to reference models; it also
initialises ICP.

A cloud of fewer than ``min_points`` (default 100) points is refused: FPFH
descriptors of a few dozen points are dominated by noise, and RANSAC then
accepts a wrong pose whose handful of points happen to fit (15 points of the
calibration cube gave one wrong hypothesis with millimetre confidence).

Several RANSAC runs (seeded with ``o3d.utility.random.seed(seed + run)`` for
reproducibility) give candidate poses.  Candidates that differ only by the
model's symmetry (``ObjectModel.symmetry``: the 24 rotations of a cube, the
axis of a can) are **one hypothesis class**, not competing answers: two poses
are equivalent when ``M_T_O₁ · (S, 0) ≈ M_T_O₂`` for some symmetry ``S``
(rotation within ``rotation_tolerance``, translation within
``translation_tolerance``; symmetry axes pass through O's origin so the
translations agree).  Classes are ranked by their best member's ``score``
(ties: lower inlier RMSE); ``support`` counts the runs that fell in the class.

Score
    ICP's fitness (the inlier fraction) is 1.000 for a pose and its 180° flip
    alike whenever the flipped surface passes within the loose inlier
    threshold of the points, so the score asks two sharper questions of each
    point ``p`` (in O at the hypothesis): is it *on* the surface at the sensor's
    accuracy, ``exp(−d(p)² / 2σ²)`` with the exact SDF ``d`` (the Gaussian
    likelihood ratio of the point against a miss; 1/√2 on average at the true
    pose), and would the model at that pose *show* it to the viewpoint
    (front-facing and not hidden by another part, :meth:`ObjectModel.visible`
    at the point's surface projection)?  ``score`` is the mean of their
    product: a flip that puts the points on back faces, or on a surface that is
    a few σ away, scores low even where its fitness is 1; where the geometry
    cannot tell the two apart (a symmetric object) nor can the score.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
import open3d as o3d
from numpy.typing import ArrayLike

from manipgraph import se3
from manipgraph.errors import ConfigError, EstimationError
from manipgraph.frontends.icp import IcpRegistration, PoseMeasurement, characteristic_length, validate_cloud
from manipgraph.objects.model import ObjectModel
from manipgraph.objects.symmetry import Symmetry
from manipgraph.units import deg

_LIFT = 1e-3  # m: beyond the grid SDF's projection error (≤ 0.5 mm), far below any occluding part's thickness


@dataclass(frozen=True)
class PoseHypothesis:
    """One hypothesis class: its best ICP-refined measurement, score, support and symmetry."""

    measurement: PoseMeasurement
    score: float
    support: int
    symmetry: Symmetry

    @property
    def M_T_O(self) -> gtsam.Pose3:
        return self.measurement.M_T_O

    def equivalents(self, n_continuous: int = 36) -> list[gtsam.Pose3]:
        """The symmetric equivalents ``M_T_O · (S, 0)`` (a continuous axis sampled at ``n_continuous`` angles)."""
        t = se3.translation(self.M_T_O)
        R = se3.rotation(self.M_T_O)
        return [se3.pose(R @ S, t) for S in self.symmetry.representatives(n_continuous)]


class FeatureMatcher:
    """FPFH + RANSAC + ICP registration of clouds to one object model."""

    def __init__(self, model: ObjectModel, *, voxel_size: float | None = None, n_runs: int = 3,
                 ransac_iterations: int = 100000, confidence: float = 0.999, seed: int = 0,
                 rotation_tolerance: float = deg(10.0), translation_tolerance: float | None = None,
                 n_model_points: int = 10000, mutual_filter: bool = False, min_points: int = 100):
        length = characteristic_length(model)
        self.voxel_size = float(voxel_size) if voxel_size is not None else length / 12.0
        if not (np.isfinite(self.voxel_size) and 0.0 < self.voxel_size < length):
            raise ConfigError(f"voxel_size must be > 0 m and below the model size ({length:.3g} m), "
                              f"got {voxel_size!r}")
        if n_runs < 1 or ransac_iterations < 1 or not (0.0 < confidence < 1.0):
            raise ConfigError("n_runs and ransac_iterations must be ≥ 1 and confidence in (0, 1)")
        if isinstance(min_points, bool) or not isinstance(min_points, (int, np.integer)) or min_points < 10:
            raise ConfigError(f"min_points must be an int ≥ 10, got {min_points!r}")
        self.model = model
        self.min_points = int(min_points)
        self.n_runs = int(n_runs)
        self.mutual_filter = mutual_filter
        self.seed = int(seed)
        self.rotation_tolerance = float(rotation_tolerance)
        self.translation_tolerance = 0.1 * length if translation_tolerance is None else float(translation_tolerance)
        self.icp = IcpRegistration(model, max_correspondence_distance=2.0 * self.voxel_size,
                                   n_model_points=n_model_points, seed=seed)
        self._criteria = o3d.pipelines.registration.RANSACConvergenceCriteria(int(ransac_iterations), confidence)
        target = self.icp.target.voxel_down_sample(self.voxel_size)
        target.normalize_normals()
        self.target, self.target_fpfh = target, self._fpfh(target)

    def match(self, p_M: ArrayLike, sigma: float, *, viewpoint_M: ArrayLike = (0.0, 0.0, 0.0),
              max_hypotheses: int = 5, stamp: float = 0.0) -> list[PoseHypothesis]:
        """Ranked hypothesis classes (best first) for points ``p_M`` with noise ``sigma`` (metres).

        Cloud normals are oriented towards ``viewpoint_M`` (the camera centre
        for a depth cloud, the default origin of frame C; a point outside the
        object for a scan).  Raises :class:`EstimationError` when no candidate
        survives ICP refinement.
        """
        points = validate_cloud(p_M, self.model, self.min_points, "p_M")
        source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(self.voxel_size)
        if len(source.points) < 6:
            raise EstimationError(f"p_M: {len(source.points)} voxel(s) of {self.voxel_size:.3g} m after "
                                  "down-sampling; FPFH needs a denser or larger cloud (or a smaller voxel_size)")
        source.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.0 * self.voxel_size, max_nn=30))
        source.orient_normals_towards_camera_location(np.asarray(viewpoint_M, dtype=float))
        source_fpfh = self._fpfh(source)
        reg = o3d.pipelines.registration
        distance = 1.5 * self.voxel_size
        checkers = [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(distance)]
        classes: list[list] = []
        for run in range(self.n_runs):
            o3d.utility.random.seed(self.seed + run)
            coarse = reg.registration_ransac_based_on_feature_matching(
                source, self.target, source_fpfh, self.target_fpfh, self.mutual_filter, distance,
                reg.TransformationEstimationPointToPoint(False), 3, checkers, self._criteria)
            if coarse.fitness == 0.0:
                continue
            try:
                refined = self.icp.register(points, se3.from_matrix(coarse.transformation).inverse(), sigma,
                                            stamp=stamp)
            except EstimationError:
                continue
            self._assign(classes, refined)
        if not classes:
            raise EstimationError(f"FeatureMatcher: none of {self.n_runs} RANSAC run(s) on {self.model.name} survived "
                                  "ICP refinement; the cloud may not show the object (check units, cropping, "
                                  "voxel_size)")
        viewpoint = np.asarray(viewpoint_M, dtype=float)
        hypotheses = [PoseHypothesis(measurement=best, score=self.score(points, best.M_T_O, sigma, viewpoint),
                                     support=n, symmetry=self.model.symmetry) for best, n in classes]
        hypotheses.sort(key=lambda h: (-h.score, h.measurement.inlier_rmse))
        return hypotheses[:max_hypotheses]

    def score(self, p_M: np.ndarray, M_T_O: gtsam.Pose3, sigma: float, viewpoint_M: np.ndarray) -> float:
        """Mean over the points of (on the surface at σ) × (shown to the viewpoint) at ``M_T_O`` (module docstring)."""
        p_O = se3.inverse_transform_points(M_T_O, p_M)
        d, g = self.model.sdf_and_gradient(p_O)
        normals = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
        # the surface projection, lifted just off the surface so that its own face never counts as an occluder
        lifted = p_O - d[:, None] * normals + _LIFT * normals
        shown = self.model.visible(se3.inverse_transform_points(M_T_O, viewpoint_M[None])[0], lifted, normals)
        return float(np.mean(np.exp(-0.5 * (d / sigma) ** 2) * shown))

    def equivalent(self, A: gtsam.Pose3, B: gtsam.Pose3) -> bool:
        """Whether two poses ``M_T_O`` coincide up to the model's symmetry (within the tolerances)."""
        if np.linalg.norm(se3.translation(A) - se3.translation(B)) > self.translation_tolerance:
            return False
        R_B = se3.rotation(B)
        nearest = self.model.symmetry.closest(se3.rotation(A), R_B)
        return float(se3.rotation_angle(nearest.T @ R_B)) < self.rotation_tolerance

    def _assign(self, classes: list[list], refined: PoseMeasurement) -> None:
        for entry in classes:
            best = entry[0]
            if self.equivalent(best.M_T_O, refined.M_T_O):
                entry[1] += 1
                if (refined.fitness, -refined.inlier_rmse) > (best.fitness, -best.inlier_rmse):
                    entry[0] = refined
                return
        classes.append([refined, 1])

    def _fpfh(self, cloud: o3d.geometry.PointCloud) -> o3d.pipelines.registration.Feature:
        return o3d.pipelines.registration.compute_fpfh_feature(
            cloud, o3d.geometry.KDTreeSearchParamHybrid(radius=5.0 * self.voxel_size, max_nn=100))
