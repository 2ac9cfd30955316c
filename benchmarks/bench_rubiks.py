"""The rubiks scenario: iSAM2 latency on its own measurement stream, and sweep throughput.

Rows:

* ``graph_online`` per-step latency (median, p95): the steps one default
  trial fed to iSAM2 (one per grasp event: kinematic factors, grasp/slip and
  regrasp factors, a gated proximity-range factor) replayed into a fresh
  :class:`~manipgraph.estimators.incremental.IncrementalTracker`; baseline: a
  warm-started batch LM re-solve of the whole graph after each of the same
  steps (``BatchSmoother.update``).  ``ratio`` = baseline / value.
* sweep throughput (trials per second) with 2 local workers against 1, both
  in fresh processes: in steady state (after each worker's first trial, from
  the ``finished_at`` stamps) and end to end, start-up included (imports and
  the cell's inverse kinematics, several seconds per process, which a
  12-trial sweep does not amortise).  ``ratio`` = throughput(2) / throughput(1).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from benchmarks._timing import row, step_latencies
from manipgraph.estimators.config import get_estimator
from manipgraph.scenarios.config import build_config
from manipgraph.scenarios.harness import Trial
from manipgraph.scenarios.rubiks.config import RubiksConfig
from manipgraph.scenarios.rubiks.cube import face_sequence
from manipgraph.scenarios.rubiks.methods import GraphTracker
from manipgraph.scenarios.rubiks.scenario import _SEQUENCE, simulate
from manipgraph.scenarios.runner import TRIALS_FILE

STREAM_SEED = 2
THROUGHPUT_TRIALS = 12
THROUGHPUT_SET: list[str] = []  # the default config, all four methods
QUICK_SET = ["min_turns=2", "max_turns=2"]  # --quick: two-turn trials

_SWEEP = """
import sys, time
from manipgraph.scenarios.runner import run_sweep

if __name__ == "__main__":
    t0 = time.perf_counter()
    run_sweep("rubiks", trials=int(sys.argv[2]), out=sys.argv[1], workers=int(sys.argv[3]), overrides=sys.argv[4:],
              progress=False)
    print(time.perf_counter() - t0)
"""


def rubiks_stream(seed: int = STREAM_SEED, overrides: Sequence[str] = ()):
    """The iSAM2 steps of one ``graph_online`` trial (default config unless ``overrides``; plain Step objects,
    rebuilt in this process)."""
    config = build_config(RubiksConfig, {"methods": ["graph_online"]}, overrides)
    trial = Trial(config, seed)
    _, moves = face_sequence(trial.rng(0, _SEQUENCE), solver=config.solver, min_turns=config.min_turns,
                             max_turns=config.max_turns)
    tracker = GraphTracker(config)
    simulate(trial, moves, tracker)
    return tracker.steps, config


def _sweep(workers: int, out: Path, trials: int, overrides: Sequence[str]) -> tuple[float, float]:
    """(end-to-end seconds, steady-state trials/s) of a fresh-process sweep with ``workers`` workers.

    Steady state leaves out each worker's first trial (process start-up): rate over the completions after
    the first ``workers`` ones, from the ``finished_at`` stamps in ``trials.jsonl``."""
    done = subprocess.run([sys.executable, "-c", _SWEEP, str(out), str(trials), str(workers),
                           *overrides], capture_output=True, text=True, check=True)
    stamps = sorted(json.loads(line)["finished_at"] for line in (out / TRIALS_FILE).read_text().splitlines())
    steady = (len(stamps) - workers) / (stamps[-1] - stamps[workers - 1])
    return float(done.stdout.strip().splitlines()[-1]), steady


def run(quick: bool = False) -> list[dict]:
    n = 3 if quick else THROUGHPUT_TRIALS
    overrides = QUICK_SET if quick else THROUGHPUT_SET
    steps, config = rubiks_stream(overrides=overrides)
    isam = 1e3 * step_latencies(get_estimator(config.estimator), steps)
    batch = 1e3 * step_latencies(get_estimator(config.estimator.model_copy(update={"kind": "lm"})), steps)
    rows = []
    for label, q in (("median", 50), ("p95", 95)):
        v, b = float(np.percentile(isam, q)), float(np.percentile(batch, q))
        rows.append(row(f"rubiks graph_online iSAM2 step latency ({label}, {len(steps)} steps)", v, "ms",
                        f"batch LM re-solve per step ({label})", b, lower_is_better=True))
    with tempfile.TemporaryDirectory() as tmp:
        t1, steady1 = _sweep(1, Path(tmp) / "one", n, overrides)
        t2, steady2 = _sweep(2, Path(tmp) / "two", n, overrides)
    rows.append(row(f"rubiks sweep throughput, 2 workers, steady state ({n} trials)", steady2, "trials/s",
                    "1 worker, steady state", steady1, lower_is_better=False))
    rows.append(row(f"rubiks sweep throughput, 2 workers, end to end with start-up ({n} trials)", n / t2,
                    "trials/s", "1 worker, end to end", n / t1, lower_is_better=False))
    return rows
