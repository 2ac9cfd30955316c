"""The rubiks scenario: iSAM2 latency on its own measurement stream, and sweep throughput.

Rows:

* ``graph_online`` per-step latency (median, p95): the steps one default
  trial fed to iSAM2 (one per grasp event: kinematic factors, grasp/slip and
  regrasp factors, a gated proximity-range factor) replayed into a fresh
  :class:`~manipgraph.estimators.incremental.IncrementalTracker`; baseline: a
  warm-started batch LM re-solve of the whole graph after each of the same
  steps (``BatchSmoother.update``).  ``ratio`` = baseline / value.
* sweep throughput (trials per second) with 2 local workers against 1, both
  in fresh processes that pay their start-up (imports, the cell's inverse
  kinematics) like a real sweep.  ``ratio`` = throughput(2) / throughput(1).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from manipgraph.estimators.batch import BatchSmoother
from manipgraph.estimators.incremental import IncrementalTracker
from manipgraph.scenarios.rubiks.config import RubiksConfig
from manipgraph.scenarios.rubiks.cube import face_sequence
from manipgraph.scenarios.rubiks.methods import GraphTracker
from manipgraph.scenarios.rubiks.scenario import _SEQUENCE, simulate
from manipgraph.scenarios.rubiks.world import event_rng

STREAM_SEED = 2
THROUGHPUT_TRIALS = 12
THROUGHPUT_SET = ["methods=baseline,pretouch_reset"]

_SWEEP = """
import sys, time
from manipgraph.scenarios.runner import run_sweep

if __name__ == "__main__":
    t0 = time.perf_counter()
    run_sweep("rubiks", trials=int(sys.argv[2]), out=sys.argv[1], workers=int(sys.argv[3]), overrides=sys.argv[4:],
              progress=False)
    print(time.perf_counter() - t0)
"""


def rubiks_stream(seed: int = STREAM_SEED):
    """The iSAM2 steps of one default ``graph_online`` trial (plain Step objects, rebuilt in this process)."""
    config = RubiksConfig(methods=("graph_online",))
    _, moves = face_sequence(event_rng(seed, 0, _SEQUENCE), solver=config.solver, min_turns=config.min_turns,
                             max_turns=config.max_turns)
    tracker = GraphTracker(config)
    simulate(config, seed, moves, tracker)
    return tracker.steps, config


def _latencies(estimator, steps) -> np.ndarray:
    out = np.empty(len(steps))
    for i, step in enumerate(steps):
        t0 = time.perf_counter()
        estimator.update(step)
        out[i] = 1e3 * (time.perf_counter() - t0)
    return out


def _sweep_seconds(workers: int, out: Path) -> float:
    done = subprocess.run([sys.executable, "-c", _SWEEP, str(out), str(THROUGHPUT_TRIALS), str(workers),
                           *THROUGHPUT_SET], capture_output=True, text=True, check=True)
    return float(done.stdout.strip().splitlines()[-1])


def run() -> list[dict]:
    steps, config = rubiks_stream()
    isam = _latencies(IncrementalTracker(relinearize_threshold=config.graph.relinearize_threshold), steps)
    batch = _latencies(BatchSmoother("lm", check_observability=False), steps)
    rows = []
    for label, q in (("median", 50), ("p95", 95)):
        v, b = float(np.percentile(isam, q)), float(np.percentile(batch, q))
        rows.append({"name": f"rubiks graph_online iSAM2 step latency ({label}, {len(steps)} steps)", "value": v,
                     "unit": "ms", "baseline": f"batch LM re-solve per step ({label})", "baseline_value": b,
                     "ratio": b / v})
    with tempfile.TemporaryDirectory() as tmp:
        t1 = _sweep_seconds(1, Path(tmp) / "one")
        t2 = _sweep_seconds(2, Path(tmp) / "two")
    rows.append({"name": f"rubiks sweep throughput, 2 workers ({THROUGHPUT_TRIALS} trials)",
                 "value": THROUGHPUT_TRIALS / t2, "unit": "trials/s", "baseline": "1 worker",
                 "baseline_value": THROUGHPUT_TRIALS / t1, "ratio": t1 / t2})
    return rows
