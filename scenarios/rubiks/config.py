"""Configuration of the ``rubiks`` scenario (every error source is a documented field, SI units).

The defaults are the calibration to the pre-touch Rubik's cube thesis, Table
3.1 (see ``docs/scenarios/rubiks.md`` for why each value was chosen).

There is no ``object`` key: the experiment solves a Rubik's cube, so the object is
the 57 mm cube by definition (its faces, sub-cubes and Kociemba moves are the
state being estimated); the other scenarios take a user object.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator

from manipgraph.estimator_config import estimator_field
from manipgraph.io.rig import GRASP_ESTIMATOR
from manipgraph.scenarios.config import MethodList, ScenarioConfig, ordered

METHODS = ("baseline", "pretouch_reset", "graph_online", "graph_batch")
Method = Literal["baseline", "pretouch_reset", "graph_online", "graph_batch"]


class ErrorModel(ScenarioConfig):
    """The simulated error sources (standard deviations unless named otherwise)."""

    regrasp_sigma: float = Field(1.8e-3, ge=0, le=0.02, description=(
        "m: in-hand x and z offset added when a gripper closes on the cube (regrasp execution error), per axis"))
    regrasp_sigma_rot: float = Field(0.0087, ge=0, le=0.2, description=(
        "rad: in-hand rotation about the pinch axis added at each grasp (0.5°)"))
    pinch_sigma: float = Field(2e-4, ge=0, le=0.005, description=(
        "m / rad: what the pinch leaves of the offset along the pinch axis and of the tilt about x, z"))
    turn_slip_sigma: float = Field(2.8e-3, ge=0, le=0.02, description=(
        "m: in-hand x and z slip of the holding gripper during one face turn, per axis"))
    pickup_sigma: float = Field(2e-3, ge=0, le=0.02, description=(
        "m: in-hand x and z offset after the initial pick-up, per axis"))
    calibration_sigma: float = Field(1e-3, ge=0, le=0.02, description=(
        "m: fixed error per trial of each arm's base pose, translation at the workspace pivot, per axis"))
    calibration_sigma_rot: float = Field(0.0087, ge=0, le=0.1, description=(
        "rad: fixed error per trial of each arm's base pose, rotation about the workspace pivot, per axis "
        "(0.5° per axis, ~0.9° in all)"))
    encoder_sigma: float = Field(2e-4, ge=0, le=0.01, description="rad: joint encoder noise (arm and finger joints)")
    tof_sigma: float = Field(1e-3, gt=0, le=0.01, description="m: ToF range noise at 1–10 cm (VL6180x: mm accuracy)")
    spurious_rate: float = Field(1e-3, ge=0, le=0.5, description=(
        "probability per ToF reading of a spurious return at a uniformly random range"))
    missed_edge_rate: float = Field(7e-3, ge=0, le=1, description=(
        "probability per scan that the first readings over the cube edge return nothing (missed edge)"))
    missed_edge_readings: int = Field(5, ge=1, le=20, description="readings lost in a missed edge")


class ScanConfig(ScenarioConfig):
    """The thesis's pre-regrasp scan (ch. 3.4) with the fingertip ToF module whose beam is normal to a face."""

    readings: int = Field(24, ge=4, le=200, description="ToF readings during the closing sweep (30 Hz)")
    standoff: float = Field(0.03, ge=0.01, le=0.09, description="m: planned range of the final (closed) reading")
    edge_threshold: float = Field(0.02, gt=0, le=0.2, description=(
        "m: change of the sensed distance that marks the cube edge (pre-touch reset)"))
    mount: str = Field("tof_tip", description="name of the fingertip ToF module used for the scan")


class GraphConfig(ScenarioConfig):
    """Factor-graph methods: noise models, robust kernel and the per-beam validation gate."""

    robust: Literal["huber", "cauchy", "tukey", "geman_mcclure", "dcs", "welsch"] = "huber"
    robust_k: float = Field(1.345, gt=0, description="robust kernel width in whitened units")
    gate: float = Field(0.016, gt=0, le=0.05, description=(
        "m: a beam whose residual at the predicted pose exceeds this is left out of the graph"))
    free_samples: int = Field(3, ge=0, le=20, description="free-space samples per beam of the proximity factor")
    scan: Literal["every_regrasp", "info"] = Field("every_regrasp", description=(
        "when and where graph_online scans: 'every_regrasp' sweeps across the +z_H edge before every regrasp "
        "(the thesis's procedure); 'info' scans only while the predicted risk that the next grasp misses "
        "exceeds scan_risk, with the sweep (of scan_shifts) whose predicted beams shrink that risk most"))
    scan_risk: float = Field(1e-4, gt=0, lt=1, description=(
        "info: predicted probability that the next grasp's x or z offset exceeds the tolerance (estimate "
        "error and execution error) above which graph_online scans (again) before it"))
    max_scans: int = Field(3, ge=1, le=10, description="info: most sweeps before one regrasp")
    scan_shifts: tuple[float, ...] = Field((0.0,), min_length=1, description=(
        "m: info's candidate sweeps, each the thesis's sweep moved this far along the holder's z_H (e.g. "
        "-0.006,-0.003,0,0.003,0.006). Default the centred sweep only: the candidates differ only in where "
        "their beams sample the edge, information the cubature prediction credits but the graph's free-space "
        "hinges do not take up where the estimate already agrees with the edge (docs/scenarios/rubiks.md)"))

    fault_alpha: float = Field(1e-3, gt=0, lt=1, description=(
        "info: a sweep whose post-fit χ² (its beams fitted alone under the current estimate's prior, "
        "GraphTracker.sweep_fit) exceeds the χ² quantile 1 − fault_alpha for its number of hits is taken for "
        "a sensor fault (a missed edge, a spurious return on the face), left out of the graph, and swept again"))

    @field_validator("scan_shifts")
    @classmethod
    def _shifts_near_the_cube(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(not abs(s) <= 0.02 for s in v):
            raise ValueError(f"each shift must lie within ±0.02 m (a sweep beside the cube sees nothing), got {v}")
        return v


# graph_online's estimator and graph_batch's smoother: iSAM2 checking every variable at every update (a trial is
# ~60 updates, so it costs little and keeps the online estimate at the relinearised optimum), then LM.
RubiksEstimator = estimator_field(GRASP_ESTIMATOR, "graph_online's estimator and graph_batch's smoother "
                                                   "(docs/estimators.md)")


class RubiksConfig(ScenarioConfig):
    """Rubik's-cube regrasp tracking (pre-touch Rubik's cube thesis, ch. 3)."""

    methods: MethodList[Method] = Field(METHODS, min_length=1, description="methods run on every trial")
    solver: Literal["inverse", "kociemba"] = Field("inverse", description=(
        "face sequences: 'inverse' of a random scramble (default) or Kociemba's two-phase solution "
        "(optional GPL extra 'kociemba')"))
    min_turns: int = Field(20, ge=1, le=40, description="fewest face turns of a sequence (thesis: 20)")
    max_turns: int = Field(23, ge=1, le=40, description="most face turns of a sequence (thesis: 23)")
    tolerance: float = Field(0.0095, gt=0, le=0.05, description=(
        "m: a grasp whose actual x or z offset exceeds this (half a sub-cube) fails the solve"))
    errors: ErrorModel = ErrorModel()
    scan: ScanConfig = ScanConfig()
    graph: GraphConfig = GraphConfig()
    estimator: RubiksEstimator

    @field_validator("methods")
    @classmethod
    def _batch_needs_online(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        if "graph_batch" in v and "graph_online" not in v:
            raise ValueError("graph_batch smooths the run of graph_online: list graph_online too")
        return v

    _turn_range = ordered("min_turns", "max_turns")
