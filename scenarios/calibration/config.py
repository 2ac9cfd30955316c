"""Configuration of the ``calibration`` scenario (every error source is a documented field, SI units).

The defaults reproduce the RGB-D/proximity thesis, §4.1 and Table 4.1; see
``docs/scenarios/calibration.md`` for why each magnitude was chosen.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from manipgraph.estimator_config import BatchSettings, EstimatorConfig, estimator_field
from manipgraph.scenarios.config import MethodList, ObjectSpec, ScenarioConfig
from manipgraph.units import deg, mm

METHODS = ("seed_translation_svd", "graph")
Method = Literal["seed_translation_svd", "graph"]


class SceneConfig(ScenarioConfig):
    """Cubes on the table (z = 0 is the table top, robot base frame) and the RGB-D camera that sees them."""

    n_cubes: int = Field(5, ge=3, le=8, description="cubes on the table (all are seen; 0 … n_cubes are touched)")
    area_center: tuple[float, float] = Field((0.65, 0.0), description="m: centre of the cube area (x, y)")
    area_half: float = Field(0.11, gt=0.0, le=0.3, description="m: cubes are placed in a square of this half side")
    min_spacing: float = Field(0.08, gt=0.03, le=0.2, description=(
        "m: least centre distance between cubes (thesis: room for the open gripper between them)"))
    camera_eye: tuple[float, float, float] = Field((1.3, 0.4, 0.65), description="m: true camera centre")
    camera_target: tuple[float, float, float] = Field((0.65, 0.0, 0.0), description="m: where it looks")
    fx: float = Field(570.0, gt=100.0, le=2000.0, description="px: focal length (Asus Xtion, 640 × 480)")
    crop: int = Field(48, ge=16, le=200, description="px: side of the image window rendered around each cube")


class ErrorModel(ScenarioConfig):
    """The simulated error sources (standard deviations unless named otherwise)."""

    extrinsic_translation: float = Field(0.03, ge=0.0, le=0.2, description=(
        "m: length of the believed camera's translation error (random direction; thesis: 'typical 3cm')"))
    extrinsic_rotation_max: float = Field(deg(15.0), ge=0.0, le=deg(30.0), description=(
        "rad: the rotation error's angle is uniform in [0, this] about a random axis (thesis: 'as much as 15°')"))
    pivot_sigma: float = Field(0.05, ge=0.0, le=0.5, description=(
        "m: the rotation error turns about the AR tag, held at the cube area centre ± this per axis"))
    depth_sigma_1m: float = Field(mm(1.6), ge=0.0, le=0.02, description=(
        "m: depth noise at 1 m; it grows as z² (structured-light RGB-D cameras)"))
    placement_yaw_sigma: float = Field(deg(1.0), ge=0.0, le=deg(10.0), description=(
        "rad: yaw of a cube away from the robot axes as placed by hand"))
    centering_step: float = Field(mm(4.0), ge=0.0, le=0.02, description=(
        "m: Δ_X / Δ_Y of Algorithm 1's centring moves; the hand stops on this grid"))
    contact_offset_max: float = Field(mm(12.5), ge=0.0, le=mm(12.5), description=(
        "m: a closing lands uniformly within ± this of the face centre along the face (half an edge: "
        "anywhere the finger sensor still meets the face)"))
    ir_sigma: float = Field(mm(2.0), gt=0.0, le=0.01, description=(
        "m: IR proximity noise of the finger sensors (balance of x6 against x14, tip sensors on the table)"))
    encoder_sigma: float = Field(mm(0.2), ge=0.0, le=0.005, description="m: finger opening reading noise")
    arm_sigma: float = Field(mm(0.5), ge=0.0, le=0.01, description=(
        "m: arm kinematic error of the reported hand position, per axis and touch"))


class GraphConfig(ScenarioConfig):
    """The factor-graph method: noise models of the vision factors and of the cubes' placement."""

    n_samples: int = Field(2000, ge=100, le=5000, description="model surface samples of the visible-centroid model")
    centroid_sigma: float = Field(mm(1.0), gt=0.0, le=0.02, description=(
        "m: floor of the seen centroid's noise per axis (depth sampling the faces unevenly, the model does not)"))
    table_sigma: float = Field(mm(1.0), gt=0.0, le=0.02, description=(
        "m: a cube's centre height above the table top (flatness, placement)"))
    matcher_runs: int = Field(1, ge=1, le=10, description="RANSAC runs of the feature matcher per cube cloud")
    orientation_gate: float = Field(deg(20.0), gt=0.0, le=deg(45.0), description=(
        "rad: a matched cube orientation farther than this from the robot axes under the believed camera is "
        "a matcher failure and is left out (the calibration error is ≤ 15°)"))
    matcher_iterations: int = Field(5000, ge=100, le=1000000, description=(
        "RANSAC iterations per run (a cube cloud is ~100 voxels: a few thousand suffice)"))


# Powell's dogleg: the contacts are stiff (0.2 mm) and may sit at a face's edge, where LM's damping cannot shorten
# an overshooting step enough (scenarios.calibration.methods); the problem is well posed (no observability check).
CalibrationEstimator = estimator_field(
    EstimatorConfig(kind="dogleg", batch=BatchSettings(check_observability=False)),
    "the estimator of the graph method, one solve per set of touched cubes (docs/estimators.md)")


class CalibrationConfig(ScenarioConfig):
    """Camera extrinsic corrected by touch (RGB-D/proximity thesis, §4.1, Algorithm 1, Table 4.1)."""

    methods: MethodList[Method] = Field(METHODS, min_length=1, description="methods run on every trial")
    object: ObjectSpec = Field(ObjectSpec(name="calibration_cube"), description=(
        "the touched cubes: a cube centred in O with symmetry=cube declared (catalogue cube, or a mesh/URDF); "
        "errors.contact_offset_max ≤ half its edge"))
    scene: SceneConfig = SceneConfig()
    errors: ErrorModel = ErrorModel()
    graph: GraphConfig = GraphConfig()
    estimator: CalibrationEstimator
