"""Configuration of the ``inhand`` scenario (the in-hand RGB+GelSight paper, §VII).

Every free choice the thesis leaves open is a field with its documented
default; ``docs/scenarios/inhand.md`` lists them and how they were chosen.
Lengths in metres, angles in radians.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from manipgraph.estimator_config import BatchSettings, EstimatorConfig, estimator_field
from manipgraph.scenarios.config import MethodList, ScenarioConfig, ordered
from manipgraph.units import deg, mm

METHODS = ("template", "graph")
Method = Literal["template", "graph"]
#: The thesis's Fig. 11 sensor sets: GS = GelSight pads 1 and 2, Cam = palm cameras 1 and 2.
SENSOR_SETS = {"GS12+Cam12": ("palm_camera_1", "palm_camera_2", "gelsight_left", "gelsight_right"),
               "Cam12": ("palm_camera_1", "palm_camera_2"),
               "GS12": ("gelsight_left", "gelsight_right"),
               "GS12+Cam1": ("palm_camera_1", "gelsight_left", "gelsight_right"),
               "GS12+Cam2": ("palm_camera_2", "gelsight_left", "gelsight_right")}
#: The objects the scenario can hand over (``world.SUBJECTS``): series A's, then series B's in Table 1 order.
SUBJECT_NAMES = ("two_cubes_handle", "test_tube", "crystal_tube", "plastic_bolt", "bearing_shaft", "metal_fixture")
SensorSet = Literal["GS12+Cam12", "Cam12", "GS12", "GS12+Cam1", "GS12+Cam2"]


class HandoverConfig(ScenarioConfig):
    """The random handover: the in-hand pose drawn on the grasp family, uniform in every parameter."""

    slide: float = Field(mm(25.0), ge=0, le=0.05, description=(
        "m: |slide| along the grasped bar (the two-cube object's bar leaves ±25 mm between the cubes and the pads)"))
    offset: float = Field(mm(5.0), ge=0, le=0.01, description="m: |offset| across the bar in the pad plane")
    penetration_min: float = Field(mm(0.2), ge=0, le=mm(1.5), description="m: smallest pad indentation")
    penetration_max: float = Field(mm(1.0), ge=0, le=mm(1.5), description="m: largest pad indentation (grasp force)")

    _penetration = ordered("penetration_min", "penetration_max")


class CameraConfig(ScenarioConfig):
    """Palm cameras (ELP, 90° field of view kept): template resolution and the observed one (an integer multiple)."""

    template_width: int = Field(64, ge=16, le=256, multiple_of=4, description=(
        "px: template and encoder width (height = 9/16 of it; 64 × 36 gives the thesis's 16 × 9 × 8 features)"))
    observed_factor: int = Field(2, ge=1, le=4, description=(
        "the cameras' masks are this many times finer than the templates (block-averaged for the matcher, "
        "full resolution for the silhouette factors)"))
    occlude: bool = Field(True, description=(
        "the 2F-85's inner fingers and pads hide the object from the palm cameras (boxes from the gripper's "
        "kinematics, sim.templates.FingerBox); the template banks stay occluder-free"))
    category_min_pixels: int = Field(81, ge=1, description=(
        "px at the observed resolution: a camera whose visible object pixels (after the fingers, before noise) "
        "are fewer does not see the object — grasp category II; 81 = (2·4 + 1)², the square that the "
        "calibrated ±4 px erosion can remove entirely"))


class MaskNoiseConfig(ScenarioConfig):
    """The segmentation noise standing in for the thesis's MiDaS + RAFT (its §IV noise kinds), at observed pixels."""

    grow_px: int = Field(4, ge=0, le=6, description=(
        "px: the mask is eroded or dilated by an integer drawn uniformly in [−grow_px, grow_px] "
        "(too much / too little background removed)"))
    jagged: float = Field(0.3, ge=0, le=1, description="probability of flipping each pixel of the boundary band")
    dropout_probability: float = Field(1.0, ge=0, le=1, description=(
        "probability per camera that a part of the object is lost (the thesis's Fig. 9 case 6: black background)"))
    dropout_fraction: float = Field(1.0, gt=0, le=1, description=(
        "radius of the lost disc as a fraction of the silhouette's larger half-extent"))
    refraction_dropout_probability: float = Field(0.5, ge=0, le=1, description=(
        "probability of a second lost disc for a glass object (series B's test tubes): refraction hides a part "
        "(the paper's Fig. 15b)"))
    reflection_dropout_probability: float = Field(0.5, ge=0, le=1, description=(
        "probability of a second lost disc for a shiny metal object (series B's shaft and fixture): a dominating "
        "reflection is taken for moving background (the paper's Fig. 15a)"))


class GelSightConfig(ScenarioConfig):
    """The fingertip GelSight images."""

    rows: int = Field(48, ge=8, le=240, multiple_of=4, description="px: depth-image rows (the pad's 13.9 mm)")
    cols: int = Field(64, ge=8, le=320, multiple_of=4, description="px: depth-image columns (the pad's 18.6 mm)")
    depth_sigma: float = Field(2e-5, ge=0, le=1e-3, description="m: depth noise per contact pixel")
    contact_grow_px: int = Field(8, ge=0, le=10, description=(
        "px: the real gel's contact area is larger than the rigid simulation's (the thesis's Fig. 16): the "
        "observed contact region is dilated by this many pixels at the region's mean depth"))


class MatcherConfig(ScenarioConfig):
    """The template matcher: encoders, the coarse grid (the thesis's 5 mm / 5°) and the fine search (1 mm / 1°)."""

    encoder: Literal["learned", "pca"] = Field("learned", description=(
        "'learned': the shipped autoencoders (manipgraph train-matcher); 'pca': principal components of the bank"))
    sensors: SensorSet = Field("GS12+Cam12", description="sensor set compared (the thesis's Fig. 11 ablation)")
    coarse_angle: float = Field(deg(5.0), gt=0, le=deg(45.0), description="rad: coarse θ step")
    coarse_length: float = Field(mm(5.0), gt=0, le=mm(25.0), description="m: coarse slide / offset step")
    penetrations: tuple[float, ...] = Field((mm(0.4), mm(0.8)), min_length=1, description=(
        "m: the bank's penetration levels (the thesis's range of grasp forces)"))
    fine_angle: float = Field(deg(1.0), gt=0, le=deg(10.0), description="rad: fine θ step")
    fine_length: float = Field(mm(1.0), gt=0, le=mm(5.0), description="m: fine slide / offset step")
    fine_penetration: float = Field(mm(0.2), gt=0, le=mm(1.0), description="m: fine penetration step")
    fine_window: int = Field(3, ge=0, le=10, description="fine candidates on each side of the current best")
    fine_passes: int = Field(1, ge=0, le=5, description="coordinate-search passes over the four parameters")


class GraphConfig(ScenarioConfig):
    """The factor graph per hypothesis: silhouettes from both cameras, tactile patches from both pads."""

    hypotheses: int = Field(3, ge=1, le=10, description="template top-k (coarse, non-maximum suppressed) as starts")
    silhouette_sigma: float = Field(mm(1.0), gt=0, le=0.02, description=(
        "m: RMS ray–point distance of a silhouette as a whole (covers the mask noise)"))
    silhouette_point_weight: float = Field(1.0, ge=0, le=1, description=(
        "weight of the silhouette loss's visible points outside the mask (SilRef: 1; factors.silhouette "
        "point_weight)"))
    silhouette_scale: float | None = Field(mm(5.0), gt=0, le=0.05, description=(
        "m: Geman–McClure scale of each silhouette ray–point pair (None: SilRef's squares): a lost part of a mask "
        "or a grown rim costs about its area, not its size squared (factors.silhouette scale); the boundary "
        "noise's reach, mask_noise.grow_px at the objects' ~1.2 mm per observed pixel"))
    silhouette_stride: int = Field(1, ge=1, le=8, description="every stride-th mask row/column becomes a ray")
    silhouette_samples: int = Field(1500, ge=50, le=5000, description="model surface samples of each silhouette factor")
    occluders: bool = Field(True, description=(
        "with camera.occlude, the silhouette factors know the fingers (their boxes at the measured opening, in "
        "each palm camera's frame; factors.silhouette occluders): a model sample behind a finger is not seen, "
        "not lost from the mask"))
    mask_faults: int = Field(1, ge=0, le=4, description=(
        "lost discs per palm-camera mask that the silhouette likelihood allows (factors.silhouette faults: a "
        "max-mixture of 'mask right' and 'a part lost'); 0 is the fault-unaware model"))
    fault_radius: float = Field(1.0, gt=0, le=2, description=(
        "a lost disc's radius as a fraction of the silhouette's larger half-extent (the segmenter's failure size; "
        "the simulation's mask_noise.dropout_fraction)"))
    fault_margin_px: float = Field(4.0, ge=0, le=20, description=(
        "px at the observed resolution added to a lost disc's radius: the boundary noise's reach (mask_noise.grow_px)"))
    boundary_px: int = Field(4, ge=0, le=10, description=(
        "px at the observed resolution: each palm-camera mask's boundary may be grown or eroded as a whole by up to "
        "this much (factors.silhouette boundary_px: one offset per view in the max-mixture; mask_noise.grow_px); "
        "0 with mask_faults 0 is the fault-unaware model"))
    fault_prior: float = Field(0.5, gt=0, lt=1, description=(
        "probability that a mask lost a part (a disc is excused when its points cost more than ln((1 − p)/p))"))
    patch_sigma: float = Field(1e-4, gt=0, le=5e-3, description=(
        "m: σ of each tactile-patch point (covers the gel and the pixel grid, not only the depth noise)"))
    pixel_noise: float = Field(2e-5, gt=0, le=1e-3, description=(
        "m: the GelSight's pixel depth noise, for dropping the pixels at the contact's rim whose reading the noise "
        "decides (frontends.tactile censoring; the simulation's gelsight.depth_sigma)"))
    patch_erode_px: int = Field(8, ge=0, le=20, description=(
        "px: each pad's contact region is eroded by this much before it becomes patch points — the gel's known "
        "over-reported contact boundary (set it to the sensor's contact-area growth, gelsight.contact_grow_px)"))
    patch_stride: int = Field(4, ge=1, le=16, description="every stride-th depth pixel becomes a patch point")
    matcher_prior: float = Field(0.8, gt=0, lt=1, description=(
        "prior probability that the matcher's fine-searched best is the right start, the others sharing the rest "
        "(methods.start_log_prior): template's success on the calibration sweep (seed 0, 16/20); weaker, the "
        "silhouettes pick series B's tubes end for end even on intact masks (docs/scenarios/inhand.md)"))
    flip_starts: bool = Field(False, description=(
        "series B: each start also turned end for end (methods.flip).  Off: under the calibrated drop-out the "
        "sensor factors prefer the wrong end more often than the matcher's features do (docs/scenarios/inhand.md)"))
    start_prior: bool = Field(True, description=(
        "each start also enters as a front-end pose prior, uniform over ±1 coarse grid step around it "
        "(the matcher's suppression neighbourhood: ±5 mm / ±5°)"))


# Levenberg–Marquardt, 60 iterations per start.
InHandEstimator = estimator_field(EstimatorConfig(kind="lm", batch=BatchSettings(max_iterations=60)),
                                  "the estimator of the graph method, one solve per start (docs/estimators.md)")


class InHandConfig(ScenarioConfig):
    """In-hand pose after a handover, from palm-camera masks and GelSight depth (the in-hand RGB+GelSight paper)."""

    methods: MethodList[Method] = Field(METHODS, min_length=1, description="methods run on every trial")
    series: Literal["A", "B"] = Field("A", description=(
        "A: the two-cube object with a handle, random handovers (the thesis's Fig. 9); B: the five objects of its "
        "Table 1 (translucent and crystal test tubes, plastic bolt, bearing shaft, metal fixture), in turn"))
    object: Literal["series", *SUBJECT_NAMES] = Field("series", description=(
        "the object handed over: 'series' = the series' own (series B: its five in turn, by trial seed modulo 5), "
        "or one of them by catalogue name (a Table 1 column of its own: 15 trials per object)"))
    handover: HandoverConfig = HandoverConfig()
    camera: CameraConfig = CameraConfig()
    mask_noise: MaskNoiseConfig = MaskNoiseConfig()
    gelsight: GelSightConfig = GelSightConfig()
    matcher: MatcherConfig = MatcherConfig()
    graph: GraphConfig = GraphConfig()
    estimator: InHandEstimator
