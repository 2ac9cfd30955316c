"""Configuration of the ``transparent`` scenario (SilRef, §IV): every free choice a documented field, SI units.

``docs/scenarios/transparent.md`` gives the reason for each value; the simulation's free choices
(mask noise, contact noise, kinematic bias, transparent depth) are the calibrated ones.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from manipgraph.estimator_config import BatchSettings, EstimatorConfig, estimator_field
from manipgraph.scenarios.config import MethodList, ScenarioConfig
from manipgraph.units import deg, mm

METHODS = ("icp", "silref", "graph", "graph_multistart")
ABLATIONS = ("graph_one_view", "silref_silhouette", "silref_cue", "graph_silhouette", "graph_cue")
Method = Literal["icp", "silref", "graph", "graph_multistart", "graph_one_view", "silref_silhouette", "silref_cue",
                 "graph_silhouette", "graph_cue"]
OBJECTS = ("test_tube", "vial", "beaker", "glass", "flask")
SCENE_OBJECTS = {"tbot": OBJECTS, "keypose": ("beaker", "glass", "flask")}


class CameraConfig(ScenarioConfig):
    """The camera: a small pinhole image (silhouette rays are the methods' cost) at a random viewpoint."""

    width: int = Field(160, ge=32, le=1280, description="px: image width")
    height: int = Field(120, ge=24, le=960, description="px: image height")
    focal: float = Field(300.0, gt=50.0, le=3000.0, description="px: focal length (fx = fy, principal point centred)")
    distance_min: float = Field(0.45, gt=0.1, le=2.0, description="m: nearest camera distance to the object centre")
    distance_max: float = Field(0.65, gt=0.1, le=2.0, description="m: farthest camera distance")
    elevation_min: float = Field(deg(-15.0), ge=deg(-80.0), le=deg(80.0), description=(
        "rad (tbot): lowest viewing elevation above the hand's x–y plane (below it the palm hides the object)"))
    elevation_max: float = Field(deg(45.0), ge=deg(-80.0), le=deg(85.0), description="rad (tbot): highest")
    table_elevation_min: float = Field(deg(25.0), gt=0.0, le=deg(85.0), description=(
        "rad (keypose): lowest elevation of the arm camera above the table (KeyPose's views look down)"))
    table_elevation_max: float = Field(deg(65.0), gt=0.0, le=deg(85.0), description="rad (keypose): highest")
    views: int = Field(2, ge=1, le=8, description=(
        "images of the same instant (TBot: two static cameras; KeyPose: arm-camera views); SilRef and ICP refine "
        "on the first, as the paper scores every image alone; the graph fuses them all"))
    view_separation_min: float = Field(deg(60.0), ge=0.0, le=deg(180.0), description=(
        "rad: azimuth between consecutive views, at least"))
    view_separation_max: float = Field(deg(120.0), ge=0.0, le=deg(180.0), description="rad: at most")
    aim_sigma: float = Field(0.01, ge=0.0, le=0.05, description="m: the camera aims at the object centre ± this")
    background_gap: float = Field(0.3, gt=0.0, le=3.0, description=(
        "m (tbot): a background wall this far behind the object, facing the camera (what the depth camera sees "
        "through the glass); keypose: the table"))


class NoiseConfig(ScenarioConfig):
    """SilRef §IV-A2: every combination of a rotation about a random axis and a translation along a random
    direction by a fraction of the object's size (its largest extent)."""

    rotations: tuple[float, ...] = Field((deg(5.0), deg(20.0), deg(40.0)), min_length=1, description="rad")
    translations: tuple[float, ...] = Field((0.25, 0.5, 0.75), min_length=1, description="fractions of the size")


class MaskConfig(ScenarioConfig):
    """The detectors as mask-noise models (SilRef §IV-D2)."""

    sam2_max_grow_px: int = Field(2, ge=0, le=5, description="px: SAM2 dilates or erodes by 1..this (uniform)")
    sam2_jagged: float = Field(0.3, ge=0.0, le=1.0, description="SAM2: flip probability in the boundary band")
    sam2_fail_rate: float = Field(0.2, ge=0.0, le=1.0, description=(
        "SAM2: per-image probability of a propagation failure (part of the object lost or part of its "
        "surroundings taken in; manipgraph.sim.transparent.sam2_failure)"))
    sam2_fail_fraction: float = Field(0.5, gt=0.0, lt=1.0, description=(
        "SAM2: a failure loses / takes in up to this fraction of the object's pixels / extent"))
    yolo_scale: int = Field(4, ge=1, le=16, description="YOLOv8: mask predicted at 1/this resolution, upsampled")
    yolo_fingers_ignored: float = Field(0.5, ge=0.0, le=1.0, description=(
        "YOLOv8: probability that the fingers are not cut out of the mask"))
    yolo_miss_rate: float = Field(0.15, ge=0.0, le=1.0, description=(
        "YOLOv8: probability of no detection (every mask-based method then keeps the start, as SilRef scores it)"))


class TactileConfig(ScenarioConfig):
    """The hand's contacts and the kinematic chain that places them in the camera frame."""

    gripper: Literal["four_finger", "parallel"] = Field("four_finger", description=(
        "four_finger: the 13-pad hand; parallel: two jaws, coplanar contacts (SilRef eq. 3)"))
    contact_tol: float = Field(mm(2.0), gt=0.0, le=mm(10.0), description="m: a pad this near the surface touches")
    contact_sigma: float = Field(mm(3.0), gt=0.0, le=mm(20.0), description=(
        "m: per-contact noise (pad resolution, joint encoders), per axis"))
    bias_translation: float = Field(mm(7.0), ge=0.0, le=mm(30.0), description=(
        "m: per-scene kinematic bias of the hand in the camera frame (arm calibration), per axis σ"))
    bias_rotation: float = Field(deg(3.0), ge=0.0, le=deg(20.0), description="rad: its rotation, per axis σ")
    gross_rate: float = Field(0.15, ge=0.0, le=1.0, description=(
        "per-scene probability of a gross calibration error on top of the bias (the hand's reported pose off by "
        "centimetres: a stale hand–eye calibration, a joint offset after a collision)"))
    gross_translation: float = Field(mm(40.0), ge=0.0, le=0.2, description=(
        "m: per-axis σ of that gross error's translation (its rotation is not modelled)"))
    tilt_max: float = Field(deg(6.0), ge=0.0, le=deg(30.0), description="rad: object axis off the hand axis")
    offset_max: float = Field(mm(4.0), ge=0.0, le=mm(20.0), description="m: object axis off the palm centre")
    palm_gap_max: float = Field(mm(4.0), ge=0.0, le=mm(30.0), description="m: the object's bottom above the palm")


class DepthConfig(ScenarioConfig):
    """Transparent depth (:class:`manipgraph.sim.transparent.TransparentDepth`) and the ICP baseline."""

    edge_px: int = Field(2, ge=1, le=10, description="px: band inside the silhouette edge where returns occur")
    p_edge: float = Field(0.05, ge=0.0, le=1.0, description="probability that a band pixel returns the object")
    edge_bias: float = Field(mm(40.0), ge=0.0, le=0.1, description="m: mean extra range of those returns")
    sigma: float = Field(mm(2.0), ge=0.0, le=0.02, description="m: range noise of every return")
    icp_max_distance: float = Field(0.02, gt=0.0, le=0.5, description="m: open3d ICP correspondence distance")
    icp_iterations: int = Field(50, ge=1, le=1000, description="open3d ICP iterations")


class SilrefConfig(ScenarioConfig):
    """SilRef as published (§III, §IV-A1)."""

    lr: float = Field(0.005, gt=0.0, le=1.0, description="Adam learning rate (paper: 0.005)")
    iterations: int = Field(100, ge=1, le=10000, description="Adam iterations (paper: 100)")
    points: int = Field(500, ge=50, le=20000, description="model points P (the rendered surface's stand-in)")
    coplanar: float = Field(0.95, gt=0.5, lt=1.0, description="eq. 3 when the two largest eigenvalues hold this")
    beta: float = Field(10.0, ge=1.0, le=1000.0, description="eq. 4: hovering costs 1/β (not stated in the paper)")


class GraphConfig(ScenarioConfig):
    """The factor graph (silhouette + tactile contact or supporting surface + the hand's kinematic prior)."""

    samples: int = Field(300, ge=50, le=20000, description="model surface samples of the silhouette factor")
    ray_budget: int = Field(250, ge=20, le=100000, description=(
        "at most about this many rays: the mask is thinned with the smallest stride that fits (both methods)"))
    sigma_silhouette: float = Field(mm(2.0), gt=0.0, le=0.05, description=(
        "m: RMS ray–point distance of a detected silhouette (about a pixel at the working distance)"))
    sigma_surface: float = Field(mm(2.0), gt=0.0, le=0.05, description="m: scale of the supporting-surface loss")
    prior_rotation: float = Field(0.5, gt=0.0, le=10.0, description="rad: σ of the start as a prior on X")
    prior_translation: float = Field(0.5, gt=0.0, le=10.0, description=(
        "fraction of the object size: σ of the start's translation as a prior on X"))
    occluders: bool = Field(True, description=(
        "TBot: the silhouette factors know the hand (its palm and phalanges as boxes at the measured joints, placed "
        "by the reported hand pose; factors.silhouette occluders): a model sample behind a finger is not seen, not "
        "lost from the mask"))
    starts: int = Field(3, ge=1, le=8, description=(
        "graph_multistart: the start, its flip about the hand/table axis and about the view axis"))


# LM for 30 iterations, ended at a relative decrease of 1e-4 (the silhouette's correspondences switch below it).
TransparentEstimator = estimator_field(
    EstimatorConfig(kind="lm", batch=BatchSettings(max_iterations=30, relative_tol=1e-4)),
    "the estimator of the graph methods, one solve per start (docs/estimators.md)")


class TransparentConfig(ScenarioConfig):
    """SilRef's transparent-object pose refinement on simulated TBot / KeyPose scenes."""

    methods: MethodList[Method] = Field(METHODS, min_length=1, description="methods run on every trial")
    scene: Literal["tbot", "keypose"] = Field("tbot", description="in the hand (tactile) or on a table (surface)")
    masks: Literal["exact", "sam2", "yolo"] = Field("sam2", description="silhouette quality (SilRef Table II rows)")
    objects: tuple[Literal["test_tube", "vial", "beaker", "glass", "flask"], ...] | None = Field(
        None, min_length=1, description=(
            "objects drawn from (uniformly) per trial; default: the scene's set (tbot: all five, the Tracebot lab "
            "glassware; keypose: the containers beaker, glass, flask — KeyPose's objects are bottles, cups and "
            "mugs, no test tubes or vials)"))
    camera: CameraConfig = CameraConfig()
    noise: NoiseConfig = NoiseConfig()
    mask: MaskConfig = MaskConfig()
    tactile: TactileConfig = TactileConfig()
    depth: DepthConfig = DepthConfig()
    silref: SilrefConfig = SilrefConfig()
    graph: GraphConfig = GraphConfig()
    estimator: TransparentEstimator

    @property
    def object_set(self) -> tuple[str, ...]:
        """The objects a trial draws from: ``objects``, or the scene's default set."""
        return self.objects if self.objects is not None else SCENE_OBJECTS[self.scene]
