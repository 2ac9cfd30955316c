"""Estimator latency on the rubiks-like workload (manipgraph.sim.workload).

Per step: 1 regrasp between + 1 prior-like kinematic factor + 3 Python
factors (two tactile-contact pads of 3 points, one 3-beam ToF reading); one
camera detection anchors the first step (``vision_every=None``: a
calibration variable observed at every step would make every iSAM2 update
re-eliminate the whole tree).  Latencies are the median and 95th percentile
of ``update(step)`` over the 50 steps before each size.  Rows:

* iSAM2 tracker (defaults) at 50, 200, 1,000 and 5,000 steps; baseline: a
  warm-started batch LM re-solve of the whole graph at 50 and 200 steps
  (re-solves timed for the last 3 steps only), and iSAM2 itself at 50 steps
  for the longer runs (flatness: ratio ≈ 1 means the per-step cost does not
  grow);
* the same tracker against ``linearize_python="isam2"`` (the Python factors
  relinearised inside iSAM2, where each evaluation copies every variable) at
  1,000 steps;
* fixed-lag (lag 5 s, both backends) at 1,000 and 5,000 steps, against iSAM2
  at the same size;
* EKF / UKF per step over 200 steps, against iSAM2 at 200 steps.

``ratio`` = baseline / value (> 1: faster than the baseline).  The machine is
shared: compare ratios, which are measured in the same run.
"""

from __future__ import annotations

import numpy as np
from gtsam.symbol_shorthand import C

from benchmarks._timing import row, step_latencies
from manipgraph.estimators import BatchSmoother, FilterBaseline, FixedLagTracker, IncrementalTracker
from manipgraph.graph import Graph
from manipgraph.sim.workload import tracking_problem

SIZES = (50, 200, 1000, 5000)
BATCH_SIZES = (50, 200)
LAG_SIZES = (1000, 5000)
NATIVE_SIZE = 1000
FILTER_STEPS = 200
WINDOW = 50
BATCH_SAMPLES = 3
MS = 1e3


def _at(latencies: np.ndarray, n: int) -> tuple[float, float]:
    """(median, p95) in ms over the ``WINDOW`` steps before step ``n``."""
    window = latencies[max(0, n - WINDOW):n]
    return MS * float(np.median(window)), MS * float(np.percentile(window, 95))


def _batch_resolve(steps, n: int) -> float:
    """Median warm-started batch re-solve per step at ``n`` steps, in ms."""
    smoother = BatchSmoother(check_observability=False)
    graph = Graph()
    for s in steps[:n - BATCH_SAMPLES]:
        graph.add_step(s)
    smoother.solve(graph)  # the solved prefix; update() continues from it
    return MS * float(np.median(step_latencies(smoother, steps[n - BATCH_SAMPLES:n])))


def run(quick: bool = False) -> list[dict]:
    sizes = (20, 50) if quick else SIZES
    problem = tracking_problem(max(sizes), seed=0, contacts_per_finger=3, tof_beams=3, vision_every=None)
    steps = problem.steps
    isam = step_latencies(IncrementalTracker(), steps)
    rows = []
    first = _at(isam, sizes[0])[0]
    for n in sizes:
        med, p95 = _at(isam, n)
        if n in BATCH_SIZES:
            baseline, value = "batch LM re-solve (warm start)", _batch_resolve(steps, n)
        else:
            baseline, value = f"isam2 median @ {sizes[0]} steps", first
        rows.append(row(f"isam2 per-step median @ {n} steps", med, "ms", baseline, value, lower_is_better=True))
        rows.append(row(f"isam2 per-step p95 @ {n} steps", p95, "ms", baseline, value, lower_is_better=True))
    if NATIVE_SIZE <= max(sizes):
        native = _at(step_latencies(IncrementalTracker(linearize_python="isam2"), steps[:NATIVE_SIZE]), NATIVE_SIZE)
        for label, mine, theirs in zip(("median", "p95"), _at(isam, NATIVE_SIZE), native):
            rows.append(row(f"isam2 per-step {label} @ {NATIVE_SIZE} steps, Python factors by the tracker", mine,
                            "ms", f"Python factors inside iSAM2, {label}", theirs, lower_is_better=True))
    lag_sizes = [n for n in LAG_SIZES if n <= max(sizes)]
    if lag_sizes:
        for label, backend in (("incremental", "incremental"), ("batch", "batch")):
            lat = step_latencies(FixedLagTracker(5.0, backend=backend, persistent=[C(0)]), steps[:max(lag_sizes)])
            for n in lag_sizes:
                med, p95 = _at(lat, n)
                ref = _at(isam, n)[0]
                rows.append(row(f"fixed-lag {label} (5 s) per-step median @ {n} steps", med, "ms",
                                f"isam2 median @ {n} steps", ref, lower_is_better=True))
                rows.append(row(f"fixed-lag {label} (5 s) per-step p95 @ {n} steps", p95, "ms",
                                f"isam2 median @ {n} steps", ref, lower_is_better=True))
    short = steps[:FILTER_STEPS]
    ref = MS * float(np.median(isam[:FILTER_STEPS]))  # (fewer steps when quick: the problem is shorter)
    for label, est in (("EKF", FilterBaseline("ekf", persistent=[C(0)])), ("UKF", FilterBaseline("ukf", persistent=[C(0)]))):
        rows.append(row(f"{label} per-step median @ {FILTER_STEPS} steps",
                        MS * float(np.median(step_latencies(est, short))), "ms", f"isam2 median @ {FILTER_STEPS} steps",
                        ref, lower_is_better=True))
    return rows
