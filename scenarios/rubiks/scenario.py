"""The ``rubiks`` scenario: one trial, its summary metrics, its figures (pre-touch Rubik's cube thesis, ch. 3).

A trial is a face sequence (:mod:`.cube`) executed through the grasp FSM
(:mod:`.fsm`) once per method, closed loop: each method's estimate commands
the free gripper, so the methods' trajectories differ, but every random draw
(calibration, encoder, ToF noise and faults, execution errors, slip) comes
from a stream named by (trial seed, grasp event, purpose) and is the same for
all methods.  ``graph_batch`` is the offline smoothing of ``graph_online``'s
own run: it has the same solve outcome and its own per-regrasp errors.

Per method a trial records, for every grasp event before which the estimate
is read (thesis: "prior to each re-grasp"), the RMSD of the in-hand estimate
over x and z of the holding gripper's frame, and whether and where the solve
failed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import gtsam
import numpy as np

from manipgraph.io.recording import NULL
from manipgraph.scenarios import harness
from manipgraph.scenarios.registry import Column, Scenario
from manipgraph.scenarios.rubiks import fsm, scene, sensing
from manipgraph.scenarios.rubiks.config import METHODS, RubiksConfig
from manipgraph.scenarios.rubiks.control import command, holding_q, nominal_q, target_frame
from manipgraph.scenarios.rubiks.cube import face_sequence
from manipgraph.scenarios.rubiks.frames import G_T_H, O_T_H_hold, grasp_frame, spec_key
from manipgraph.scenarios.rubiks.methods import Baseline, GraphTracker, PretouchReset, Tracker, smooth
from manipgraph.scenarios.rubiks.world import (
    GRASP_EXEC,
    GRASP_READING,
    HOLDER_READING,
    PICKUP,
    SCAN_TOF,
    TURN_SLIP,
    World,
)

_SEQUENCE = 99  # purpose id of the face-sequence stream
_TRACKERS = {"baseline": Baseline, "pretouch_reset": PretouchReset, "graph_online": GraphTracker}


def rmsd_xz(H_T_O_est, H_T_O_true) -> float:
    """Root-mean-square deviation over the x and z axes of the holding gripper's frame (thesis ch. 3.5.3)."""
    d = np.asarray(H_T_O_est.translation()) - np.asarray(H_T_O_true.translation())
    return float(np.sqrt((d[0] ** 2 + d[2] ** 2) / 2.0))


def trial_moves(trial: harness.Trial) -> list[str]:
    """The face sequence of ``trial`` (its own stream: the same for every method)."""
    c = trial.config
    return face_sequence(trial.rng(0, _SEQUENCE), solver=c.solver, min_turns=c.min_turns, max_turns=c.max_turns)[1]


def run_trial(config: RubiksConfig, seed: int, record=None) -> dict:
    """One trial: the face sequence, then every configured method on it; ``record``: the trial's 3-D
    recorder (:mod:`.scene` says what it shows), None for none.

    ``graph_batch`` smooths ``graph_online``'s own run (run here first when it is not configured)."""
    trial = harness.Trial(config, seed, record)
    moves = trial_moves(trial)
    online: dict = {}

    def closed_loop(tracker: Tracker) -> dict:
        record, truths = simulate(trial, moves, tracker)
        online[tracker.name] = (tracker, truths, record)
        return record

    def graph_batch() -> dict:
        if "graph_online" not in online:
            closed_loop(GraphTracker(config))
        return batch_record(*online["graph_online"], trial.record)

    runs = {name: (lambda cls=cls: closed_loop(cls(config))) for name, cls in _TRACKERS.items()}
    runs["graph_batch"] = graph_batch
    return {"moves": moves, "n_turns": len(moves), "tolerance_m": config.tolerance,
            "methods": harness.run_methods(config.methods, runs)}


def simulate(trial: harness.Trial, moves: list[str], tracker: Tracker,
             truth: Callable[[int, gtsam.Pose3], None] | None = None) -> tuple[dict, dict]:
    """Execute ``moves`` closed loop with ``tracker``'s estimates; returns (record, per event the true in-hand
    and world poses).

    ``truth(event, W_T_O)`` is told the true cube pose of every event while the holder is at home (its
    readings and the scan see it there), e.g. to export it."""
    config = trial.config
    mount, standoff = config.scan.mount, config.scan.standoff
    world = World(config, trial)
    start, steps = fsm.plan(moves)
    world.pickup(start.holder, start.grasp_point, trial.rng(0, PICKUP))
    tracker.start(start.holder, O_T_H_hold(start.holder, start.grasp_point))
    holder_gp = start.grasp_point
    kinds, rmsd, truths, choice_ms = [], [], {}, []
    turns, failure, scans = 0, None, 0
    for k, step in enumerate(steps, start=1):
        holder = world.holder
        free = fsm.other(holder)
        tracker.at_home(k, sensing.read(world, holding_q(holder), trial.rng(k, HOLDER_READING)))
        if truth is not None:
            truth(k, world.W_T_O())
        scan, n = None, 0
        t0 = time.perf_counter()
        while (key := tracker.next_scan(k, step)) is not None:
            choice_ms.append(1e3 * (time.perf_counter() - t0))
            q = command(free, tracker.W_T_O().compose(target_frame(key, holder, free, mount, standoff)),
                        tracker.W_T_B(free), nominal_q(free, holder, holder_gp, key, mount, standoff))
            scan = (q, sensing.sweep(world, free, q, trial.rng(k, SCAN_TOF, *([n] if n else []))))
            n += 1
            tracker.scan(k, scan[1])
            t0 = time.perf_counter()
        scans += n
        choice_ms.append(1e3 * (time.perf_counter() - t0))
        truths[k] = (world.H_T_O, world.W_T_O())
        rmsd.append(rmsd_xz(tracker.H_T_O(), world.H_T_O))
        kinds.append(step.reason if isinstance(step, fsm.Transfer) else "turn")
        if trial.record.enabled:
            scene.log_event(trial.record, tracker, world, k, kinds[-1], rmsd[-1], scan)
        key = spec_key(step)
        q = command(free, tracker.W_T_O().compose(target_frame(key, holder, free, mount, standoff)),
                    tracker.W_T_B(free), nominal_q(free, holder, holder_gp, key, mount, standoff))
        outcome = world.close(free, q, grasp_frame(step, holder), trial.rng(k, GRASP_EXEC))
        if not outcome.ok:
            failure = {"event": k, "kind": kinds[-1], "offset_m": [float(v) for v in outcome.offset]}
            scene.log_failure(trial.record, tracker, failure)
            break
        tracker.grasped(k, step, sensing.read(world, q, trial.rng(k, GRASP_READING)), grasp_frame(step, holder))
        if isinstance(step, fsm.Turn):
            world.turn_slip(trial.rng(k, TURN_SLIP))
            turns += 1
        else:
            world.take(step.taker, outcome)
            holder_gp = step.grasp_point
    tracker.finish()
    record = {"solved": failure is None, "turns_completed": turns, "events": len(rmsd), "kinds": kinds,
              "rmsd_m": rmsd, "failure": failure, "step_ms": [round(t, 4) for t in tracker.step_ms],
              "scans": scans, "rejected_sweeps": tracker.rejected_sweeps,
              "choice_ms": round(float(np.median(choice_ms)), 4) if choice_ms else 0.0}
    return record, truths


def batch_record(online: GraphTracker, truths: dict, online_record: dict, record=NULL) -> dict:
    """``graph_batch``: the online run's factors smoothed offline; errors at the same events (logged to the
    trial's recorder ``record`` beside the online estimate)."""
    t0 = time.perf_counter()
    est = smooth(online)
    solve_ms = 1e3 * (time.perf_counter() - t0)
    rmsd = []
    for k, (x, g) in sorted(online.event_keys.items()):
        rmsd.append(rmsd_xz(est.pose(g).compose(G_T_H).between(est.pose(x)), truths[k][0]))
    if record.enabled:
        scene.log_smoothed(record, est, online.event_keys, truths, rmsd)
    return {**online_record, "rmsd_m": rmsd, "step_ms": [round(solve_ms, 4)]}


def summarize(results: list[dict]) -> dict[str, dict[str, float]]:
    """Per method: solved rate, mean turns completed, pooled per-regrasp RMSD (median, p95), step latency."""
    out = {}
    for m in harness.methods_present(results, METHODS):
        recs = harness.method_records(results, m)
        rmsd = np.concatenate([np.asarray(r["rmsd_m"], dtype=float) for r in recs])
        row = {
            "solved_rate": float(np.mean([r["solved"] for r in recs])),
            "mean_turns_completed": float(np.mean([r["turns_completed"] for r in recs])),
            "mean_turns_required": float(np.mean([x["n_turns"] for x in results if m in x["methods"]])),
            "median_rmsd_m": float(np.median(rmsd)) if rmsd.size else float("nan"),
            "p95_rmsd_m": float(np.percentile(rmsd, 95)) if rmsd.size else float("nan"),
            "rmsd_over_tolerance": float(np.mean(rmsd > results[0]["tolerance_m"])) if rmsd.size else float("nan"),
            "mean_scans": float(np.mean([r.get("scans", 0) for r in recs])),
            "scans_per_regrasp": float(sum(r.get("scans", 0) for r in recs) / max(sum(r["events"] for r in recs), 1)),
            "rejected_sweeps_per_trial": float(np.mean([r.get("rejected_sweeps", 0) for r in recs])),
        }
        if m.startswith("graph"):
            steps = np.concatenate([np.asarray(r["step_ms"], dtype=float) for r in recs])
            row["median_step_ms"] = float(np.median(steps))
            row["p95_step_ms"] = float(np.percentile(steps, 95))
            row["median_choice_ms"] = float(np.median([r.get("choice_ms", 0.0) for r in recs]))
        out[m] = row
    return out


def figures(results: list[dict], out_dir: Path) -> list[Path]:
    """Fig. 3.4-style per-trial box plots of the RMSD before each regrasp, and a turns-completed histogram."""
    from manipgraph.scenarios.report import box_plot, histograms

    methods = list(summarize(results))
    panels = {m: [np.asarray(r["methods"][m]["rmsd_m"]) * 100.0 for r in results if m in r["methods"]]
              for m in methods}
    paths = [box_plot(Path(out_dir) / "rmsd_per_trial.png", panels, ylabel="RMSD over x, z before each regrasp (cm)",
                      hline=100.0 * results[0]["tolerance_m"], hline_label="half a sub-cube")]
    most = max(r["n_turns"] for r in results)
    turns = {m: [r["methods"][m]["turns_completed"] for r in results if m in r["methods"]] for m in methods}
    paths.append(histograms(Path(out_dir) / "turns_completed.png", turns, bins=np.arange(0, most + 2) - 0.5,
                            title="face turns completed per trial", xlabel="turns completed"))
    return paths


SCENARIO = Scenario(
    name="rubiks",
    title="Rubik's cube regrasp tracking (pre-touch thesis, Table 3.1)",
    config_cls=RubiksConfig,
    run_trial=run_trial,
    summarize=summarize,
    figures=figures,
    columns=(
        Column("solved_rate", "solved", 100.0, "{:.0f} %"),
        Column("mean_turns_completed", "avg turns done", 1.0, "{:.1f}"),
        Column("mean_turns_required", "of", 1.0, "{:.1f}"),
        Column("median_rmsd_m", "median RMSD (cm)", 100.0, "{:.2f}"),
        Column("p95_rmsd_m", "p95 RMSD (cm)", 100.0, "{:.2f}"),
        Column("scans_per_regrasp", "scans / regrasp", 1.0, "{:.2f}"),
        Column("median_step_ms", "median step (ms)", 1.0, "{:.2f}"),
        Column("p95_step_ms", "p95 step (ms)", 1.0, "{:.2f}"),
    ),
    demo_trials=10,
    plots=scene.PLOTS,
)
