"""The ``calibration`` scenario: one trial, its summary metrics, its figure (RGB-D/proximity thesis, Table 4.1).

A trial draws a scene (:mod:`.world`), lets the camera see every cube and the
gripper touch every cube (Algorithm 1), and draws the order in which cubes are
taken as touched; both methods see the same data.  For k = 0 … n_cubes touched
cubes (the first k of that order, as the thesis adds "one centroid at random")
each method corrects the extrinsic, and the trial records the thesis's metric:
the **mean offset over all cubes** between where the corrected camera puts
each cube's centre and where it is —

* ``seed_translation_svd``: the corrected extrinsic applied to the cloud's
  centre of mass, as in the thesis (so the visible-side bias stays in it);
* ``graph``: the corrected extrinsic applied to the cube centre the camera's own
  data give with the visible-side bias modelled (:meth:`GraphCalibration.centers_C`,
  from the cloud's visible-area centroid and matched orientation),

and for ``graph`` the NEES of the extrinsic against its marginal covariance.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import gtsam
import numpy as np
from gtsam.symbol_shorthand import C

from manipgraph import se3
from manipgraph.estimators.consistency import anees_bounds, nees, pose_error
from manipgraph.frontends.matcher import FeatureMatcher
from manipgraph.io.recording import GREY, NULL
from manipgraph.records import CentroidObservation
from manipgraph.scenarios import harness
from manipgraph.scenarios.calibration import world
from manipgraph.scenarios.calibration.config import METHODS, CalibrationConfig
from manipgraph.scenarios.calibration.methods import (
    CubeView,
    GraphCalibration,
    orientation_detection,
    seed_translation_svd,
    visible_area_centroid,
)
from manipgraph.scenarios.config import ObjectSpec
from manipgraph.scenarios.registry import Column, Scenario

# RGB-D/proximity thesis, Table 4.1: average centroid offset (cm) after verifying 0–5 cube centroids.
THESIS_TABLE_4_1_CM = (3.39, 1.48, 1.36, 0.54, 0.54, 0.49)
NEES_DOF = 6


@lru_cache(maxsize=2)
def matcher(spec: ObjectSpec, runs: int, iterations: int) -> FeatureMatcher:
    """The FPFH + RANSAC + ICP matcher of the calibration cube (built once per process)."""
    return FeatureMatcher(world.cube_model(spec), n_runs=runs, ransac_iterations=iterations, seed=0)


def mean_offset(W_T_C: gtsam.Pose3, p_C: np.ndarray, centers_W: np.ndarray) -> float:
    """The thesis's metric: the mean distance (m) between ``W_T_C · p_C,i`` and the true centres."""
    return float(np.mean(np.linalg.norm(se3.transform_points(W_T_C, p_C) - centers_W, axis=1)))


def run_trial(config: CalibrationConfig, seed: int, record=None) -> dict:
    """One trial: the scene, every cube seen and touched, both methods at every number of touched cubes;
    ``record``: the trial's 3-D recorder, None for none."""
    trial = harness.Trial(config, seed, record)
    scene = world.sample_scene(config, trial)
    n = config.scene.n_cubes
    views = [world.see(config, scene, i, trial) for i in range(n)]
    touches = [world.touch(config, scene, i, trial) for i in range(n)]
    order = [int(i) for i in trial.rng(world.ORDER, 0).permutation(n)]
    centers = scene.centers_W
    seen = np.array([v.centroid.p_C for v in views])
    delta = scene.W_T_C_believed.compose(scene.W_T_C.inverse())  # the calibration error, world frame
    out = {"order": order, "extrinsic_rotation_error_rad": float(np.linalg.norm(se3.logmap(delta)[:3])),
           "extrinsic_shift_at_cubes_m": float(np.mean(np.linalg.norm(se3.transform_points(delta, centers) - centers,
                                                                       axis=1))),
           }

    if trial.record.enabled:
        log_scene(trial.record, world.cube_model(config.object), scene, views, touches, order)

    def thesis() -> dict:
        touched = np.array([t.centroid.p_W for t in touches])
        W_T_Cs = [seed_translation_svd(scene.W_T_C_believed, seen[order[:k]], touched[order[:k]]) for k in range(n + 1)]
        offsets = [mean_offset(T, seen, centers) for T in W_T_Cs]
        if trial.record.enabled:
            for k, (T, offset) in enumerate(zip(W_T_Cs, offsets)):
                log_camera(trial.record, k, "seed_translation_svd", T, offset)
        return {"offset_m": offsets}

    out["methods"] = harness.run_methods(config.methods, {
        "seed_translation_svd": thesis,
        "graph": lambda: run_graph(config, scene, views, touches, order, trial.record)})
    return out


def log_scene(record, cube, scene: world.Scene, views, touches, order: list[int]) -> None:
    """The recording's step k (k cubes touched): the true camera and cubes, the depth cloud, the touches so far."""
    cloud_W = np.concatenate([se3.transform_points(scene.W_T_C, v.p_C) for v in views])
    touched = np.array([t.centroid.p_W for t in touches])
    for k in range(len(order) + 1):
        record.step(k)
        record.frame("true/camera", scene.W_T_C, axis_length=0.1)
        for i, W_T_O in enumerate(scene.W_T_O):
            record.object_pose(f"true/cube_{i}", cube, W_T_O, color=GREY)
        record.points("true/depth_cloud", cloud_W, radius=0.0015)
        if k:
            record.points("touched_centroids", touched[order[:k]], radius=0.004)
            record.event(f"cube {order[k - 1]} touched ({k} of {len(order)})")


def log_camera(record, k: int, method: str, W_T_C: gtsam.Pose3, offset: float, cov=None, error=None,
               report=None) -> None:
    """``method``'s camera extrinsic after ``k`` touched cubes, its offset metric and (graph) NEES and χ² per
    factor family (``report``), in a 3-D view of its own beside the scene."""
    record.view(method, hide=[m for m in METHODS if m != method])
    record.step(k)
    record.frame(f"{method}/camera", W_T_C, axis_length=0.1)
    record.scalar(f"offset_m/{method}", offset)
    if cov is not None:
        record.scalar(f"nees/{method}", nees(error, cov))
    if report is not None:
        record.report(method, report)


def run_graph(config: CalibrationConfig, scene: world.Scene, views, touches, order: list[int], recorder=NULL) -> dict:
    """The graph method at k = 0 … n touched cubes: offsets, NEES, and the extrinsic's rotation error
    (each logged to the trial's recorder ``recorder`` at step k)."""
    er, gc = config.errors, config.graph
    W_R_C = se3.rotation(scene.W_T_C_believed)
    cube_views = []
    for v in views:
        sigma = er.depth_sigma_1m * float(v.centroid.p_C[2]) ** 2
        centroid = CentroidObservation(p_C=visible_area_centroid(v.p_C), covariance=v.centroid.covariance)
        detection = orientation_detection(matcher(config.object, gc.matcher_runs, gc.matcher_iterations), v.p_C,
                                          max(sigma, 1e-4), W_R_C, gc.orientation_gate)
        cube_views.append(CubeView(centroid, detection))
    graph = GraphCalibration(scene.W_T_C_believed, world.extrinsic_prior_covariance(config, scene.W_T_C_believed),
                             cube_views, world.cube_model(config.object), half_edge=world.half_edge(config.object),
                             yaw_sigma=er.placement_yaw_sigma, table_sigma=gc.table_sigma, arm_sigma=er.arm_sigma,
                             contact_sigma=max(er.encoder_sigma, 1e-5), n_samples=gc.n_samples,
                             estimator=config.estimator)
    centers_C = graph.centers_C()
    record = {"offset_m": [], "nees": [], "rotation_error_rad": [],
              "orientations_kept": sum(v.detection is not None for v in cube_views)}
    for k in range(len(order) + 1):
        est = graph.estimate({i: touches[i] for i in order[:k]})
        W_T_C, cov = est.pose(C(0)), est.covariance(C(0))
        xi = pose_error(scene.W_T_C, W_T_C)
        record["offset_m"].append(mean_offset(W_T_C, centers_C, scene.centers_W))
        record["nees"].append(nees(xi, cov))
        record["rotation_error_rad"].append(float(np.linalg.norm(xi[:3])))
        if recorder.enabled:
            log_camera(recorder, k, "graph", W_T_C, record["offset_m"][-1], cov, xi, est.report())
    return record


def summarize(results: list[dict]) -> dict[str, dict]:
    """Per method: the mean offset (cm) by number of touched cubes (a list and one metric per count); for
    ``graph`` also the ANEES of the extrinsic by count with its 95 % bounds.  The thesis's Table 4.1 rides along."""
    out: dict[str, dict] = {"thesis_table_4_1": {"offset_cm_by_cubes": list(THESIS_TABLE_4_1_CM),
                                                 **{f"offset_cm_{k}": v for k, v in enumerate(THESIS_TABLE_4_1_CM)}}}
    for m in harness.methods_present(results, METHODS):
        recs = harness.method_records(results, m)
        by_cubes = 100.0 * np.mean([r["offset_m"] for r in recs], axis=0)
        row = {"offset_cm_by_cubes": by_cubes.tolist(), **{f"offset_cm_{k}": float(v) for k, v in enumerate(by_cubes)}}
        if m == "graph":
            nees_by = np.mean([r["nees"] for r in recs], axis=0)
            row["nees_by_cubes"] = nees_by.tolist()
            row["anees"] = float(np.mean(nees_by))
            row["anees_bounds"] = list(anees_bounds(NEES_DOF, len(recs)))
            row["rotation_error_deg_by_cubes"] = np.degrees(np.mean([r["rotation_error_rad"] for r in recs],
                                                                    axis=0)).tolist()
        out[m] = row
    return out


def figures(results: list[dict], out_dir: Path) -> list[Path]:
    """Offset vs touched cubes for both methods beside Table 4.1, and the graph's ANEES by count."""
    path = Path(out_dir) / "offset_vs_cubes.png"
    with harness.figure(path, 1, 2, figsize=(9.5, 3.8)) as (_, axes):
        _offset_panel(axes[0, 0], results)
        _nees_panel(axes[0, 1], summarize(results))
    return [path]


def _offset_panel(ax, results: list[dict]) -> None:
    summary = summarize(results)
    styles = {"thesis_table_4_1": ("k", "s", "--"), "seed_translation_svd": ("tab:orange", "o", "-"),
              "graph": ("tab:blue", "o", "-")}
    for m, row in summary.items():
        color, marker, ls = styles[m]
        ax.plot(range(len(row["offset_cm_by_cubes"])), row["offset_cm_by_cubes"], color=color, marker=marker, ls=ls,
                label=m)
        if m != "thesis_table_4_1":
            per_trial = 100.0 * harness.values(results, m, "offset_m")
            ks = np.arange(per_trial.shape[1])
            ax.fill_between(ks, np.percentile(per_trial, 25, axis=0), np.percentile(per_trial, 75, axis=0),
                            color=color, alpha=0.15, lw=0)
    ax.set_xlabel("touched cubes")
    ax.set_ylabel("mean centroid offset (cm)")
    ax.set_title("offset after correction (band: 25–75 %)")
    ax.legend(fontsize=8)


def _nees_panel(ax_nees, summary: dict) -> None:
    if "graph" in summary:
        row = summary["graph"]
        ax_nees.plot(range(len(row["nees_by_cubes"])), row["nees_by_cubes"], color="tab:blue", marker="o")
        lo, hi = row["anees_bounds"]
        ax_nees.axhspan(lo, hi, color="tab:green", alpha=0.2, label=f"95 % bounds ({NEES_DOF} dof)")
        ax_nees.legend(fontsize=8)
    ax_nees.set_xlabel("touched cubes")
    ax_nees.set_ylabel("ANEES of the extrinsic")
    ax_nees.set_title("graph: consistency")


SCENARIO = Scenario(
    name="calibration",
    title="Camera extrinsic corrected by touch (RGB-D/proximity thesis, Table 4.1)",
    config_cls=CalibrationConfig,
    run_trial=run_trial,
    summarize=summarize,
    figures=figures,
    columns=tuple(Column(f"offset_cm_{k}", f"{k} cubes (cm)", 1.0, "{:.2f}") for k in range(6))
    + (Column("anees", "ANEES", 1.0, "{:.2f}"),),
    demo_trials=10,
    plots=("offset_m", "nees", "chi2", "dof"),
)
