"""The ``pretouch`` scenario: a trial, the Table 5.1 / Table 4.1 summaries and the figures.

A trial runs every object of the protocol once, each in its own random world
(placement, camera miscalibration, depth noise; :func:`.world.build`).

``protocol=regions`` (chapter 5, §5.4): per object and proposal method the
first ``scans`` rectangles are scanned along their perimeters; each scan is
matched alone by the thesis's ICP (``<proposal>_icp``) and by the factor graph
(``<proposal>_graph``), and the graph also fuses all scans so far
(``error_m_after_scans``).  ``info`` chooses its rectangles one at a time from
the fused estimate.  A scan whose beams all miss the object cannot be matched:
it keeps the uncorrected extrinsic (single) or the previous estimate (fused)
and counts in ``missed``.

``protocol=line`` (chapter 4): one straight scan per object
(:func:`.world.line_scan`), ICP against the object's reference cloud (the
model surface placed at its Kinect pose, the thesis's Kinect Fusion model);
the ICP fitness (mean squared distance, Table 4.1's score) and whether the
correct region was matched: the scan points land within ``line.match_tolerance``
(mean distance) of where the true alignment puts them.

A recorded trial (:mod:`manipgraph.io.recording`) has one step per scan (step 0: the Kinect alone;
``line``: its one scan, under the proposal name ``line``); per object ``OBJ`` and proposal ``P`` a 3-D
view of its own, ``OBJ/P`` (the objects all stand on the table's origin): the object at its true pose (its
grey edges) and at the Kinect's, the true and the believed
camera, the Kinect cloud as the believed camera places it; per proposal method ``P`` and scan: the ToF
beams coloured by what the graph made of them (:data:`manipgraph.io.recording.BEAM_COLORS`: a return as a
range row, a beam without one as free space, or left out; the beams that reached the table apart,
``tof_table``), the graph's object pose (``OBJ/P/graph``: for regions the fusion of every scan so far)
with its 3σ ellipsoid and its corrected camera, the errors ``error/OBJ/P/<icp|graph|fused>`` and that
graph's χ² per factor family (``chi2/OBJ/P/<family>``, over its dof ``chi2_per_dof/<family>/OBJ/P``); a
scan that missed the object is an event.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import gtsam
import numpy as np
from gtsam.symbol_shorthand import C, X

from manipgraph import se3
from manipgraph.errors import EstimationError, MeasurementError
from manipgraph.io.recording import GREY
from manipgraph.objects.household import CHAPTER_4, TABLE_5_1
from manipgraph.scenarios import harness
from manipgraph.scenarios.pretouch import methods, proposals, world
from manipgraph.scenarios.pretouch.config import ESTIMATORS, PROPOSALS, PretouchConfig
from manipgraph.scenarios.registry import Column, Scenario
from manipgraph.sim.scans import Rectangle

_KINECT = (160, 80, 210, 255)  # the Kinect-only object pose in the recording
_SHARED = ("truth", "kinect", "camera_true", "camera_believed", "kinect_cloud")  # what log_world draws of an object


def objects_of(config: PretouchConfig) -> tuple[str, ...]:
    if config.objects:
        return config.objects
    return TABLE_5_1 if config.protocol == "regions" else CHAPTER_4


def run_trial(config: PretouchConfig, seed: int, record=None) -> dict:
    """Every object of the protocol in its own world, every configured method on all of them; JSON-safe.
    ``record``: the trial's 3-D recorder (the module docstring says what it shows), None for none.

    ``methods`` holds per proposal method (``line`` for chapter 4) the per-object records; ``objects`` the
    uncorrected (Kinect-only) error per object and, for the first object, its height image (mm) for the figure.
    """
    trial = harness.Trial(config, seed, record)
    worlds = [world.build(config, name, trial.rng("world", i)) for i, name in enumerate(objects_of(config))]
    if trial.record.enabled:
        for w in worlds:
            log_world(trial.record, w)
    if config.protocol == "regions":
        runs = {p: (lambda p=p: {"objects": {w.name: regions_object(config, trial, w, i, p)
                                             for i, w in enumerate(worlds)}}) for p in PROPOSALS}
        names = config.methods
    else:
        runs = {"line": lambda: {"objects": {w.name: line_object(config, trial, w, i) for i, w in enumerate(worlds)}}}
        names = ("line",)
    objects = {w.name: {"kinect_error_m": w.alignment_error(w.W_T_C_nominal)} for w in worlds}
    objects[worlds[0].name]["height_image_mm"] = np.round(worlds[0].image.height * 1e3).astype(int).tolist()
    return {"objects": objects, "methods": harness.run_methods(names, runs)}


def _ms(t0: float) -> float:
    return round(1e3 * (time.perf_counter() - t0), 3)


def regions_object(config: PretouchConfig, trial: harness.Trial, w: world.ObjectWorld, index: int,
                   proposal: str) -> dict:
    """Chapter 5 on one object and proposal method: ``scans`` rectangles, each matched alone and fused."""
    rng, scan_rng = trial.rng(proposal, index), trial.rng(proposal, "scan noise", index)
    fused, alone = methods.ScanGraph(config, w), methods.ScanGraph(config, w)
    row = {"rectangles": [], "icp": [], "graph": [], "fused": [], "icp_ms": [], "graph_ms": [], "select_ms": [],
           "missed": 0}
    queue: list = []
    if proposal != "info":
        t0 = time.perf_counter()
        if proposal == "random":
            queue = proposals.random_proposals(config, w, rng, config.scans)
        elif proposal == "narf":
            queue = proposals.narf(config, w, config.scans)
        else:
            queue = proposals.learned(config, w, rng, config.scans)
        row["select_ms"].append(_ms(t0))
    last = w.W_T_C_nominal
    for k in range(config.scans):
        if proposal == "info":
            t0 = time.perf_counter()
            rect, _ = proposals.next_info_rectangle(config, w, fused, proposals.random_proposals(
                config, w, rng, config.info.candidates))
            row["select_ms"].append(_ms(t0))
        elif k < len(queue):
            rect = queue[k]
        else:
            break  # the method proposed fewer rectangles than scans (NARF on a small object)
        row["rectangles"].append(rect.as_list())
        try:
            scan = world.scan_rectangle(config, w, rect, scan_rng)
        except MeasurementError:  # every beam missed: nothing to match
            row["missed"] += 1
            for key in ("icp", "graph"):
                if key in config.estimators:
                    row[key].append(w.alignment_error(w.W_T_C_nominal))
            row["fused"].append(w.alignment_error(last))
            if trial.record.enabled:
                trial.record.step(k + 1)
                trial.record.event(f"{w.name}, {proposal}: scan {k + 1} missed the object", level="WARN")
                log_errors(trial.record, f"{w.name}/{proposal}", latest(row))
            continue
        if "icp" in config.estimators:
            t0 = time.perf_counter()
            est = methods.icp_extrinsic(config, w, scan, rect)
            row["icp_ms"].append(_ms(t0))
            row["icp"].append(w.alignment_error(est))
        if "graph" in config.estimators or proposal == "info":
            t0 = time.perf_counter()
            est = alone.single(scan)
            row["graph_ms"].append(_ms(t0))
            row["graph"].append(w.alignment_error(est))
            estimate = fused.add(scan)
            last = estimate.pose(C(0))
            row["fused"].append(w.alignment_error(last))
            if trial.record.enabled:
                log_scan(trial.record, config, w, proposal, k + 1, scan, estimate, latest(row))
    return row


def log_world(record, w: world.ObjectWorld) -> None:
    """Step 0 of object ``w``: its true and Kinect poses, the true and believed camera, the Kinect cloud."""
    record.step(0)
    m = world.model(w.name)
    record.object_pose(f"{w.name}/truth", m, w.W_T_O, color=GREY, outline=True)
    record.object_pose(f"{w.name}/kinect", m, w.W_T_O_kinect, color=_KINECT)
    record.frame(f"{w.name}/camera_true", w.W_T_C, axis_length=0.1)
    record.frame(f"{w.name}/camera_believed", w.W_T_C_nominal, axis_length=0.1)
    record.points(f"{w.name}/kinect_cloud", w.K_W[::4], radius=0.001)


def log_scan(record, config: PretouchConfig, w: world.ObjectWorld, proposal: str, k: int, scan, estimate,
             errors: dict[str, float]) -> None:
    """Scan ``k`` of ``proposal`` (``line``: chapter 4's scan) on object ``w``: its beams as the graph used them,
    the graph's estimate (object pose with its ellipsoid, the corrected camera; for regions the fusion of
    every scan so far), the estimators' ``errors`` and the graph's report."""
    name = f"{w.name}/{proposal}"
    free = config.graph.free_samples > 0  # no-return beams enter as free space only with free-space samples
    record.view(name, show=[f"{w.name}/{shared}" for shared in _SHARED] + [name])
    record.step(k)
    record.proximity(f"{name}/tof", gtsam.Pose3(), scan.beams, used=scan.beams.returned | free)
    if scan.table is not None:
        record.proximity(f"{name}/tof_table", gtsam.Pose3(), scan.table, used=np.full(len(scan.table.range), free))
    record.object_pose(f"{name}/graph", world.model(w.name), estimate.pose(X(0)),
                       covariance=estimate.covariance(X(0)))
    record.frame(f"{name}/camera", estimate.pose(C(0)), axis_length=0.1)
    log_errors(record, name, errors)
    record.report(name, estimate.report())


def latest(row: dict) -> dict[str, float]:
    """The latest error of each estimator of a regions row."""
    return {key: row[key][-1] for key in ("icp", "graph", "fused") if row[key]}


def log_errors(record, name: str, errors: dict[str, float]) -> None:
    """``error/<object>/<proposal>/<estimator>``."""
    for key, value in errors.items():
        record.scalar(f"error/{name}/{key}", value)


def line_object(config: PretouchConfig, trial: harness.Trial, w: world.ObjectWorld, index: int) -> dict:
    """Chapter 4 on one object: one line scan, ICP to the reference cloud, fitness and match."""
    try:
        scan = world.line_scan(config, w, trial.rng("line", index))
    except MeasurementError:  # the line missed the object (Kinect pixels the ToF does not see)
        return {"samples": config.line.samples, "hits": 0, "icp_ms": 0.0, "fitness_m2": None, "error_m": None,
                "matched": False}
    m = world.model(w.name)
    ref_O, _ = m.surface_samples(config.line.reference_points, seed=0)
    reference = se3.transform_points(w.W_T_O_kinect, ref_O)
    truth = w.W_T_O_kinect.compose(w.W_T_O.inverse())  # carries the true scene onto the reference
    out = {"samples": len(scan.xy), "hits": len(scan.points_W)}
    t0 = time.perf_counter()
    try:
        T, fitness = methods.thesis_icp(config, scan.points_W, reference)
    except EstimationError:
        T, fitness = None, float("nan")
    out["icp_ms"] = _ms(t0)
    if T is None:
        out.update(fitness_m2=None, error_m=None, matched=False)
        return out
    err = np.linalg.norm(se3.transform_points(T, scan.points_W) - se3.transform_points(truth, scan.points_W), axis=1)
    out.update(fitness_m2=fitness, error_m=float(err.mean()), matched=bool(err.mean() < config.line.match_tolerance))
    t0 = time.perf_counter()
    estimate = methods.ScanGraph(config, w).solve([scan])
    out["graph_ms"] = _ms(t0)
    out["graph_error_m"] = w.alignment_error(estimate.pose(C(0)))
    if trial.record.enabled:
        log_scan(trial.record, config, w, "line", 1, scan, estimate,
                 {"icp": out["error_m"], "graph": out["graph_error_m"]})
    return out


# ---------------------------------------------------------------------------------------------- summary
def _object_names(results: Sequence[dict]) -> list[str]:
    return list(results[0]["objects"]) if results else []


def _rows(results: Sequence[dict], method: str, name: str) -> list[dict]:
    return [rec["objects"][name] for rec in harness.method_records(results, method)]


def summarize(results: list[dict]) -> dict[str, dict]:
    """``<proposal>_<estimator>`` rows (Table 5.1) or ``line_icp`` / ``line_graph`` (Table 4.1), and ``kinect``
    (the uncorrected extrinsic's error)."""
    names = _object_names(results)
    out = {"kinect": _by_object({n: [r["objects"][n]["kinect_error_m"] for r in results] for n in names})}
    if harness.methods_present(results, ("line",)):
        return {**out, **_line_summary(results, names)}
    for proposal in harness.methods_present(results, PROPOSALS):
        rows = [row for n in names for row in _rows(results, proposal, n)]
        select = [v for row in rows for v in row["select_ms"]]
        for est in ESTIMATORS:
            per = {n: [v for row in _rows(results, proposal, n) for v in row[est]] for n in names}
            if not any(per.values()):
                continue
            summary = _by_object(per)
            summary["median_ms"] = float(np.median([v for x in rows for v in x[f"{est}_ms"]] or [np.nan]))
            summary["select_median_ms"] = float(np.median(select)) if select else None
            summary["missed_scans"] = int(sum(x["missed"] for x in rows))
            if est == "graph":
                curves = [x["fused"] for x in rows]
                n_k = min(len(c) for c in curves)
                after = [float(np.mean([c[k] for c in curves])) for k in range(n_k)]
                summary["error_m_after_scans"] = after
                summary["scans_to_5mm"] = next((k + 1 for k, v in enumerate(after) if v < 0.005), None)
            out[f"{proposal}_{est}"] = summary
    return out


def _by_object(per: dict[str, list[float]]) -> dict:
    means = {n: float(np.mean(v)) for n, v in per.items() if v}
    return {"mean_error_m": float(np.mean(list(means.values()))), "mean_error_m_by_object": means,
            "std_error_m_by_object": {n: float(np.std(v)) for n, v in per.items() if v},
            "trials": len(next(iter(per.values()), []))}


def _line_summary(results: list[dict], names: list[str]) -> dict:
    rows = {n: _rows(results, "line", n) for n in names}
    icp = _by_object({n: [x["error_m"] for x in v if x["error_m"] is not None] for n, v in rows.items()})
    icp["fitness_m2_by_object"] = {n: float(np.nanmean([np.nan if x["fitness_m2"] is None else x["fitness_m2"]
                                                         for x in v])) for n, v in rows.items()}
    icp["matched_fraction_by_object"] = {n: float(np.mean([x["matched"] for x in v])) for n, v in rows.items()}
    icp["matched_fraction"] = float(np.mean(list(icp["matched_fraction_by_object"].values())))
    icp["median_ms"] = float(np.median([x["icp_ms"] for v in rows.values() for x in v]))
    graph = _by_object({n: [x["graph_error_m"] for x in v if "graph_error_m" in x] for n, v in rows.items()})
    graph["median_ms"] = float(np.median([x["graph_ms"] for v in rows.values() for x in v if "graph_ms" in x]))
    return {"line_icp": icp, "line_graph": graph}


# ---------------------------------------------------------------------------------------------- figures
def figures(results: list[dict], out_dir: Path) -> list[Path]:
    """Table 5.1 bars per object and method, error vs number of scans, chosen rectangles (regions);
    Table 4.1 fitness bars (line)."""
    summary = summarize(results)
    out_dir = Path(out_dir)
    if "line_icp" in summary:
        return [_bars(out_dir / "table_4_1_fitness.png", {"line_icp": summary["line_icp"]["fitness_m2_by_object"]},
                      1e6, "ICP fitness (10⁻⁶ m²)")]
    rows = {k: v["mean_error_m_by_object"] for k, v in summary.items() if k != "kinect"}
    return [_bars(out_dir / "table_5_1_error.png", rows, 100.0, "mean error over scans (cm)"),
            _after_scans(out_dir / "error_vs_scans.png", summary),
            _rectangles(out_dir / "chosen_rectangles.png", results[0])]


def _bars(path: Path, rows: dict[str, dict[str, float]], scale: float, ylabel: str) -> Path:
    with harness.figure(path, figsize=(11.0, 4.5)) as (_, axes):
        ax = axes[0, 0]
        names = list(next(iter(rows.values())))
        width = 0.8 / max(len(rows), 1)
        for j, (method, vals) in enumerate(rows.items()):
            ax.bar(np.arange(len(names)) + j * width, [vals.get(n, np.nan) * scale for n in names], width,
                   label=method)
        ax.set_xticks(np.arange(len(names)) + 0.4 - width / 2, names, rotation=30, ha="right")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=7, ncol=4)
    return path


def _after_scans(path: Path, summary: dict) -> Path:
    with harness.figure(path) as (_, axes):
        ax = axes[0, 0]
        for method, row in summary.items():
            if "error_m_after_scans" in row:
                after = np.asarray(row["error_m_after_scans"]) * 100.0
                ax.plot(np.arange(1, len(after) + 1), after, marker="o", label=method.replace("_graph", " (fused)"))
        ax.axhline(0.5, color="k", lw=0.6, ls="--")
        ax.set_xlabel("scans fused")
        ax.set_ylabel("mean error (cm)")
        ax.legend(fontsize=7)
    return path


def _rectangles(path: Path, result: dict) -> Path:
    """The first object's chosen rectangles per method over its top-down Kinect height image (the first trial)."""
    name = next(iter(result["objects"]))
    height = np.asarray(result["objects"][name]["height_image_mm"], dtype=float)
    runs = {m: rec["objects"][name] for m, rec in result["methods"].items()}
    v, u = np.nonzero(height > 0)
    margin = 0.6 * max(np.ptp(u), np.ptp(v))  # room for rectangles reaching past the object
    with harness.figure(path, 1, len(runs), figsize=(3.2 * len(runs), 3.4)) as (_, axes):
        for ax, (method, row) in zip(axes[0], runs.items()):
            ax.imshow(height, cmap="viridis")
            ax.set_xlim(u.min() - margin, u.max() + margin)
            ax.set_ylim(v.max() + margin, v.min() - margin)
            for r in row["rectangles"]:
                c = Rectangle(*r).corners()
                ax.plot(*np.vstack([c, c[:1]]).T, lw=0.8)
            ax.set_title(f"{name}: {method}", fontsize=8)
            ax.set_axis_off()
    return path


SCENARIO = Scenario(
    name="pretouch",
    title="Pre-touch ToF scans + ICP on household objects, and where to scan (pre-touch thesis, Tables 5.1/4.1)",
    config_cls=PretouchConfig,
    run_trial=run_trial,
    summarize=summarize,
    figures=figures,
    columns=(
        Column("mean_error_m", "mean error (cm)", 100.0, "{:.2f}"),
        Column("median_ms", "median ms / scan", 1.0, "{:.0f}"),
        Column("select_median_ms", "select ms", 1.0, "{:.0f}"),
        Column("scans_to_5mm", "scans to 0.5 cm", 1.0, "{:.0f}"),
    ),
    demo_trials=1,
    plots=("error", "chi2", "dof"),
)
