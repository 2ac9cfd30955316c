"""The ``transparent`` scenario: one image, nine starts, every method; ADD-S summary and threshold curves (SilRef).

A trial is one simulated image of one object (SilRef scores every image of its datasets on its own):
the scene of :func:`.world.build`, then every configured method from each of the nine noisy starts of
§IV-A2 (the same starts for every method).  A *run* is one (image, start) pair, as in the paper's
percentages.  The metric is ADD-S (:func:`manipgraph.metrics.add_s`, SilRef eq. 5) over 1,000 model surface
samples; a run whose method could not run (a YOLO miss) keeps its start and is scored there, as SilRef
scores its undetected images.

A recorded trial (:mod:`manipgraph.io.recording`) has one step per start: the object at its true pose (grey),
every camera with the detector's mask, the contacts where the reported hand puts them (tbot); per start
the start itself and each method's refined pose (the graph methods' with their 3σ ellipsoid), the ADD-S of
each (``adds/<method>``, ``adds/start``), the graph methods' χ² per factor family, and an event where a
method kept its start.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import gtsam
import numpy as np

from manipgraph import metrics, se3
from manipgraph.io.recording import GREY
from manipgraph.scenarios import harness
from manipgraph.scenarios.registry import Column, Scenario
from manipgraph.scenarios.transparent import methods, world
from manipgraph.scenarios.transparent.config import ABLATIONS, METHODS, TransparentConfig

THRESHOLDS = (0.01, 0.02, 0.05)  # m: SilRef's ADD-S thresholds
METRIC_POINTS = 1000
_ORDER = METHODS + ABLATIONS
_COLORS = {"icp": "tab:red", "silref": "tab:blue", "graph": "tab:green", "graph_multistart": "tab:olive",
           "silref_silhouette": "tab:cyan", "silref_cue": "tab:purple", "graph_silhouette": "tab:gray",
           "graph_cue": "tab:brown", "graph_one_view": "tab:pink", "start": "k"}
_START = (250, 170, 0, 255)  # the noisy start in the recording


def _estimators(config: TransparentConfig, scene: world.Scene):
    """Method name → ``f(start) -> Outcome``."""
    return {
        "icp": lambda s: methods.icp(config, scene, s),
        "silref": lambda s: methods.silref(config, scene, s),
        "silref_silhouette": lambda s: methods.silref(config, scene, s, cue=False),
        "silref_cue": lambda s: methods.silref(config, scene, s, silhouette=False),
        "graph": lambda s: methods.graph(config, scene, s),
        "graph_silhouette": lambda s: methods.graph(config, scene, s, cue=False),
        "graph_cue": lambda s: methods.graph(config, scene, s, silhouette=False),
        "graph_multistart": lambda s: methods.graph_multistart(config, scene, s),
        "graph_one_view": lambda s: methods.graph(config, scene, s, views=1),
    }


def run_trial(config: TransparentConfig, seed: int, record=None) -> dict:
    """One image; every configured method from the nine starts; JSON-safe.  ``record``: the trial's 3-D
    recorder (the module docstring says what it shows), None for none."""
    trial = harness.Trial(config, seed, record)
    scene = world.build(config, trial.rng)
    points = scene.model.surface_samples(METRIC_POINTS, seed=3)[0]

    def adds(T) -> float:
        return metrics.add_s(points, scene.W_T_O, T)

    if trial.record.enabled:
        log_scene(trial.record, scene, [adds(s) for s in scene.starts])

    def runs(name, estimate):
        def method() -> dict:
            out = {"adds_m": [], "ran": [], "run_ms": [], "nees_t": []}
            for i, start in enumerate(scene.starts):
                t0 = time.perf_counter()
                outcome = estimate(start)
                out["run_ms"].append(round(1e3 * (time.perf_counter() - t0), 3))
                out["adds_m"].append(adds(outcome.W_T_O))
                out["ran"].append(outcome.ran)
                out["nees_t"].append(None if outcome.covariance is None else
                                     position_nees(outcome.W_T_O, outcome.covariance, scene.W_T_O))
                if trial.record.enabled:
                    log_run(trial.record, scene.model, name, i, outcome, out["adds_m"][-1])
            return out
        return method

    table = {name: runs(name, f) for name, f in _estimators(config, scene).items()}
    params = {"object": scene.object_name, "detected": scene.detection is not None,
              "visible_px": int(scene.view.visible.mask.sum()), "occluded_px": int(scene.view.occluded.sum()),
              "rays": 0 if scene.rays is None else len(scene.rays.d_C),
              "contacts": 0 if scene.contacts is None else len(scene.contacts.p_S),
              "start_rotation_rad": [a for a, _ in scene.start_labels],
              "start_translation_frac": [f for _, f in scene.start_labels],
              "start_adds_m": [adds(s) for s in scene.starts]}
    return {"params": params, "methods": harness.run_methods(config.methods, table)}


_SHARED = ("true", "start", "hand_reported", "contacts", "table")  # log_scene's names every method's view shows


def log_scene(record, scene: world.Scene, start_adds: list[float]) -> None:
    """The scene at step 0 (truth, cameras with their masks, the contacts or the table) and each start at its
    step."""
    record.step(0)
    record.object_pose("true/object", scene.model, scene.W_T_O, color=GREY, outline=True)
    for k, view in enumerate(scene.views):
        image = view.view.visible
        record.camera(f"camera_{k}", view.W_T_C, image.K, image.mask.shape,
                      mask=None if view.detection is None else view.detection.mask)
        if view.detection is None:
            record.event(f"camera {k}: the detector missed the object", level="WARN")
    if scene.contacts is not None:
        record.frame("hand_reported", scene.W_T_G_reported)
        record.points("contacts", se3.transform_points(scene.W_T_G_reported, scene.contacts.p_S), radius=0.002)
    else:
        record.frame("table", gtsam.Pose3(), axis_length=0.1)
    for i, (start, (rotation, fraction), e) in enumerate(zip(scene.starts, scene.start_labels, start_adds)):
        record.step(i)
        record.object_pose("start/object", scene.model, start, color=_START)
        record.scalar("adds/start", e)
        record.event(f"start {i}: {np.degrees(rotation):.0f}° and {fraction:.2f} × the object's size off")


def log_run(record, model, method: str, i: int, outcome: methods.Outcome, adds: float) -> None:
    """``method``'s refinement from start ``i``: its pose (and ellipsoid), ADD-S and χ² per factor family, in a
    3-D view of its own beside the truth, the start and the contacts or the table (the cameras' masks have
    their own views)."""
    record.view(method, show=[method, *_SHARED])
    record.step(i)
    record.object_pose(f"{method}/object", model, outcome.W_T_O, covariance=outcome.covariance,
                       color=to_rgba(_COLORS.get(method, "tab:gray")))
    record.scalar(f"adds/{method}", adds)
    if outcome.report is not None:
        record.report(method, outcome.report)
    if not outcome.ran:
        record.event(f"{method}, start {i}: could not run, kept the start", level="WARN")


def to_rgba(name: str) -> tuple[int, int, int, int]:
    """A matplotlib colour name as 8-bit RGBA (the recording and the figures colour a method alike)."""
    from matplotlib.colors import to_rgba as rgba

    return tuple(int(round(255 * c)) for c in rgba(name))


def adds_values(results: Sequence[dict], method: str) -> np.ndarray:
    """Every run's ADD-S (m) of ``method`` (``"start"``: the noisy starts themselves)."""
    if method == "start":
        return np.concatenate([r["params"]["start_adds_m"] for r in results]) if results else np.zeros(0)
    return harness.values(results, method, "adds_m").ravel()


def summarize(results: list[dict]) -> dict[str, dict[str, float]]:
    """Per method: % of runs below 1 / 2 / 5 cm ADD-S, median ADD-S, median ms per run, runs; for the graph
    methods the translation NEES (3 dof) over the runs below 2 cm."""
    out = {}
    for m in ["start", *harness.methods_present(results, _ORDER)]:
        e = adds_values(results, m)
        row = {f"adds_pct_{int(round(t * 100))}cm": float(100.0 * np.mean(e < t)) for t in THRESHOLDS}
        row["median_adds_mm"] = float(1e3 * np.median(e))
        row["runs"] = int(e.size)
        if m != "start":
            row["median_ms"] = float(np.median(harness.values(results, m, "run_ms")))
            nees = harness.values(results, m, "nees_t").ravel()
            good = np.isfinite(nees) & (e < 0.02)
            if good.any():
                row["nees_t_mean"] = float(np.mean(nees[good]))
        out[m] = row
    return out


def figures(results: list[dict], out_dir: Path) -> list[Path]:
    """ADD-S threshold curves (SilRef Figs 5–9 layout): all runs, then one panel per start rotation."""
    names = ["start", *harness.methods_present(results, _ORDER)]
    rotations = sorted(set(np.concatenate([r["params"]["start_rotation_rad"] for r in results])))
    path = Path(out_dir) / "adds_curves.png"
    grid = np.linspace(0.0, 0.1, 201)
    with harness.figure(path, 1, 1 + len(rotations), figsize=(4.0 * (1 + len(rotations)), 3.6)) as (fig, axes):
        for col, rotation in enumerate([None, *rotations]):
            ax = axes[0, col]
            for m in names:
                e = adds_values(results, m)
                if rotation is not None:
                    e = e[np.concatenate([r["params"]["start_rotation_rad"] for r in results]) == rotation]
                ax.plot(100 * grid, 100 * np.mean(e[:, None] < grid[None], axis=0), color=_COLORS.get(m), label=m,
                        ls="--" if m == "start" else "-")
            ax.set_xlabel("ADD-S threshold (cm)")
            ax.set_ylim(0, 100)
            ax.grid(alpha=0.3)
            ax.set_title("all runs" if rotation is None else f"start rotation {np.degrees(rotation):.0f}°")
        axes[0, 0].set_ylabel("% of runs below")
        axes[0, 0].legend(fontsize=7)
    return [path]


def position_nees(W_T_O, covariance: np.ndarray, W_T_O_true) -> float:
    """Translation NEES (3 dof, world frame) of an estimate with its 6×6 body-frame covariance."""
    P = se3.position_covariance_world(W_T_O, covariance)
    e = se3.translation(W_T_O) - se3.translation(W_T_O_true)
    return float(e @ np.linalg.solve(P, e))


SCENARIO = Scenario(
    name="transparent",
    title="Transparent objects: silhouette + tactile / surface refinement (SilRef, Tables I/II)",
    config_cls=TransparentConfig,
    run_trial=run_trial,
    summarize=summarize,
    figures=figures,
    columns=(
        Column("adds_pct_1cm", "<1 cm %", 1.0, "{:.1f}"),
        Column("adds_pct_2cm", "<2 cm %", 1.0, "{:.1f}"),
        Column("adds_pct_5cm", "<5 cm %", 1.0, "{:.1f}"),
        Column("median_adds_mm", "median ADD-S mm", 1.0, "{:.1f}"),
        Column("median_ms", "median ms/run", 1.0, "{:.0f}"),
        Column("runs", "runs", 1.0, "{:.0f}"),
    ),
    demo_trials=2,
    plots=("adds", "chi2", "dof"),
)
