"""The estimators compared on every scan (pre-touch Rubik's cube thesis, §§4.2, 5.4).

* :func:`thesis_icp` — the thesis's registration: point-to-point ICP (open3d,
  as PCL's ``IterativeClosestPoint``) of the scan (source, exact arm frame)
  against the target cloud from identity, with the distance threshold and
  a median-distance correspondence rejector (PCL's
  ``CorrespondenceRejectorMedianDistance``, "a correspondence rejector that
  limits the influence of outliers").  In chapter 5 the target is the part of
  the Kinect cloud near the rectangle's perimeter (Algorithm 1, lines 6–8);
  the transform ``T`` it returns maps the true scene onto the Kinect's, so
  the corrected extrinsic is ``W_T_Ĉ = T⁻¹ · W_T_C⁰``.
* :class:`ScanGraph` — the library's factor graph: the camera extrinsic C(0)
  as a variable with the miscalibration prior, the object X(0) tied to it by
  the Kinect pose (vision-pose factor with the Kinect ICP's covariance), the
  scanning arm G(0) with a tight prior, and one proximity-range factor per
  ToF record of every scan — range rows of the hits on the model's SDF and
  free-space rows of every beam, the misses down to the table.  It solves
  (by the configured ``estimator``, Levenberg–Marquardt by default)
  one scan alone or all scans so far, and gives the object-pose covariance
  the ``info`` proposal plans with.  A solve without a warm start is
  multi-started: the Kinect prior leaves 1–3 cm along its weakest
  directions, wider than the basin of the scan's SDF residuals on stepped
  surfaces (the clock's 6 mm rim: from the Kinect pose alone Levenberg–Marquardt
  settles in a tilted local minimum), so it also starts at ±1σ and ±2σ along the prior's
  principal directions (a few Levenberg–Marquardt iterations each), keeps the
  lowest-cost start, stopping once the cost per hit is that of noise, and
  refines it (``graph.starts``, ``graph.start_scales``, ``graph.screen_iterations``,
  ``graph.accept_cost``).
"""

from __future__ import annotations

import gtsam
import numpy as np
import open3d as o3d
from gtsam.symbol_shorthand import C, G, X
from scipy.spatial import cKDTree

from manipgraph import se3
from manipgraph.errors import EstimationError
from manipgraph.estimators.config import solve
from manipgraph.factors import proximity_range, vision_pose
from manipgraph.graph import Graph
from manipgraph.scenarios.pretouch.config import PretouchConfig
from manipgraph.scenarios.pretouch.world import ObjectWorld, model
from manipgraph.sim.scans import Rectangle, Scan

_REJECTION_ROUNDS = 3


def thesis_icp(config: PretouchConfig, source: np.ndarray, target: np.ndarray) -> tuple[gtsam.Pose3, float]:
    """``(T, fitness)``: point-to-point ICP of ``source`` onto ``target`` from identity with the median rejector.

    ``fitness`` is PCL's score: the mean squared distance (m²) of the source
    points to their nearest target points after alignment.  Fewer than
    ``icp.min_points`` points on either side is an :class:`EstimationError`.
    """
    c = config.icp
    if len(source) < c.min_points or len(target) < c.min_points:
        raise EstimationError(f"ICP needs at least {c.min_points} points: source {len(source)}, target {len(target)}")
    reg = o3d.pipelines.registration
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(target, dtype=float)))
    tree = cKDTree(np.asarray(target, dtype=float))
    keep = np.ones(len(source), bool)
    T = np.eye(4)
    criteria = reg.ICPConvergenceCriteria(1e-7, 1e-7, c.max_iterations)
    for _ in range(_REJECTION_ROUNDS):
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(source, dtype=float)[keep]))
        T = reg.registration_icp(src, tgt, c.max_correspondence_distance, T,
                                 reg.TransformationEstimationPointToPoint(), criteria).transformation
        d = tree.query(se3.transform_points(se3.from_matrix(T), source))[0]
        tighter = d <= c.median_factor * np.median(d)
        if tighter.sum() < c.min_points or np.array_equal(tighter, keep):
            break
        keep = tighter
    d = tree.query(se3.transform_points(se3.from_matrix(T), source))[0]
    return se3.from_matrix(T), float(np.mean(d ** 2))


def kinect_region(config: PretouchConfig, world: ObjectWorld, rect: Rectangle) -> np.ndarray:
    """Kinect points (nominal W) whose top-view position lies within ``icp.band`` of the perimeter."""
    K_W = world.K_W
    near = rect.distance_to_perimeter(world.image.to_pixels(K_W[:, :2])) <= config.icp.band / world.image.pitch
    return K_W[near]


def icp_extrinsic(config: PretouchConfig, world: ObjectWorld, scan: Scan, rect: Rectangle) -> gtsam.Pose3:
    """The thesis's chapter-5 estimate ``W_T_Ĉ``; the nominal extrinsic when ICP has too few points."""
    try:
        T, _ = thesis_icp(config, scan.points_W, kinect_region(config, world, rect))
    except EstimationError:
        return world.W_T_C_nominal
    return T.inverse().compose(world.W_T_C_nominal)


def miscalibration_covariance(config: PretouchConfig) -> np.ndarray:
    k = config.kinect
    return np.diag(np.maximum([k.miscalibration_rotation] * 3 + [k.miscalibration_translation] * 3, 1e-6) ** 2)


class ScanGraph:
    """Extrinsic + object + arm, the Kinect pose, and the proximity factors of the scans added so far."""

    def __init__(self, config: PretouchConfig, world: ObjectWorld):
        self.config, self.world = config, world
        self.model = model(world.name)
        self.scans: list[Scan] = []
        self.values: gtsam.Values | None = None
        self._estimate = None
        self._starts: list[gtsam.Values] | None = None

    def _solve(self, graph: Graph, initial: gtsam.Values | None = None, iterations: int | None = None):
        return solve(self.config.estimator, graph, initial, max_iterations=iterations)

    def base(self) -> Graph:
        g, w = self.config.graph, self.world
        graph = Graph(self.model)
        graph.insert(C(0), w.W_T_C_nominal, meaning="head camera extrinsic W_T_C")
        graph.insert(X(0), w.W_T_O_kinect, meaning="object pose W_T_O")
        graph.insert(G(0), gtsam.Pose3(), meaning="scanning arm frame (the table frame W)")
        graph.add(gtsam.PriorFactorPose3(C(0), w.W_T_C_nominal,
                                         gtsam.noiseModel.Gaussian.Covariance(miscalibration_covariance(self.config))))
        graph.add(vision_pose(C(0), X(0), w.kinect_pose.as_detection()))  # its unobserved directions kept
        graph.add(gtsam.PriorFactorPose3(G(0), gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(
            np.array([2.0 * g.arm_sigma] * 3 + [g.arm_sigma] * 3))))
        return graph

    def factors(self, scan: Scan) -> list:
        """The proximity-range factors of one scan (object returns and table returns)."""
        n = self.config.graph.free_samples
        out = [proximity_range(G(0), X(0), scan.beams, self.model, mount=gtsam.Pose3(), free_samples=n)]
        if scan.table is not None and n > 0:
            out.append(proximity_range(G(0), X(0), scan.table, self.model, mount=gtsam.Pose3(), free_samples=n))
        return out

    def solve(self, scans: list[Scan], initial: gtsam.Values | None = None):
        """The estimate from ``scans``: warm-started at ``initial``, else multi-started (module docstring)."""
        graph = self.base()
        for scan in scans:
            for f in self.factors(scan):
                graph.add(f)
        if initial is not None or not scans:
            return self._solve(graph, initial)
        hits = max(1, sum(int(s.beams.returned.sum()) for s in scans))
        best, best_cost = None, np.inf
        for start in [None, *self.starts()]:
            estimate = self._solve(graph, start, self.config.graph.screen_iterations)
            values = estimate.values()
            cost = 2.0 * graph.error(values) / hits
            if cost < best_cost:
                best, best_cost = values, cost
            if best_cost <= self.config.graph.accept_cost:
                break
        return self._solve(graph, best)

    def starts(self) -> list[gtsam.Values]:
        """±``graph.start_scales``·σ along the ``graph.starts`` principal directions of the Kinect prior's joint
        covariance of C(0), X(0), largest first (computed once per world)."""
        if self._starts is None:
            g = self.config.graph
            prior = self._solve(self.base())
            values = prior.values()
            lam, vecs = np.linalg.eigh(prior.joint_covariance([C(0), X(0)]))
            self._starts = []
            for scale in g.start_scales:
                for k in np.argsort(lam)[::-1][: g.starts]:
                    for sign in (1.0, -1.0):
                        d = sign * scale * np.sqrt(max(lam[k], 0.0)) * vecs[:, k]
                        start = gtsam.Values(values)
                        start.update(C(0), values.atPose3(C(0)).retract(d[:6]))
                        start.update(X(0), values.atPose3(X(0)).retract(d[6:]))
                        self._starts.append(start)
        return self._starts

    def single(self, scan: Scan) -> gtsam.Pose3:
        """``W_T_Ĉ`` from the Kinect prior and this scan alone."""
        return self.solve([scan]).pose(C(0))

    def add(self, scan: Scan):
        """Fuse ``scan`` with every scan so far (warm-started); returns the estimate."""
        self.scans.append(scan)
        self._estimate = self.solve(self.scans, initial=self.values)
        self.values = self._estimate.values()
        return self._estimate

    def object_estimate(self) -> tuple[gtsam.Pose3, np.ndarray]:
        """The current ``W_T_Ô`` and its 6×6 body-frame covariance (the Kinect prior alone before any scan)."""
        if self._estimate is None:
            self._estimate = self.solve([])
        return self._estimate.pose(X(0)), self._estimate.covariance(X(0))
