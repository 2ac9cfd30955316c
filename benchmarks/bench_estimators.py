"""Estimator latency on the rubiks-like workload (manipgraph.estimators.workload).

Per step: 1 regrasp between + 1 prior-like kinematic factor + 3 custom
factors (two tactile-contact pads of 3 points, one 3-beam ToF reading); one
camera detection anchors the first step (``vision_every=None``: a
calibration variable observed at every step would make every iSAM2 update
re-eliminate the whole tree).  Rows:

* iSAM2 per-step latency (median, p95) over the last 50 steps before 50, 200,
  1,000 and 5,000 steps; baseline: a warm-started batch LM re-solve of the
  whole graph at the same size (50 and 200 steps; re-solves are timed for the
  last 3 steps only), and for the longer runs iSAM2 itself at 50 steps
  (flatness: ratio ≈ 1 means the per-step cost does not grow);
* fixed-lag (lag 5 s, both backends) and EKF / UKF per step over 200 steps,
  against iSAM2 on the same 200 steps.

``ratio`` = baseline / value (> 1: faster than the baseline).
"""

from __future__ import annotations

import time

import numpy as np
from gtsam.symbol_shorthand import C

from manipgraph.estimators import BatchSmoother, FilterBaseline, FixedLagTracker, IncrementalTracker
from manipgraph.estimators.workload import tracking_problem
from manipgraph.graph import Graph

SIZES = (50, 200, 1000, 5000)
BATCH_SIZES = (50, 200)
WINDOW = 50
BATCH_SAMPLES = 3


def _timed(estimator, steps) -> np.ndarray:
    out = np.empty(len(steps))
    for i, step in enumerate(steps):
        t0 = time.perf_counter()
        estimator.update(step)
        out[i] = time.perf_counter() - t0
    return out


def _batch_resolve(steps, n: int) -> float:
    """Median warm-started batch re-solve per step at ``n`` steps."""
    smoother = BatchSmoother(check_observability=False)
    graph = Graph()
    for s in steps[:n - BATCH_SAMPLES]:
        graph.add_step(s)
    smoother.solve(graph)  # the solved prefix; update() continues from it
    return float(np.median(_timed(smoother, steps[n - BATCH_SAMPLES:n])))


def _row(name, value, unit, baseline, baseline_value):
    return {"name": name, "value": value, "unit": unit, "baseline": baseline, "baseline_value": baseline_value,
            "ratio": baseline_value / value}


def run(sizes=SIZES) -> list[dict]:
    problem = tracking_problem(max(sizes), seed=0, contacts_per_finger=3, tof_beams=3, vision_every=None)
    steps = problem.steps
    isam = _timed(IncrementalTracker(), steps)
    ms = 1e3
    rows = []
    first = None
    for n in sizes:
        window = isam[max(0, n - WINDOW):n]
        med, p95 = ms * float(np.median(window)), ms * float(np.percentile(window, 95))
        first = med if first is None else first
        if n in BATCH_SIZES:
            batch = ms * _batch_resolve(steps, n)
            rows.append(_row(f"isam2 per-step median @ {n} steps", med, "ms", "batch LM re-solve (warm start)", batch))
            rows.append(_row(f"isam2 per-step p95 @ {n} steps", p95, "ms", "batch LM re-solve (warm start)", batch))
        else:
            rows.append(_row(f"isam2 per-step median @ {n} steps", med, "ms", f"isam2 median @ {sizes[0]} steps", first))
            rows.append(_row(f"isam2 per-step p95 @ {n} steps", p95, "ms", f"isam2 median @ {sizes[0]} steps", first))
    short = steps[:200]
    ref = ms * float(np.median(isam[:200]))
    for label, est in (("fixed-lag incremental (5 s)", FixedLagTracker(5.0, persistent=[C(0)])),
                       ("fixed-lag batch (5 s)", FixedLagTracker(5.0, backend="batch", persistent=[C(0)])),
                       ("EKF", FilterBaseline("ekf", persistent=[C(0)])),
                       ("UKF", FilterBaseline("ukf", persistent=[C(0)]))):
        rows.append(_row(f"{label} per-step median @ 200 steps", ms * float(np.median(_timed(est, short))), "ms",
                         "isam2 median @ 200 steps", ref))
    return rows


if __name__ == "__main__":
    for r in run():
        print(f"{r['name']:<48}{r['value']:>10.3f} {r['unit']:<3} vs {r['baseline']:<34}{r['baseline_value']:>10.3f}  ×{r['ratio']:.1f}")
