"""The ``inhand`` scenario: one handover, the per-method summary, the figures (the in-hand RGB+GelSight paper, §VII-A).

Errors are the thesis's eq. (1) on the in-hand pose ``G_T_O``: Δp = |p̂ − p|
(object origin: the bar's centre) and Δω the geodesic angle, with no symmetry
reduction; a case succeeds when Δp < 15 mm and Δω < 15° (the thesis: 32 of 45).
The symmetry-reduced figure compares with the nearest of the object's
symmetric equivalents (:func:`manipgraph.metrics.symmetric_equivalent`).
``graph`` also reports the NEES of its error against its marginal covariance.

Series B (``--set series=B``) is the paper's §VII-B: five objects, 15
handovers each, scored as its Table 1 — the error of the object's bottom tip
(``world.Subject.tip_O``) after the object is placed upright by the estimate,
``(Δx, Δy, Δz) = R⁻¹ (T̂ tip − T tip)`` in the object frame of the (symmetry-
reduced) truth with Δz along the object's long axis and Δx along the closing
axis; a *flip* is an estimate whose long axis points the other way (the
paper's ×¹⁻³ rows, left out of its means as they are here); the grasp category
(I: both cameras see the object, II: one does — fewer than ``camera.category_min_pixels`` left after the
fingers hide their part), the pixels each camera sees and the fingers hide, and which masks lost a part.
Every summary reports success and flips per category.

A recorded trial (:mod:`manipgraph.io.recording`, one step, world frame = the gripper's G) shows the object
at its true in-hand pose (grey), the palm cameras with their masks, the GelSight pads' frames with their
contact patches, the template match and the graph's estimate (with its 3σ ellipsoid), each method's
errors (``position_error/<method>``, ``rotation_error/<method>``, ``nees/graph``) and the graph's χ² per
factor family; a dropped mask and a pad without contact are events.
"""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np

from manipgraph import objects, se3
from manipgraph.errors import MeasurementError
from manipgraph.estimators.consistency import nees, pose_error
from manipgraph.io.recording import GREY
from manipgraph.metrics import position_error, rotation_error, symmetric_equivalent
from manipgraph.scenarios import harness
from manipgraph.scenarios.inhand import methods, world
from manipgraph.scenarios.inhand.config import METHODS, InHandConfig
from manipgraph.scenarios.registry import Column, Scenario
from manipgraph.units import deg, mm

SUCCESS_POSITION = mm(15.0)
SUCCESS_ROTATION = deg(15.0)
THESIS_SUCCESS = 32 / 45  # Fig. 9a
THESIS_SECONDS = 167.0  # per case, §VII
#: The paper's Table 1: mean |Δx|, |Δy|, |Δz| (mm) over each object's 15 rows less its failed ones
#: (marked ×: reversed estimates, one light failure), and the number of reversed (flipped) rows.
THESIS_TABLE1 = {"test_tube": ((6.43, 3.86, 6.00), 1), "crystal_tube": ((4.46, 0.92, 3.54), 2),
                 "plastic_bolt": ((10.27, 2.27, 2.47), 0), "bearing_shaft": ((4.33, 2.87, 2.87), 0),
                 "metal_fixture": ((7.36, 7.21, 4.21), 0)}
_COLORS = {"template": (235, 130, 30, 255), "graph": (40, 110, 230, 255)}  # in the recording


def run_trial(config: InHandConfig, seed: int, record=None) -> dict:
    """One in-hand trial; ``record``: the trial's 3-D recorder (the module docstring says what it shows), None for
    none."""
    trial = harness.Trial(config, seed, record)
    ho = world.observe(trial)
    sub = ho.subject
    model = objects.get(sub.name)
    if trial.record.enabled:
        log_handover(trial.record, config, ho, model)

    def scored(name: str, G_T_O, cov=None, start=None, report=None) -> dict:
        sym = symmetric_equivalent(ho.G_T_O, G_T_O, model.symmetry)
        row = {"position_error_m": position_error(ho.G_T_O, G_T_O),
               "rotation_error_rad": rotation_error(ho.G_T_O, G_T_O),
               "position_error_symmetric_m": position_error(sym, G_T_O),
               "rotation_error_symmetric_rad": rotation_error(sym, G_T_O), **tip_errors(sub, sym, G_T_O)}
        if cov is not None:
            row["nees"] = nees(pose_error(sym, G_T_O), cov)  # against the equivalent the estimate converged to
            row["start"] = int(start)
        if trial.record.enabled:
            log_estimate(trial.record, model, name, G_T_O, cov, report, row)
        return row

    runs = {"template": lambda: scored("template", methods.template(config, ho)),
            "graph": lambda: scored("graph", *methods.graph(config, ho))}
    return {"object": sub.name, "params": [float(v) for v in ho.params], "category": ho.category,
            "dropped": sorted(k for k, v in ho.dropped.items() if v),
            "visible_px": ho.visible_px, "hidden_px": ho.hidden_px,
            "bank_build_s": round(methods.bank_and_build_time(config, sub)[1], 3),
            "methods": harness.run_methods(config.methods, runs)}


def tip_errors(sub: world.Subject, G_T_true, G_T_est) -> dict:
    """The paper's Table 1 errors of the bottom tip, (Δx, Δy, Δz) in metres (signed), and whether the estimate
    is flipped end for end (its long axis reversed)."""
    fam = sub.family
    R = se3.rotation(G_T_true)
    d = se3.transform_points(G_T_est, np.array([sub.tip_O]))[0] - se3.transform_points(G_T_true,
                                                                                      np.array([sub.tip_O]))[0]
    axes_O = np.array([fam.normal_O, np.cross(fam.axis_O, fam.normal_O), fam.axis_O], dtype=float)
    delta = axes_O @ (R.T @ d)
    a = np.asarray(fam.axis_O, dtype=float)
    flipped = float((se3.rotation(G_T_est) @ a) @ (R @ a)) < 0.0
    return {"tip_error_m": [float(v) for v in delta], "flipped": bool(flipped)}


def log_handover(record, config: InHandConfig, ho: world.Handover, model) -> None:
    """The handover: the true in-hand pose, the Robotiq 2F-85 (its URDF's meshes) closed to the handover's
    opening, the palm cameras and their masks, the pads and their patches."""
    from manipgraph.robots.assets import robotiq_2f_85

    record.step(0)
    record.object_pose("true/object", model, ho.G_T_O, color=GREY, outline=True)
    rig = world.config_rig(config)
    hand = robotiq_2f_85()
    record.robot("gripper", hand, [_finger_joint(hand, rig, ho.gap)], gtsam.Pose3())
    for cam in rig.cameras:
        view, mask = cam.scaled(config.camera.observed_factor), ho.masks[cam.name]
        record.camera(cam.name, view.G_T_C, view.K, view.shape, mask=None if mask is None else mask.mask)
        if ho.dropped[cam.name] or mask is None:
            record.event(f"{cam.name}: {'part of the mask lost' if mask is not None else 'no mask'}", level="WARN")
    for pad in rig.pads:
        G_T_S = pad.G_T_S(ho.gap)
        record.frame(pad.name, G_T_S, axis_length=0.01)
        try:
            patch = methods.tactile_patch_points(config, ho.depth[pad.name])
        except MeasurementError:
            record.event(f"{pad.name}: no contact", level="WARN")
            continue
        record.points(f"{pad.name}_patch", se3.transform_points(G_T_S, patch.p_S), radius=0.0003)


def log_estimate(record, model, method: str, G_T_O, cov, report, row: dict) -> None:
    """``method``'s in-hand pose (the template match or the graph's, with its ellipsoid), errors and χ², in a
    3-D view of its own beside the handover."""
    record.view(method, hide=[m for m in METHODS if m != method])
    record.step(0)
    record.object_pose(f"{method}/object", model, G_T_O, covariance=cov, color=_COLORS[method])
    record.scalar(f"position_error/{method}", row["position_error_m"])
    record.scalar(f"rotation_error/{method}", row["rotation_error_rad"])
    if "nees" in row:
        record.scalar(f"nees/{method}", row["nees"])
    if report is not None:
        record.report(method, report)


def _finger_joint(hand, rig, gap: float) -> float:
    """The 2F-85's finger joint at which its pads (``rig.pads``, tabulated over the opening) are ``gap`` apart:
    the pads' origins by forward kinematics over the stroke, interpolated."""
    from manipgraph.robots.hands import robotiq_inhand_sensors
    from manipgraph.sim.templates import FINGER_JOINT_MAX

    q = np.linspace(0.0, FINGER_JOINT_MAX, 81)
    pads = {m.name: m for m in robotiq_inhand_sensors(hand)}
    origins = [np.array([se3.translation(B_T_L.compose(pads[p.name].L_T_S))
                         for B_T_L in hand.fk_batch(q[:, None], pads[p.name].link)]) for p in rig.pads]
    gaps = np.linalg.norm(origins[0] - origins[1], axis=1)  # falls as the hand closes
    return float(np.interp(gap, gaps[::-1], q[::-1]))


def _success(p: np.ndarray, w: np.ndarray) -> float:
    return float(np.mean((p < SUCCESS_POSITION) & (w < SUCCESS_ROTATION))) if len(p) else float("nan")


def summarize(results: list[dict]) -> dict[str, dict[str, float]]:
    """Per method: the success rates (plain and symmetry-reduced), median errors, median time, trial count;
    ``graph`` also its mean NEES over the converged (successful) cases; ``categories``: per grasp category
    (Table 1's I / II) the trials, the success rate and the flips."""
    out = {}
    for m in harness.methods_present(results, METHODS):
        p, w = harness.values(results, m, "position_error_m"), harness.values(results, m, "rotation_error_rad")
        ps = harness.values(results, m, "position_error_symmetric_m")
        ws = harness.values(results, m, "rotation_error_symmetric_rad")
        row = {"success_rate": _success(p, w), "success_rate_symmetric": _success(ps, ws),
               "median_position_error_m": float(np.median(p)), "median_rotation_error_rad": float(np.median(w)),
               "median_ms": harness.median_ms(results, m), "trials": int(len(p)),
               "categories": categories(results, m)}
        if m == "graph":
            ok = (ps < SUCCESS_POSITION) & (ws < SUCCESS_ROTATION)
            nees_ = harness.values(results, m, "nees")
            row["mean_nees_converged"] = float(np.mean(nees_[ok])) if ok.any() else float("nan")
        if any(r["object"] != "two_cubes_handle" for r in results):
            row["objects"] = table1(results, m)
        out[m] = row
    return out


def categories(results: list[dict], method: str) -> dict[str, dict]:
    """Per grasp category (I: both cameras see the object, II: one does not): trials, success rate (15 mm /
    15°, no symmetry reduction) and flips."""
    out = {}
    for cat in ("I", "II"):
        rows = [r["methods"][method] for r in results if r["category"] == cat and method in r["methods"]]
        p = np.array([r["position_error_m"] for r in rows])
        w = np.array([r["rotation_error_rad"] for r in rows])
        out[cat] = {"trials": len(rows), "success_rate": _success(p, w),
                    "flips": sum(bool(r.get("flipped")) for r in rows)}
    return out


def table1(results: list[dict], method: str) -> dict[str, dict]:
    """Per object (Table 1 order): trials, flips, categories, mean |Δx|, |Δy|, |Δz| and mean tip distance over
    the trials not flipped (as the paper's means leave its reversed rows out), and the paper's figures."""
    out = {}
    for name in world.SUBJECTS:
        rows = [r for r in results if r["object"] == name and method in r["methods"]]
        if not rows:
            continue
        flips = np.array([r["methods"][method]["flipped"] for r in rows])
        tips = np.abs(np.array([r["methods"][method]["tip_error_m"] for r in rows]))[~flips]
        mean = tips.mean(axis=0) if len(tips) else np.full(3, np.nan)
        row = {"trials": len(rows), "flips": int(flips.sum()),
               "category_II": sum(r["category"] == "II" for r in rows),
               "mean_abs_tip_error_m": [float(v) for v in mean],
               "mean_tip_distance_m": float(np.linalg.norm(tips, axis=1).mean()) if len(tips) else float("nan")}
        if name in THESIS_TABLE1:
            (dx, dy, dz), thesis_flips = THESIS_TABLE1[name]
            row["thesis_mean_abs_tip_error_m"] = [dx * 1e-3, dy * 1e-3, dz * 1e-3]
            row["thesis_flips"] = thesis_flips
            row["below_thesis"] = bool(np.all(mean < np.array([dx, dy, dz]) * 1e-3))
        out[name] = row
    return out


def figures(results: list[dict], out_dir: Path) -> list[Path]:
    """The thesis's Fig. 9a: Δp against Δω per case, with the 15 mm / 15° success box, one panel per method."""
    from matplotlib.patches import Rectangle

    names = harness.methods_present(results, METHODS)
    path = Path(out_dir) / "errors_scatter.png"
    with harness.figure(path, 1, len(names), figsize=(4.5 * len(names), 4.0)) as (fig, axes):
        for ax, m in zip(axes.ravel(), names):
            p = harness.values(results, m, "position_error_m") * 1e3
            w = np.degrees(harness.values(results, m, "rotation_error_rad"))
            inside = (p < 15) & (w < 15)
            ax.scatter(p[inside], w[inside], s=12, color="tab:green", label=f"{inside.sum()}/{len(p)} inside")
            ax.scatter(p[~inside], w[~inside], s=12, color="tab:red")
            ax.add_patch(Rectangle((0, 0), 15, 15, fill=False, ls="--", color="k"))
            ax.set_xscale("symlog", linthresh=1.0)
            ax.set_yscale("symlog", linthresh=1.0)
            ax.set(xlabel="Δp (mm)", ylabel="Δω (°)", title=m)
            ax.legend(fontsize=8)
        fig.suptitle(f"in-hand pose error per case ({len(results)} handovers; thesis: 32/45 inside)")
    paths = [path]
    if any(r["object"] in THESIS_TABLE1 for r in results):
        paths.append(table1_figure(results, names, Path(out_dir) / "table1.png"))
    return paths


def table1_figure(results: list[dict], names: list[str], path: Path) -> Path:
    """The paper's Table 1 layout: per object, per trial the grasp category and |Δx|, |Δy|, |Δz| (mm) of each
    method at the bottom tip; a flipped estimate is shown as ×, as the paper marks its reversed rows."""
    objs = [n for n in THESIS_TABLE1 if any(r["object"] == n for r in results)]
    with harness.figure(path, len(objs), 1, figsize=(2.2 + 2.6 * len(names), 0.9 + 0.33 * 16 * len(objs))
                        ) as (fig, axes):
        for ax, name in zip(np.ravel(axes), objs):
            rows = [r for r in results if r["object"] == name]
            cells = []
            for i, r in enumerate(rows):
                line = [str(i + 1), r["category"]]
                for m in names:
                    rec = r["methods"][m]
                    line += (["×", "", ""] if rec["flipped"]
                             else [f"{abs(v) * 1e3:.1f}" for v in rec["tip_error_m"]])
                cells.append(line)
            ax.axis("off")
            cols = ["ID", "g.c."] + [f"{m} {a}" for m in names for a in ("Δx", "Δy", "Δz")]
            ax.table(cellText=cells, colLabels=cols, loc="center", fontsize=7)
            ax.set_title(f"{world.SUBJECTS[name].title} (mm at the bottom tip)", fontsize=9)
    return path


SCENARIO = Scenario(
    name="inhand",
    title="In-hand pose, palm cameras + GelSight (in-hand RGB+GelSight paper, Fig. 9)",
    config_cls=InHandConfig,
    run_trial=run_trial,
    summarize=summarize,
    figures=figures,
    columns=(
        Column("success_rate", "success", 100.0, "{:.0f} %"),
        Column("success_rate_symmetric", "success (sym.)", 100.0, "{:.0f} %"),
        Column("median_position_error_m", "median Δp (mm)", 1e3, "{:.2f}"),
        Column("median_rotation_error_rad", "median Δω (°)", 180.0 / np.pi, "{:.2f}"),
        Column("median_ms", "median ms", 1.0, "{:.0f}"),
    ),
    demo_trials=6,
    plots=("position_error", "rotation_error", "nees", "chi2", "dof"),
)
