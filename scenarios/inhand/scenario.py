"""The ``inhand`` scenario: one handover, the per-method summary, the figures (the in-hand RGB+GelSight paper, §VII-A).

Errors are the thesis's eq. (1) on the in-hand pose ``G_T_O``: Δp = |p̂ − p|
(object origin: the bar's centre) and Δω the geodesic angle, with no symmetry
reduction; a case succeeds when Δp < 15 mm and Δω < 15° (the thesis: 32 of 45).
The symmetry-reduced figure compares with the nearest of the object's
symmetric equivalents (:func:`manipgraph.metrics.symmetric_equivalent`).
``graph`` also reports the NEES of its error against its marginal covariance.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from manipgraph import objects
from manipgraph.estimators.consistency import nees, pose_error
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


def run_trial(config: InHandConfig, seed: int, record=None) -> dict:
    """One in-hand trial; ``record``: the trial's 3-D recorder, None for none (nothing is logged to it yet)."""
    trial = harness.Trial(config, seed, record)
    ho = world.observe(trial)
    model = objects.get(world.FAMILIES[config.series][0])

    def scored(G_T_O, cov=None, start=None) -> dict:
        sym = symmetric_equivalent(ho.G_T_O, G_T_O, model.symmetry)
        row = {"position_error_m": position_error(ho.G_T_O, G_T_O),
               "rotation_error_rad": rotation_error(ho.G_T_O, G_T_O),
               "position_error_symmetric_m": position_error(sym, G_T_O),
               "rotation_error_symmetric_rad": rotation_error(sym, G_T_O)}
        if cov is not None:
            row["nees"] = nees(pose_error(sym, G_T_O), cov)  # against the equivalent the estimate converged to
            row["start"] = int(start)
        return row

    runs = {"template": lambda: scored(methods.template(config, ho)),
            "graph": lambda: scored(*methods.graph(config, ho))}
    return {"params": [float(v) for v in ho.params], "category": ho.category,
            "dropped": sorted(k for k, v in ho.dropped.items() if v),
            "bank_build_s": round(methods.bank_and_build_time(config)[1], 3),
            "methods": harness.run_methods(config.methods, runs)}


def _success(p: np.ndarray, w: np.ndarray) -> float:
    return float(np.mean((p < SUCCESS_POSITION) & (w < SUCCESS_ROTATION))) if len(p) else float("nan")


def summarize(results: list[dict]) -> dict[str, dict[str, float]]:
    """Per method: the success rates (plain and symmetry-reduced), median errors, median time, trial count;
    ``graph`` also its mean NEES over the converged (successful) cases."""
    out = {}
    for m in harness.methods_present(results, METHODS):
        p, w = harness.values(results, m, "position_error_m"), harness.values(results, m, "rotation_error_rad")
        ps = harness.values(results, m, "position_error_symmetric_m")
        ws = harness.values(results, m, "rotation_error_symmetric_rad")
        row = {"success_rate": _success(p, w), "success_rate_symmetric": _success(ps, ws),
               "median_position_error_m": float(np.median(p)), "median_rotation_error_rad": float(np.median(w)),
               "median_ms": harness.median_ms(results, m), "trials": int(len(p))}
        if m == "graph":
            ok = (ps < SUCCESS_POSITION) & (ws < SUCCESS_ROTATION)
            nees_ = harness.values(results, m, "nees")
            row["mean_nees_converged"] = float(np.mean(nees_[ok])) if ok.any() else float("nan")
        out[m] = row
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
    return [path]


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
)
