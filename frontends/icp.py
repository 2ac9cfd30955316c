"""ICP front-end: a measured cloud → object pose in the measurement frame, with an honest 6×6 covariance.

:class:`IcpRegistration` registers points ``p_M`` measured in a frame M (camera
depth: M = C; a GelSight patch or a ToF scan: M = S or G) to an
:class:`~manipgraph.objects.ObjectModel` from an initial ``M_T_O`` and returns a
:class:`PoseMeasurement`.  It reproduces the registrations of the Tiago
GelSight thesis (open3d ICP of a tactile patch against the can) and of the
pre-touch Rubik's cube thesis (PCL ICP of a pre-touch scan against a reference
model, "with a correspondence rejector that limits the influence of outliers"),
and replaces the former's wished-for per-axis "confidence rate" by the ICP
Hessian.

Pipeline
    1. open3d legacy ICP (point-to-plane by default; point-to-point and
       generalized ICP on request) against a dense sample of the model surface
       (exact normals) with the caller's ``max_correspondence_distance`` (PCL's
       distance-threshold rejector).
    2. Median-distance rejection (PCL's ``CorrespondenceRejectorMedianDistance``,
       as the pre-touch thesis uses) on the exact surface: points farther than
       ``median_factor × median |d|`` from it (d: the model's signed distance,
       threshold floored at 4σ) are outliers, the pose is refined on the rest
       (step 4), and the threshold is recomputed until it stops shrinking.
    3. The Hessian of the point-to-surface residual ``rᵢ = d(M_T_O⁻¹ pᵢ)`` (the
       model's exact SDF, not the sampled normals, so symmetric directions come
       out exactly null for a primitive) over the inliers::

           Jᵢ = ∇dᵢᵀ [[p_Oᵢ]×, −I]      H = Σ JᵢᵀJᵢ / σ²      (body frame of O, [ω; v])

       σ is the larger of the sensor noise and the inlier RMS residual.  A
       continuous symmetry the model *declares* (``model.symmetry.axis``: a
       mesh of a can, whose tessellation leaves the turn about its axis weakly
       but falsely observed) is projected out of the Hessian — the rotation
       ``[a; 0]`` about the axis through O — so it is unobserved exactly as
       for the primitive.  The
       covariance is always this point-to-surface one, whatever ICP variant
       iterated: point-to-point residuals would report sliding along a surface
       as observed.
    4. Degeneracy and refinement: with rotations scaled by the model's
       half-diagonal L (so that eigenvalues compare in m⁻²), directions whose
       eigenvalue is below ``degeneracy_ratio × λ_max`` are *unobserved* — the
       axis translation and yaw of a can touched by one patch.  Their pose
       components are reset to the initial pose (the data says nothing about
       them; the Tiago thesis saw ICP "add a little up shift or yaw rotation"
       there).  Gauss–Newton on the truncated cost Σ min(dᵢ², τ²) (τ: the
       inlier threshold; ≤ ``refine_iterations`` steps, restricted to the
       observed subspace) takes the observed ones to the exact point-to-surface
       optimum: open3d's sampled model surface biases small curved patches by
       more than their standard deviation.  A cloud narrower than ten model
       sample spacings (a GelSight patch) is refined from the initial pose too
       and the lower cost wins — ICP against a surface sampled that coarsely
       can slide a tiny patch along a corner's faces.
    5. Covariance: the pseudo-inverse on the observed subspace plus a
       documented weak prior of ``unobserved_sigma`` (metres; radians × L for
       rotations) on the rest — a huge variance, so a factor built from it
       constrains only what the data observed.  Alone in a graph those
       directions stay (correctly) indeterminate for GTSAM's Gauss–Newton and
       Marginals (information ratio far below 1e-9); fused with a factor that
       observes them (the image pose) they come out as that factor says.

    6. Range residual (``register(..., noise="ray")``, a depth camera's
       cloud in its own frame M = C): the camera measures each point's range
       along its pixel's ray from M's origin, σ along the ray.  The
       point-to-surface distance of such a point is not linear in its noise:
       displaced along a ray that meets a curved surface obliquely it lands
       outside by ≈ ε² sin²θ / 2R whichever way it moved, and near an edge its
       nearest surface point jumps to the next face.  At Kinect noise
       (1.5 mm) on shapes of a few centimetres the least-squares pose of a few
       thousand points is then off by several of its own σ
       (``docs/inhand-monte-carlo.md``).  With ``noise="ray"`` the observed
       components are refined further (Gauss–Newton from the step-4 pose, on
       the observed subspace) on the range residual of each point,
       ``rᵢ = |pᵢ| − tᵢ(M_T_O)``, with tᵢ the range at which the ray
       ``uᵢ = pᵢ/|pᵢ|`` first meets the model
       (:func:`~manipgraph.objects.model.first_hits`, the forward model of the
       simulated depth camera); it is linear in the noise, so it is unbiased.
       Its row is ``∂rᵢ/∂ξ = (∂dᵢ/∂ξ) / (∇dᵢ·uᵢ)`` at the hit point (implicit
       differentiation of ``d(M_T_O⁻¹ tᵢ uᵢ) = 0``).  Rays that miss the model,
       meet it at grazing incidence (|cos| < ``_MIN_RAY_COS``: the range is
       then a steep, strongly nonlinear function of the pose and the
       silhouette moves across the ray within one σ) or lie beyond the inlier
       threshold are left out; the covariance is this residual's Hessian, as
       in 3.–5.

Failures raise instead of returning a wrong pose: too few or invalid points,
a collinear cloud (its spread across the line within 2σ: a line of points
cannot fix a pose, whatever the initial pose), a cloud whose size says
"millimetres" (:class:`MeasurementError`); no convergence (fitness below
``min_fitness``, too few inliers), an inconsistent fit (inlier RMSE above
``max_rmse_ratio`` × σ: residuals of N(0, σ²) noise have an RMS of about σ,
so a much larger one means the wrong model, a wrong σ or a local minimum —
the cube cloud registered to the can model), or degenerate when
``require_full_rank`` (:class:`EstimationError`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import gtsam
import numpy as np
import open3d as o3d
from numpy.typing import ArrayLike

from manipgraph import se3
from manipgraph import validate as V
from manipgraph.chain import Frames, SensorPoints
from manipgraph.errors import ConfigError, EstimationError, MeasurementError
from manipgraph.frontends.camera import DepthPoints
from manipgraph.objects.model import ObjectModel, as_points, first_hits, raycasting_scene
from manipgraph.records import PoseDetection

Method = Literal["point_to_plane", "point_to_point", "generalized"]
Noise = Literal["surface", "ray"]

# A cloud spread beyond this many model diagonals is a unit error (millimetres against metres).
_UNIT_RATIO = 50.0
# Inlier floor of the median rejector, in sensor σ: rejects ~6e-5 of Gaussian inliers.
_SIGMA_FLOOR = 4.0
_MAX_MEDIAN_ROUNDS = 4
# Unobserved drift (scaled tangent, in model lengths) below which the reset to the initial pose is skipped.
_RESET_TOLERANCE = 1e-6
# A cloud narrower than this many model sample spacings is also refined from the initial pose.
_SMALL_CLOUD_SPACINGS = 10.0
# Gauss–Newton stops once a step's squared Mahalanobis length (in σ² units) is below this: < 0.1 std.
_STEP_TOLERANCE = 1e-2
# Range residuals of rays meeting the surface more obliquely than this (|cos incidence|, ~73°) are left out.
_MIN_RAY_COS = 0.3


@dataclass(frozen=True)
class PoseMeasurement:
    """A front-end pose measurement ``M_T_O`` of an object in a measurement frame M.

    ``covariance`` is 6×6 in GTSAM's order [ω; v], body frame of O (right
    perturbation), positive definite: unobserved directions carry the weak
    prior's huge variance.  ``information`` is the raw point-to-surface
    Hessian (singular where unobserved).  ``unobserved`` lists those
    directions as unit rows (k, 6) in [ω; v]; ``eigenvalue_ratio`` is
    λ_min/λ_max of the length-scaled Hessian.  ``fitness`` is the fraction of
    the points within the final inlier threshold of the model surface and
    ``inlier_rmse`` their RMS distance (PCL's / open3d's scores, measured on
    the exact surface rather than on the sampled one).
    """

    M_T_O: gtsam.Pose3
    covariance: np.ndarray
    information: np.ndarray
    fitness: float
    inlier_rmse: float
    n_inliers: int
    eigenvalue_ratio: float
    unobserved: np.ndarray
    stamp: float = 0.0

    def __post_init__(self):
        if not isinstance(self.M_T_O, gtsam.Pose3) or not np.all(np.isfinite(self.M_T_O.matrix())):
            raise MeasurementError("M_T_O: expected a finite gtsam.Pose3")
        for name in ("covariance", "information"):
            m = np.array(getattr(self, name), dtype=float)
            if m.shape != (6, 6) or not np.all(np.isfinite(m)) or not np.allclose(m, m.T, rtol=1e-9, atol=0.0):
                raise MeasurementError(f"{name}: expected a finite symmetric 6×6 matrix in [ω; v] order")
            m.setflags(write=False)
            object.__setattr__(self, name, m)
        if np.linalg.eigvalsh(self.covariance).min() <= 0.0:
            raise MeasurementError("covariance: must be positive definite (unobserved directions get a huge variance)")
        u = np.array(self.unobserved, dtype=float).reshape(-1, 6)
        u.setflags(write=False)
        object.__setattr__(self, "unobserved", u)
        if not (0.0 <= self.fitness <= 1.0):
            raise MeasurementError(f"fitness: an inlier fraction in [0, 1], got {self.fitness}")
        if not (np.isfinite(self.stamp) and self.stamp >= 0.0):
            raise MeasurementError(f"stamp: timestamp must be a finite number of seconds ≥ 0, got {self.stamp!r}")

    @property
    def degenerate(self) -> bool:
        """True when some direction was not observed (its variance is the weak prior's)."""
        return self.unobserved.shape[0] > 0

    def as_detection(self) -> PoseDetection:
        """The same measurement as a camera :class:`PoseDetection` (for M = camera frame C)."""
        return PoseDetection(C_T_O=self.M_T_O, covariance=self.covariance, stamp=self.stamp,
                             unobserved=self.unobserved)


def model_cloud(model: ObjectModel, n_points: int, seed: int) -> o3d.geometry.PointCloud:
    """The model surface as an open3d cloud with exact outward normals (frame O)."""
    points, normals = model.surface_samples(n_points, seed)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.normals = o3d.utility.Vector3dVector(normals)
    return cloud


def characteristic_length(model: ObjectModel) -> float:
    """Half the bounding-box diagonal: the lever arm that puts rotations in metres."""
    return 0.5 * float(np.linalg.norm(model.extent))


def validate_cloud(p_M: ArrayLike, model: ObjectModel, min_points: int, name: str) -> np.ndarray:
    """A writeable float64 (N, 3) copy of a measured cloud, refused when it is too small, holds NaN/inf,
    or spans so many model sizes that it is almost surely in millimetres."""
    points = np.array(as_points(p_M, name))  # open3d needs a writeable copy
    if points.shape[0] < min_points:
        raise MeasurementError(f"{name}: {points.shape[0]} points, registration needs at least {min_points}")
    spread = float(np.max(np.ptp(points, axis=0)))
    size = float(np.linalg.norm(model.extent))
    if spread > _UNIT_RATIO * size:
        raise MeasurementError(f"{name}: the cloud spans {spread:.4g} m, {spread / size:.0f}× the {model.name} model "
                               f"({size:.3g} m) — this looks like millimetres; convert with manipgraph.units.mm() "
                               "or crop the cloud to the object")
    return points


class IcpRegistration:
    """Registers measured clouds to one object model; see the module docstring for the method."""

    def __init__(self, model: ObjectModel, *, method: Method = "point_to_plane",
                 max_correspondence_distance: float = 0.01, max_iterations: int = 50,
                 median_factor: float | None = 3.0, n_model_points: int = 10000, seed: int = 0,
                 min_points: int = 10, min_fitness: float = 0.3, degeneracy_ratio: float = 1e-6,
                 unobserved_sigma: float = 1.0, require_full_rank: bool = False, refine_iterations: int = 10,
                 max_rmse_ratio: float = 3.0):
        if method not in ("point_to_plane", "point_to_point", "generalized"):
            raise ConfigError(f"method must be 'point_to_plane', 'point_to_point' or 'generalized', got {method!r}")
        _positive(max_correspondence_distance, "max_correspondence_distance")
        _positive(unobserved_sigma, "unobserved_sigma")
        if median_factor is not None:
            _positive(median_factor, "median_factor")
        _positive(max_rmse_ratio, "max_rmse_ratio")
        if not (0.0 < degeneracy_ratio < 1.0):
            raise ConfigError(f"degeneracy_ratio must lie in (0, 1), got {degeneracy_ratio!r}")
        if not (0.0 <= min_fitness <= 1.0):
            raise ConfigError(f"min_fitness must lie in [0, 1], got {min_fitness!r}")
        if max_correspondence_distance > 0.5 * _UNIT_RATIO:
            raise ConfigError(f"max_correspondence_distance {max_correspondence_distance} m looks like millimetres; "
                              "convert with manipgraph.units.mm()")
        self.model = model
        self.method = method
        self.max_correspondence_distance = float(max_correspondence_distance)
        self.median_factor = median_factor
        self.min_points = int(min_points)
        self.min_fitness = float(min_fitness)
        self.degeneracy_ratio = float(degeneracy_ratio)
        self.unobserved_sigma = float(unobserved_sigma)
        self.require_full_rank = require_full_rank
        self.refine_iterations = int(refine_iterations)
        self.max_rmse_ratio = float(max_rmse_ratio)
        self.length = characteristic_length(model)
        axis = model.symmetry.axis
        # the declared continuous symmetry's direction [a; 0]: projected out of every Hessian (module docstring, 3.)
        turn = np.zeros(6) if axis is None else np.concatenate([axis, np.zeros(3)])
        self._keep = np.eye(6) - np.outer(turn, turn)
        self.target = model_cloud(model, n_model_points, seed)
        self._ray_scene = None  # the model's ray-casting scene, built on the first noise="ray" registration
        self.sample_spacing = float(np.sqrt(model.mesh.area / n_model_points))
        self._criteria = o3d.pipelines.registration.ICPConvergenceCriteria(1e-6, 1e-6, int(max_iterations))
        if method == "point_to_plane":
            self._estimation = o3d.pipelines.registration.TransformationEstimationPointToPlane()
        elif method == "point_to_point":
            self._estimation = o3d.pipelines.registration.TransformationEstimationPointToPoint()
        else:
            self._estimation = o3d.pipelines.registration.TransformationEstimationForGeneralizedICP()

    # ------------------------------------------------------------------ public
    def register(self, p_M: ArrayLike, M_T_O_init: gtsam.Pose3, sigma: float, *, stamp: float = 0.0,
                 noise: Noise | None = None) -> PoseMeasurement:
        """Pose of the model in frame M from points ``p_M`` (N, 3) with per-point noise ``sigma`` (metres).

        ``noise`` says where the noise lies: ``"surface"``, isotropic or unknown (the point-to-surface cost);
        ``"ray"``, along rays from M's origin — a depth camera's cloud in its own frame, σ along the ray (the range
        residual of the module docstring, 6.: unbiased where the point-to-surface fit is not).  By default it is
        read from the cloud: ``"ray"`` for the points of a depth image in its camera's frame
        (:class:`~manipgraph.frontends.camera.DepthPoints`, what ``depth_to_points`` returns), else ``"surface"``."""
        if noise is None:
            noise = "ray" if isinstance(p_M, DepthPoints) else "surface"
        if noise not in ("surface", "ray"):
            raise ConfigError(f"noise must be 'surface' or 'ray' (a depth camera's cloud in its own frame), "
                              f"got {noise!r}")
        points = validate_cloud(p_M, self.model, self.min_points, "p_M")
        sigma = V.number(sigma, "sigma", positive=True)
        if sigma > self.max_correspondence_distance:
            raise MeasurementError(f"sigma {sigma} m exceeds max_correspondence_distance "
                                   f"{self.max_correspondence_distance} m; check units (metres)")
        V.pose(M_T_O_init, "M_T_O_init", quantity=None)
        _not_collinear(points, sigma, "p_M")
        source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        O_T_M = self._icp(source, self.max_correspondence_distance, M_T_O_init.inverse().matrix()).transformation
        M_T_O = se3.from_matrix(O_T_M).inverse()
        # On a cloud only a few model sample spacings wide (a GelSight patch), ICP against the sampled
        # surface can slide away from a good start: there the initial pose competes, refined on the exact cost.
        starts = [M_T_O]
        if np.max(np.ptp(points, axis=0)) < _SMALL_CLOUD_SPACINGS * self.sample_spacing:
            starts.append(M_T_O_init)
        threshold = self._inlier_threshold(np.abs(self.model.sdf(se3.inverse_transform_points(M_T_O, points))),
                                           sigma)
        for _ in range(_MAX_MEDIAN_ROUNDS):
            M_T_O, inliers, information, residuals = min(
                (self._refine(start, M_T_O_init, points, threshold, sigma) for start in starts),
                key=lambda refined: _truncated_cost(refined[3], threshold))
            tighter = self._inlier_threshold(np.abs(residuals), sigma)
            if tighter > 0.8 * threshold:
                break
            threshold, starts = tighter, [M_T_O]
        fitness = float(inliers.mean())
        if fitness < self.min_fitness or inliers.sum() < self.min_points:
            raise EstimationError(
                f"ICP did not converge onto {self.model.name}: fitness {fitness:.3f} "
                f"(min_fitness {self.min_fitness}), {int(inliers.sum())} inlier(s) (min_points {self.min_points}); "
                "give a better initial pose (e.g. from FeatureMatcher) or a larger max_correspondence_distance, "
                "and check that p_M is in metres")
        rmse = float(np.sqrt(np.mean(residuals[inliers] ** 2)))
        if rmse > self.max_rmse_ratio * sigma:
            raise EstimationError(
                f"ICP on {self.model.name}: inlier RMSE {rmse:.3g} m is {rmse / sigma:.1f}× the noise sigma "
                f"{sigma:.3g} m (max_rmse_ratio {self.max_rmse_ratio:g}): the cloud does not fit the model at this "
                "pose — check that the cloud shows this model and that sigma is the sensor's noise in metres "
                "(a local minimum: start from FeatureMatcher)")
        if noise == "ray":
            M_T_O, information = self._refine_ranges(M_T_O, points, threshold, sigma)
        covariance, ratio, unobserved = self._covariance(information)
        if self.require_full_rank and unobserved.shape[0]:
            raise EstimationError(f"ICP on {self.model.name}: {unobserved.shape[0]} unobserved direction(s) "
                                  f"{np.round(unobserved, 3).tolist()} ([ω; v], body frame); the data does not "
                                  "fix the pose (require_full_rank=True)")
        return PoseMeasurement(M_T_O=M_T_O, covariance=covariance, information=information,
                               fitness=fitness, inlier_rmse=rmse,
                               n_inliers=int(inliers.sum()), eigenvalue_ratio=ratio, unobserved=unobserved,
                               stamp=stamp)

    def _icp(self, source, threshold: float, O_T_M: np.ndarray):
        reg = o3d.pipelines.registration
        if self.method == "generalized":
            return reg.registration_generalized_icp(source, self.target, threshold, O_T_M, self._estimation,
                                                    self._criteria)
        return reg.registration_icp(source, self.target, threshold, O_T_M, self._estimation, self._criteria)

    def _inlier_threshold(self, dist: np.ndarray, sigma: float) -> float:
        if self.median_factor is None:
            return self.max_correspondence_distance
        near = dist[dist < self.max_correspondence_distance]
        if near.size == 0:
            return self.max_correspondence_distance
        return float(np.clip(self.median_factor * np.median(near), _SIGMA_FLOOR * sigma,
                             self.max_correspondence_distance))

    def _residuals(self, M_T_O: gtsam.Pose3, p_M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Point-to-surface residuals d (n,) and their Jacobians (n, 6) for a right perturbation of M_T_O.

        With g = ∇d at p_O = M_T_O⁻¹ p_M: ∂d/∂ξ = gᵀ [[p_O]×, −I] = [(g × p_O)ᵀ, −gᵀ] — the surface
        factors' rows (:class:`~manipgraph.chain.SensorPoints`) for a sensor frame M, with respect
        to a right perturbation of ``O_T_M``, mapped by ``−Ad(M_T_O)``.
        """
        O_T_M = M_T_O.inverse()
        T = O_T_M.matrix()
        frames = Frames(O_T_M, T[:3, :3], T[:3, 3], -M_T_O.AdjointMap().T)
        points = SensorPoints(p_M)
        d, grad = self.model.sdf_and_gradient_unchecked(points.in_object(frames))
        (J,) = points.rows(frames, grad)
        return d, J

    def _refine(self, M_T_O: gtsam.Pose3, M_T_O_init: gtsam.Pose3, p_M: np.ndarray, threshold: float,
                sigma: float) -> tuple[gtsam.Pose3, np.ndarray, np.ndarray, np.ndarray]:
        """Reset unobserved components to the initial pose, then Gauss–Newton on the observed ones.

        The cost is the truncated point-to-surface cost Σ min(dᵢ², τ²) (τ: the
        inlier threshold), so steps that change the inlier set still compare;
        a step is kept only when it lowers that cost.  Returns the pose, the
        inlier mask, the information matrix and the residuals d (all points) at the pose.
        """
        d, J, inliers, cost = self._terms(M_T_O, p_M, threshold)
        _, unobserved_s = self._split(J[inliers].T @ J[inliers])
        S = self._scale()
        xi_s = np.linalg.solve(S, se3.local(M_T_O_init, M_T_O))
        drift_s = unobserved_s @ (unobserved_s.T @ xi_s)
        if np.linalg.norm(drift_s) > _RESET_TOLERANCE * self.length:
            M_T_O = se3.retract(M_T_O_init, S @ (xi_s - drift_s))
            d, J, inliers, cost = self._terms(M_T_O, p_M, threshold)
        for _ in range(self.refine_iterations):
            Ji = J[inliers]
            H = Ji.T @ Ji
            step = -self._pseudo_inverse(H) @ (Ji.T @ d[inliers])
            if step @ H @ step < _STEP_TOLERANCE * sigma ** 2:  # well inside one standard deviation
                break
            candidate = se3.retract(M_T_O, step)
            terms = self._terms(candidate, p_M, threshold)
            if terms[3] >= cost:
                break
            M_T_O, (d, J, inliers, cost) = candidate, terms
        Ji = J[inliers]
        sigma_eff = max(sigma, float(np.sqrt(np.mean(d[inliers] ** 2)))) if inliers.any() else sigma
        information = self._keep @ (Ji.T @ Ji) @ self._keep / sigma_eff ** 2
        return M_T_O, inliers, 0.5 * (information + information.T), d

    def _ranges(self, M_T_O: gtsam.Pose3, u: np.ndarray, measured: np.ndarray, threshold: float):
        """Range residuals of all rays (n,; NaN where a ray is not usable) and the rows (k, 6) of the k usable ones
        at ``M_T_O`` (module docstring, 6.)."""
        O_T_M = M_T_O.inverse()
        o_O = np.ascontiguousarray(np.broadcast_to(se3.translation(O_T_M), u.shape))
        d_O = se3.rotate_vectors(O_T_M, u)
        t, hit, grad = first_hits(self.model, self._ray_scene, o_O, d_O)
        slope = np.einsum("ij,ij->i", grad, d_O)
        r = np.where(hit, measured - np.where(hit, t, 0.0), np.nan)
        usable = hit & (np.abs(slope) >= _MIN_RAY_COS * np.linalg.norm(grad, axis=1)) & (np.abs(r) < threshold)
        r[~usable] = np.nan
        _, J = self._residuals(M_T_O, t[usable, None] * u[usable])
        return r, J / slope[usable, None]

    def _refine_ranges(self, M_T_O: gtsam.Pose3, p_M: np.ndarray, threshold: float, sigma: float
                       ) -> tuple[gtsam.Pose3, np.ndarray]:
        """Gauss–Newton on the range residuals (observed subspace); a step is kept only when it lowers the sum
        of squares over the rays usable both before and after it (the usable set changes with the pose: a ray
        that turns grazing or leaves the threshold must not count as a change of cost).  The pose and the
        information at it."""
        if self._ray_scene is None:
            self._ray_scene = raycasting_scene(self.model.mesh)
        measured = np.linalg.norm(p_M, axis=1)
        u = p_M / measured[:, None]
        r, J = self._ranges(M_T_O, u, measured, threshold)
        if J.shape[0] < self.min_points:
            raise EstimationError(f"ICP on {self.model.name}: {J.shape[0]} of {len(u)} camera rays meet the "
                                  f"model at the fitted pose (min_points {self.min_points}); noise='ray' needs the "
                                  "cloud in the camera's own frame (rays from its origin)")
        for _ in range(self.refine_iterations):
            used = r[np.isfinite(r)]
            H = J.T @ J
            step = -self._pseudo_inverse(H) @ (J.T @ used)
            if step @ H @ step < _STEP_TOLERANCE * sigma ** 2:
                break
            candidate = se3.retract(M_T_O, step)
            r_new, J_new = self._ranges(candidate, u, measured, threshold)
            both = np.isfinite(r) & np.isfinite(r_new)
            if J_new.shape[0] < self.min_points or np.sum(r_new[both] ** 2) >= np.sum(r[both] ** 2):
                break
            M_T_O, r, J = candidate, r_new, J_new
        sigma_eff = max(sigma, float(np.sqrt(np.nanmean(r ** 2))))
        information = self._keep @ (J.T @ J) @ self._keep / sigma_eff ** 2
        return M_T_O, 0.5 * (information + information.T)

    def _terms(self, M_T_O: gtsam.Pose3, p_M: np.ndarray, threshold: float):
        """Residuals, Jacobians (:meth:`_residuals`), inlier mask and truncated cost at ``M_T_O``."""
        d, J = self._residuals(M_T_O, p_M)
        inliers = np.abs(d) < threshold
        return d, J, inliers, _truncated_cost(d, threshold)

    def _scale(self) -> np.ndarray:
        """ξ = S ξ_s with ξ_s = [L ω; v]: the length-scaled tangent in which eigenvalues compare."""
        return np.diag([1.0 / self.length] * 3 + [1.0] * 3)

    def _split(self, H: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
        """Scaled eigen-decomposition: ((λ_obs, V_obs), V_unobs), columns in the scaled tangent."""
        S = self._scale()
        lam, V = np.linalg.eigh(S @ self._keep @ H @ self._keep @ S)  # _keep commutes with S (isotropic ω block)
        lam_max = max(float(lam[-1]), 0.0)
        observed = lam > self.degeneracy_ratio * lam_max if lam_max > 0 else np.zeros(6, dtype=bool)
        return (lam[observed], V[:, observed]), V[:, ~observed]

    def _pseudo_inverse(self, H: np.ndarray) -> np.ndarray:
        (lam, V), _ = self._split(H)
        S = self._scale()
        return S @ (V / lam) @ V.T @ S

    def _covariance(self, information: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        (lam, V_obs), V_un = self._split(information)
        if lam.size == 0:
            raise EstimationError(f"ICP on {self.model.name}: the inliers carry no information (all residual "
                                  "gradients vanish); check the model and the cloud")
        S = self._scale()
        prior = 1.0 / self.unobserved_sigma ** 2
        cov_s = (V_obs / lam) @ V_obs.T + (V_un / prior) @ V_un.T
        covariance = S @ cov_s @ S
        covariance = 0.5 * (covariance + covariance.T)
        lam_all = np.linalg.eigvalsh(S @ information @ S)
        ratio = float(max(lam_all[0], 0.0) / lam_all[-1])
        k = V_un.shape[1]
        unobserved = np.linalg.eigh(covariance)[1][:, ::-1][:, :k].T if k else np.zeros((0, 6))
        signs = np.sign(unobserved[np.arange(k), np.argmax(np.abs(unobserved), axis=1)]) if k else np.ones(0)
        return covariance, ratio, unobserved * signs[:, None]


def _not_collinear(points: np.ndarray, sigma: float, name: str) -> None:
    """Refuse a cloud whose points lie on one line within 2σ (RMS distance across the line's principal axis):
    such a cloud leaves the rotation about the line and the slide along it unobserved on every model, so no
    initial pose or threshold can fix it."""
    centred = points - points.mean(axis=0)
    across = np.linalg.svd(centred, compute_uv=False)[1] / np.sqrt(len(points))
    if across < 2.0 * sigma:
        raise MeasurementError(f"{name}: the {len(points)} points are collinear (rank-1 cloud: RMS spread across "
                               f"the line {across:.2g} m < 2 sigma); a line of points cannot fix a pose — measure "
                               "more of the surface (points spread in two directions)")


def _truncated_cost(d: np.ndarray, threshold: float) -> float:
    """Σ min(dᵢ², τ²): the point-to-surface cost with outliers capped at the inlier threshold τ."""
    return float(np.sum(np.minimum(d ** 2, threshold ** 2)))


def _positive(value: float, name: str) -> None:
    V.number(value, name, error=ConfigError, positive=True)
