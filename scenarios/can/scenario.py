"""The ``can`` scenario: one trial, its per-axis summary, its violin figures (Tiago GelSight thesis, §4.3).

A trial draws the thesis's 16 parameters (:func:`.world.draw`), simulates the
image estimate and the GelSight output, and runs every configured method on
the same data.  ``seed_icp_height_filter`` is the thesis's re-planned grasp
(§4.3.5, Fig. 4.8): the same draw with the pad's height mapped from ±50 mm
into ±20 mm (``h · filter_height / height``), so its trials are uniform over
the band as in the thesis and share every other parameter with the rest.

Errors are the thesis's six coordinates of ``T_true⁻¹ · T_est`` in the true
can frame (z along the can axis): x, y, z and gtsam's roll, pitch, yaw
(:func:`manipgraph.metrics.per_axis_error`, no symmetry reduction).  As in the
thesis, yaw is reported as it comes: no touch observes the rotation about the
can's axis, so the image's yaw error is the best any method can keep.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from gtsam.symbol_shorthand import X

from manipgraph import se3
from manipgraph.io.recording import GREY
from manipgraph.metrics import AXES, per_axis_error, position_error, rotation_error
from manipgraph.scenarios import harness
from manipgraph.scenarios.can import methods, world
from manipgraph.scenarios.can.config import METHODS, CanConfig
from manipgraph.scenarios.registry import Column, Scenario

UNITS = ("m", "m", "m", "rad", "rad", "rad")
_PLOT_SCALE = (1e3, 1e3, 1e3, 1.0, 1.0, 1.0)  # figures: mm and rad, as the thesis plots
_PLOT_UNITS = ("mm", "mm", "mm", "rad", "rad", "rad")
_COLORS = {"image": "tab:blue", "seed_icp": "tab:red", "seed_icp_height_filter": "tab:orange",
           "graph": "tab:green", "graph_two_gelsight": "tab:purple"}


def run_trial(config: CanConfig, seed: int, record=None) -> dict:
    """One draw of the 16 parameters, every configured method on it; JSON-safe.  ``record``: the trial's 3-D
    recorder, None for none."""
    trial = harness.Trial(config, seed, record)
    setup = world.draw(config, trial)
    two = "graph_two_gelsight" in config.methods
    obs = world.observe(config, setup, trial, h=setup.h, pads=2 if two else 1)

    if trial.record.enabled:
        log_observations(trial.record, world.can_model(config.object), setup, obs)

    def scored(name, estimate):
        """``estimate() -> (W_T_O, the graph's Estimate or None)`` as a method's record."""
        def run() -> dict:
            W_T_O, est = estimate()
            if trial.record.enabled:
                log_estimate(trial.record, world.can_model(config.object), name, setup.W_T_O, W_T_O, est)
            return {"error": [float(v) for v in per_axis_error(setup.W_T_O, W_T_O)]}
        return run

    def graph(pads: int):
        est = methods.graph_estimate(config, obs, pads)
        return est.pose(X(0)), est

    runs = {
        "image": scored("image", lambda: (methods.image(config, obs), None)),
        "seed_icp": scored("seed_icp", lambda: (methods.seed_icp(config, obs), None)),
        "seed_icp_height_filter": scored("seed_icp_height_filter",
                                         lambda: (methods.seed_icp(config, filtered(config, setup, trial)), None)),
        "graph": scored("graph", lambda: graph(1)),
        "graph_two_gelsight": scored("graph_two_gelsight", lambda: graph(2)),
    }
    return {"params": setup.params(), "contact": [t.patch is not None for t in obs.touches],
            "methods": harness.run_methods(config.methods, runs)}


def log_observations(record, can, setup: world.Setup, obs: world.Observations) -> None:
    """The recording of a can trial (one step): the can at its true pose, the image estimate, each GelSight's
    frame and its contact patch in the world."""
    record.step(0)
    record.object_pose("true/can", can, setup.W_T_O, color=GREY, outline=True)
    for i, touch in enumerate(obs.touches):
        record.frame(f"gelsight_{i}", touch.W_T_S, axis_length=0.02)
        if touch.patch is not None:
            record.points(f"gelsight_{i}_patch", se3.transform_points(touch.W_T_S, touch.patch.p_S), radius=0.0005)
        else:
            record.event(f"gelsight {i}: no pixel in contact", level="WARN")


def log_estimate(record, can, method: str, W_T_O_true, W_T_O, estimate=None) -> None:
    """``method``'s can pose and its position and rotation errors; for a graph method (``estimate``, its
    :class:`~manipgraph.estimators.estimate.Estimate`) the 3σ ellipsoid and the χ² per factor family; in a 3-D
    view of its own beside the true can and the pads."""
    record.view(method, hide=[m for m in METHODS if m != method])
    record.step(0)
    record.object_pose(f"{method}/can", can, W_T_O, covariance=None if estimate is None else estimate.covariance(X(0)))
    record.scalar(f"position_error/{method}", position_error(W_T_O_true, W_T_O))
    record.scalar(f"rotation_error/{method}", rotation_error(W_T_O_true, W_T_O))
    if estimate is not None:
        record.report(method, estimate.report())


def filtered(config: CanConfig, setup: world.Setup, trial: harness.Trial) -> world.Observations:
    """The height-filtered grasp of §4.3.5: the same draw with h mapped into ±filter_height."""
    p = config.placement
    return world.observe(config, setup, trial, h=setup.h * min(p.filter_height, p.height) / p.height, pads=1,
                         variant=1)


def errors(results: Sequence[dict], method: str) -> np.ndarray:
    """(M, 6) per-axis errors of ``method`` over the trials that ran it."""
    return harness.values(results, method, "error").reshape(-1, 6)


def summarize(results: list[dict]) -> dict[str, dict[str, float]]:
    """Per method: mean absolute error per axis (``mae_x_m`` … ``mae_yaw_rad``), trial count, median time."""
    out = {}
    for m in harness.methods_present(results, METHODS):
        e = np.abs(errors(results, m))
        row = {f"mae_{axis}_{unit}": float(v) for axis, unit, v in zip(AXES, UNITS, e.mean(axis=0))}
        row["trials"] = int(e.shape[0])
        row["median_ms"] = harness.median_ms(results, m)
        out[m] = row
    return out


def figures(results: list[dict], out_dir: Path) -> list[Path]:
    """Per-axis violins of the signed errors (Figs 4.4 and 4.8), all methods side by side, and the mean
    absolute error against the pad's height (Fig. 4.6)."""
    names = harness.methods_present(results, METHODS)
    return [violins(Path(out_dir) / "errors_per_axis.png", results, names,
                    title=f"error per axis over {len(results)} trials (can frame)"),
            error_by_height(Path(out_dir) / "error_by_height.png", results,
                            [m for m in names if m != "seed_icp_height_filter"])]


def violins(path: Path, results: Sequence[dict], names: Sequence[str], *, title: str) -> Path:
    """One panel per axis, one violin per method, in mm and rad (the thesis's Figs 4.4/4.8 layout)."""
    with harness.figure(path, 2, 3, figsize=(10.0, 7.5)) as (fig, grid):
        _violin_panels(grid.ravel(), results, names)  # translations above, rotations below
        fig.suptitle(title)
    return Path(path)


def _violin_panels(axes, results: Sequence[dict], names: Sequence[str]) -> None:
    data = {m: errors(results, m) for m in names}
    for i, ax in enumerate(axes):
        shown = [m for m in names if data[m].shape[0] > 1]
        parts = ax.violinplot([data[m][:, i] * _PLOT_SCALE[i] for m in shown], showmedians=True,
                              showextrema=True)
        for body, m in zip(parts["bodies"], shown):
            body.set_facecolor(_COLORS.get(m, "tab:gray"))
            body.set_alpha(0.6)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_xticks(range(1, len(shown) + 1), shown, rotation=60, ha="right", fontsize=7)
        ax.set_title(f"{AXES[i]} ({_PLOT_UNITS[i]})")


def error_by_height(path: Path, results: Sequence[dict], names: Sequence[str], bins: int = 10) -> Path:
    """Mean absolute error per axis in bins of the pad's height h (the thesis's Fig. 4.6)."""
    h = np.array([r["params"]["h_m"] for r in results])
    edges = np.linspace(h.min(), h.max(), bins + 1)
    which = np.clip(np.digitize(h, edges) - 1, 0, bins - 1)
    centres = 0.5 * (edges[1:] + edges[:-1]) * 1e3
    with harness.figure(path, 2, 3, figsize=(10.0, 6.5)) as (fig, grid):
        _height_panels(grid.ravel(), results, names, which, centres, bins)
        fig.suptitle("mean absolute error by sensor height")
    return Path(path)


def _height_panels(axes, results, names, which, centres, bins) -> None:
    for m in names:
        ran = np.array([m in r["methods"] for r in results])
        e = np.abs(errors(results, m))
        mean = np.array([e[which[ran] == b].mean(axis=0) if np.any(which[ran] == b) else np.full(6, np.nan)
                         for b in range(bins)])
        for i, ax in enumerate(axes):
            ax.plot(centres, mean[:, i] * _PLOT_SCALE[i], marker="o", ms=3, color=_COLORS.get(m), label=m)
    for i, ax in enumerate(axes):
        ax.set_title(f"|{AXES[i]}| ({_PLOT_UNITS[i]})")
        ax.set_xlabel("pad height h (mm)")
    axes[0].legend(fontsize=7)


SCENARIO = Scenario(
    name="can",
    title="Tomato-soup can, image + GelSight (Tiago GelSight thesis, Figs 4.4/4.8)",
    config_cls=CanConfig,
    run_trial=run_trial,
    summarize=summarize,
    figures=figures,
    columns=(
        Column("mae_x_m", "x (mm)", 1e3, "{:.3f}"),
        Column("mae_y_m", "y (mm)", 1e3, "{:.3f}"),
        Column("mae_z_m", "z (mm)", 1e3, "{:.3f}"),
        Column("mae_roll_rad", "roll (mrad)", 1e3, "{:.1f}"),
        Column("mae_pitch_rad", "pitch (mrad)", 1e3, "{:.1f}"),
        Column("mae_yaw_rad", "yaw (mrad)", 1e3, "{:.1f}"),
        Column("median_ms", "median ms", 1.0, "{:.0f}"),
    ),
    demo_trials=40,
    plots=("position_error", "rotation_error", "chi2", "dof"),
)
