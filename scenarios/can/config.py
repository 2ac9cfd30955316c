"""Configuration of the ``can`` scenario: the Tiago GelSight thesis's 16-parameter setup (§4.3.1) as fields.

Every range is the half-width ``a`` of a uniform draw ``U(−a, a)`` per axis,
in metres and radians (the thesis writes millimetres).  The defaults are the
thesis's values, with one reading to note: the thesis states the image error
as "5 centimeters" in its text and as ``U([−5, 5])`` (millimetres) in eq. 4.4;
the default is the formula, ±5 mm, and ``--set image.translation=0.05`` runs
the ±50 mm reading (see ``docs/scenarios/can.md``).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from manipgraph.estimator_config import BatchSettings, EstimatorConfig, estimator_field
from manipgraph.scenarios.config import MethodList, ObjectSpec, ScenarioConfig, ordered

METHODS = ("image", "seed_icp", "seed_icp_height_filter", "graph", "graph_two_gelsight")
Method = Literal["image", "seed_icp", "seed_icp_height_filter", "graph", "graph_two_gelsight"]


class ImageError(ScenarioConfig):
    """Image pose error ``T_ground_truth→image = T(X, Θ)`` (eq. 4.4), in the can frame."""

    translation: float = Field(0.005, ge=0, le=0.1, description=(
        "m: X ~ U(±translation)³ (eq. 4.4: ±5 mm; the text's '5 centimeters' is 0.05)"))
    rotation: float = Field(0.1, ge=0, le=0.5, description="rad: Θ ~ U(±rotation)³ (eq. 4.4: ±0.1 rad)")


class SupportError(ScenarioConfig):
    """Sensor-support (proprioception) error ``T_ground_truth→sensor_support = T(X, Θ)`` (eq. 4.5), can frame."""

    translation: float = Field(0.001, ge=0, le=0.05, description="m: X ~ U(±translation)³ (eq. 4.5: ±1 mm)")
    rotation: float = Field(0.05, ge=0, le=0.5, description="rad: Θ ~ U(±rotation)³ (eq. 4.5: ±0.05 rad)")


class PlacementConfig(ScenarioConfig):
    """Where the GelSight touches the can (eq. 4.6): α, δ ~ U(−π, π), h ~ U(±height), d ~ U(depth_min, depth_max)."""

    height: float = Field(0.05, gt=0, le=0.06, description=(
        "m: half-range of h, the pad centre's height along the can axis (thesis: ±50 mm, the whole can)"))
    depth_min: float = Field(0.030, ge=0.029, le=0.035, description=(
        "m: smallest d; the pad's gel surface sits 2r − d from the axis, so d − r is its indentation"))
    depth_max: float = Field(0.032, ge=0.029, le=0.035, description="m: largest d (thesis: r + 2 mm)")
    filter_height: float = Field(0.02, gt=0, le=0.06, description=(
        "m: seed_icp_height_filter grasps within ±filter_height of the middle (thesis Fig. 4.8: a 4 cm band)"))
    second_sensor_error: Literal["independent", "shared"] = Field("independent", description=(
        "graph_two_gelsight: the opposite pad's support error is drawn on its own ('independent', eq. 4.5 per "
        "sensor) or is the first pad's ('shared': both fingers off by the same arm error)"))

    _depth_range = ordered("depth_min", "depth_max")


class GelSightConfig(ScenarioConfig):
    """The simulated GelSight output (pad: :data:`manipgraph.robots.sensors.GELSIGHT`)."""

    stride: int = Field(4, ge=1, le=32, description="every stride-th pixel row/column becomes a patch point")
    depth_sigma: float = Field(2e-5, gt=0, le=1e-3, description="m: depth noise per pixel")
    correlation_length: float = Field(1e-4, ge=0, le=1e-3, description=(
        "m: length ℓ of the pixel noise's Gaussian autocorrelation (neighbouring pixels share the gel); the "
        "patch σ follows from it (docs/tactile-noise.md); 0: independent pixels"))


class SeedIcpConfig(ScenarioConfig):
    """The thesis's open3d ICP (§4.3.2): point-to-point, the patch against the can's point cloud."""

    max_correspondence_distance: float = Field(0.02, gt=0, le=0.2, description="m: open3d ICP threshold")
    model_points: int = Field(20000, ge=100, le=100000, description="points of the can's surface cloud (the target)")
    max_iterations: int = Field(50, ge=1, le=1000, description="open3d ICP iterations")


class GraphConfig(ScenarioConfig):
    """The factor-graph methods: vision pose + sensor-pose priors + dense tactile patch factors."""

    patch_sigma: float | None = Field(None, gt=0, le=5e-3, description=(
        "m: σ of each patch point in its factor; unset: the sensor model's (the pixel σ × √f of "
        "gelsight.correlation_length, docs/tactile-noise.md); a value below it is raised to it"))
    point_kernel: Literal["huber", "cauchy", "none"] = Field("huber", description=(
        "per-point IRLS kernel of the tactile patch factor ('none': plain least squares)"))
    point_k: float = Field(1.345, gt=0, description="per-point kernel width (whitened units)")


# Powell's dogleg: its trust region shrinks where a 20 µm-σ patch makes Levenberg–Marquardt's bounded damping too
# weak to stop a bad first step (docs/scenarios/can.md); an online kind tracks the trial as one step.
CanEstimator = estimator_field(EstimatorConfig(kind="dogleg", batch=BatchSettings(max_iterations=50)),
                               "the estimator of the graph methods (docs/estimators.md)")


class CanConfig(ScenarioConfig):
    """Tomato-soup can pose from an image estimate and a GelSight patch (Tiago GelSight thesis, §4.3)."""

    methods: MethodList[Method] = Field(METHODS, min_length=1, description="methods run on every trial")
    object: ObjectSpec = Field(ObjectSpec(name="tomato_soup_can"), description=(
        "the can: a cylinder about z, declared so (catalogue object, or a mesh/URDF with symmetry=cylinder_z or "
        "cylinder_z_flip) whose radius puts the pad depths placement.depth_min … depth_max 0–5 mm into it "
        "(eq. 4.6's d is in absolute metres)"))
    workspace_center: tuple[float, float, float] = Field((0.6, 0.0, 0.8), description=(
        "m: centre of the box the true can position is drawn from (robot base frame)"))
    workspace_half_extent: float = Field(0.1, ge=0, le=1.0, description="m: half-size of that box per axis")
    image: ImageError = ImageError()
    support: SupportError = SupportError()
    placement: PlacementConfig = PlacementConfig()
    gelsight: GelSightConfig = GelSightConfig()
    seed_icp: SeedIcpConfig = SeedIcpConfig()
    graph: GraphConfig = GraphConfig()
    estimator: CanEstimator
