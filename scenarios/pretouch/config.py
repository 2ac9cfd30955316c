"""Configuration of the ``pretouch`` scenario (pre-touch Rubik's cube thesis, chapters 4–5).

Defaults follow the thesis where it gives a number (Algorithm 1: IoU ≥ 15 %,
area 10–50 % of the bounding rectangle, σ = 0.15 cm label noise, 1,000
rectangles; ten scans per object; ~50 samples per chapter-4 line) and are
documented choices elsewhere (sensor noise, miscalibration, ICP thresholds);
``docs/scenarios/pretouch.md`` lists them with the numbers they produce.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from manipgraph.estimator_config import BatchSettings, EstimatorConfig, estimator_field
from manipgraph.scenarios.config import MethodList, ScenarioConfig

PROPOSALS = ("random", "narf", "learned", "info")
Proposal = Literal["random", "narf", "learned", "info"]
ESTIMATORS = ("icp", "graph")
Estimator = Literal["icp", "graph"]
TRAINING_OBJECTS = ("mug", "cup", "bunny", "two_cubes_handle", "tomato_soup_can", "rubiks_cube")


class KinectConfig(ScenarioConfig):
    """The head RGB-D camera: pose, depth noise and the extrinsic miscalibration the scans must recover."""

    distance: float = Field(0.9, gt=0.3, le=3.0, description="m: camera distance to the object's table point")
    elevation: float = Field(1.0, gt=0.2, lt=1.5708, description="rad: viewing elevation above the table")
    focal_px: float = Field(525.0, gt=50, le=2000, description="px: focal length (Kinect v1: 525)")
    image_px: int = Field(240, ge=32, le=640, description="px: side of the (square) cropped depth image")
    depth_sigma: float = Field(0.002, ge=0, le=0.02, description="m: depth noise per pixel along its ray")
    stride: int = Field(2, ge=1, le=8, description="every stride-th pixel row/column enters the object's Kinect pose")
    miscalibration_translation: float = Field(0.012, ge=0, le=0.1, description=(
        "m: σ per axis of the true extrinsic's offset from the nominal one (camera body frame)"))
    miscalibration_rotation: float = Field(0.012, ge=0, le=0.2, description=(
        "rad: σ per axis of the extrinsic's rotation error (camera body frame)"))
    pose_init_translation: float = Field(0.01, ge=0, le=0.05, description=(
        "m: σ of the detector's start for the Kinect-cloud ICP (the object's Kinect pose)"))
    pose_init_rotation: float = Field(0.05, ge=0, le=0.3, description="rad: the same for rotations")
    icp_noise: Literal["surface", "ray"] = Field("surface", description=(
        "noise model the kept Kinect-cloud fit is refined under (frontends.icp.IcpRegistration.register): "
        "'surface', isotropic (point-to-surface); 'ray', σ along each pixel's ray as the depth image has it. "
        "'ray' removes point-to-surface's rotation bias (wallet: 0.011–0.020 rad → 0.001–0.006 rad) but its "
        "range rows leave the slide along a box's visible edge unobserved (1 m prior σ), which the end faces' "
        "points fix under 'surface': the wallet's single-scan graph error went 0.19 → 1.77 cm in trial 0 "
        "(docs/scenarios/pretouch.md)"))
    icp_restarts: tuple[float, ...] = Field((1.0, 2.0), description=(
        "restarts of the Kinect-cloud ICP: from its first fit moved by ± each of these multiples of the "
        "detector's σ (pose_init_*) along each of the 6 axes; the fit with the lowest truncated cost is kept "
        "(empty: the detector-started fit only)"))
    restart_improvement: float = Field(0.2, ge=0, lt=1, description=(
        "a restart replaces the kept Kinect fit only if its truncated cost is lower by more than this fraction "
        "(restarts that find the same minimum differ by micrometres and keep the first fit)"))


class TofConfig(ScenarioConfig):
    """The fingertip ToF sensor (:class:`manipgraph.sim.tof.TofSensor`) and how it scans."""

    sigma: float = Field(0.001, gt=0, le=0.01, description="m: range noise within 1–10 cm (thesis: mm accuracy)")
    clearance: float = Field(0.03, gt=0.005, le=0.15, description=(
        "m: scan height above the highest point of the Kinect cloud"))
    samples: int = Field(60, ge=4, le=2000, description=(
        "samples along a rectangle's perimeter, evenly spaced (thesis ch. 4: about 50 per scan, spaced by size)"))


class ImageConfig(ScenarioConfig):
    """The top-down height image the rectangles live in (made from the Kinect cloud)."""

    pitch: float = Field(0.002, gt=0.0002, le=0.02, description="m: pixel size")
    size: float = Field(0.6, gt=0.1, le=2.0, description="m: side of the square image, centred on the object")
    min_height: float = Field(0.004, gt=0, le=0.05, description="m: a pixel above this height is object, not table")


class IcpConfig(ScenarioConfig):
    """The thesis's ICP (§4.2): point-to-point, a distance threshold and a median-distance outlier rejector."""

    max_correspondence_distance: float = Field(0.03, gt=0, le=0.2, description="m: correspondence threshold")
    median_factor: float = Field(3.0, gt=1, le=20, description=(
        "rejector: correspondences beyond median_factor × the median distance are dropped (PCL's median rejector)"))
    band: float = Field(0.03, gt=0, le=0.1, description=(
        "m: Kinect points within this distance of the perimeter (top view) form the target (Algorithm 1, l. 6–8); "
        "as wide as the correspondence threshold, so that the target holds the scan's true correspondences under "
        "the expected miscalibration (≈ 2 cm of cloud error)"))
    max_iterations: int = Field(50, ge=1, le=1000, description="ICP iterations")
    min_points: int = Field(8, ge=3, le=1000, description="fewer scan or target points: the scan is not matched")


class GraphConfig(ScenarioConfig):
    """The factor graph: extrinsic C(0) and object X(0), Kinect pose, scanning arm G(0), proximity factors."""

    arm_sigma: float = Field(5e-4, gt=0, le=0.01, description="m: σ of the scanning arm's pose (rad: arm_sigma·2)")
    free_samples: int = Field(4, ge=0, le=20, description="free-space samples per beam")
    starts: int = Field(6, ge=0, le=12, description=(
        "a solve without a warm start also starts along this many principal directions of the Kinect prior's "
        "joint covariance of C(0), X(0) and keeps the lowest-cost solution (0: the Kinect pose only)"))
    start_scales: tuple[float, ...] = Field((1.0, 2.0), min_length=1, description=(
        "the starts lie at ± these multiples of σ along each of those directions, nearest first"))
    screen_iterations: int = Field(6, ge=1, le=500, description=(
        "batch iterations per start; the lowest-cost start is then refined to estimator.batch.max_iterations"))
    accept_cost: float = Field(1.5, gt=0, le=100, description=(
        "no further start is tried once a solution's cost per object hit (2·error / hits) is below this"))


class InfoConfig(ScenarioConfig):
    """``info``: the next rectangle maximises the expected information gain on the object pose."""

    candidates: int = Field(32, ge=2, le=2000, description="random candidate rectangles (Algorithm 1's constraints)")
    sigma_points: Literal["unscented", "mean"] = Field("unscented", description=(
        "where the information is evaluated: at ±1σ along each principal direction of the current covariance "
        "and the mean ('unscented'), or at the mean only ('mean': blind to edges, an ablation)"))
    sigma_directions: int = Field(3, ge=1, le=6, description=(
        "'unscented': the largest principal directions used (7 sigma points; all 6 give the same choice in 15 of "
        "16 measured draws, 0.003 nats less gain on average, at half the cost)"))


class LearnedConfig(ScenarioConfig):
    """``learned``: a quadratic ridge regression on depth features, trained on Algorithm 1's labels."""

    train_objects: tuple[str, ...] = Field(TRAINING_OBJECTS, min_length=1, description=(
        "training objects, disjoint from the evaluated ones"))
    train_rectangles: int = Field(1000, ge=10, le=5000, description=(
        "random rectangles per training object (thesis: 1000)"))
    train_trials: int = Field(4, ge=1, le=20, description=(
        "random offsets per rectangle (Algorithm 1's n_trials), drawn from the kinect.miscalibration_* prior"))
    label_sigma: float = Field(0.0015, gt=0, le=0.01, description="m: Algorithm 1's source noise (0.15 cm)")
    ridge: float = Field(1.0, gt=0, le=1e4, description="ridge penalty on the standardised features")
    candidates: int = Field(200, ge=10, le=5000, description="random rectangles scored per object at test time")


class LineConfig(ScenarioConfig):
    """Chapter 4: one straight scan across each object, matched to the reference cloud."""

    samples: int = Field(50, ge=5, le=500, description="samples along the line (thesis: about 50)")
    overhang: float = Field(0.2, ge=0, le=1, description="the line extends this fraction beyond the object at each end")
    match_tolerance: float = Field(0.01, gt=0, le=0.1, description=(
        "m: the scan matched the correct region when its points land within this mean distance of their true place"))
    reference_points: int = Field(4000, ge=100, le=100000, description="points of the reference (Kinect Fusion) cloud")


# Levenberg–Marquardt, 20 iterations, on a problem the Kinect prior keeps well posed (no observability check).
PretouchEstimator = estimator_field(
    EstimatorConfig(kind="lm", batch=BatchSettings(max_iterations=20, check_observability=False)),
    "the estimator of the scan graph, one solve per scan set (docs/estimators.md)")


class PretouchConfig(ScenarioConfig):
    """ToF pre-touch scans of household objects registered to a Kinect cloud, and where to scan."""

    protocol: Literal["regions", "line"] = Field("regions", description=(
        "'regions': chapter 5 (rectangles, Table 5.1); 'line': chapter 4 (one line per object, Table 4.1)"))
    methods: MethodList[Proposal] = Field(PROPOSALS, min_length=1, description="region proposal methods")
    estimators: MethodList[Estimator] = Field(ESTIMATORS, min_length=1, description="per-scan estimators")
    objects: tuple[str, ...] = Field((), description=(
        "objects of a trial (empty: Table 5.1's eight for 'regions', chapter 4's seven for 'line')"))
    scans: int = Field(10, ge=1, le=50, description="rectangles scanned per object and method (thesis: 10)")
    placement: float = Field(0.03, ge=0, le=0.2, description="m: half-range of the object's position on the table")
    kinect: KinectConfig = KinectConfig()
    tof: TofConfig = TofConfig()
    image: ImageConfig = ImageConfig()
    icp: IcpConfig = IcpConfig()
    graph: GraphConfig = GraphConfig()
    estimator: PretouchEstimator
    info: InfoConfig = InfoConfig()
    learned: LearnedConfig = LearnedConfig()
    line: LineConfig = LineConfig()
