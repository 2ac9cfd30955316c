"""Estimator latency on the rubiks-like workload (manipgraph.sim.workload) and the public pose graphs.

Rubiks-like workload, per step: 1 regrasp between + 1 prior-like kinematic factor + 3 Python factors (two
tactile-contact pads of 3 points, one 3-beam ToF reading); one camera detection anchors the first step
(``vision_every=None``: a calibration variable observed at every step would make every iSAM2 update
re-eliminate the whole tree).  Latencies are the median and 95th percentile of ``update(step)`` over the 50
steps before each size.  Rows:

* ``isam2`` — :class:`IncrementalTracker` (defaults) at 100, 1,000, 5,000 and 10,000 steps, against itself at
  1,000 steps (growth; ratio < 1: slower than at 1,000); at 100 steps against a warm-started batch LM
  re-solve of the whole graph (re-solves timed for the last 3 steps only);
* ``raw gtsam.ISAM2`` — GTSAM's ISAM2 (default parameters) fed the same steps' built-in factors only (the
  Python factors need the tracker: inside ISAM2 each evaluation copies every variable) and a loose prior every
  50 steps, the pure-GTSAM share;
* ``online tracker`` — :class:`FixedLagTracker` (incremental backend, lag 5 s, C(0) persistent: the
  bounded-latency tracker with the whole history smoothable on demand) at the same sizes, against the iSAM2
  tracker at the same size; ``online tracker smooth()`` — the full-history batch solve on demand at 1,000 steps;
* the same iSAM2 tracker against ``linearize_python="gtsam"`` at 1,000 steps; fixed-lag batch backend at
  1,000 and 5,000 steps; EKF / UKF per step over 200 steps, against iSAM2 at 200 steps.

Public pose graphs (GTSAM's ``gtsam/Data``, loaded by :mod:`manipgraph.io.g2o`):

* ``sphere2500 batch solve`` — ``BatchSmoother()`` defaults (observability check on) against GTSAM's LM with
  its default parameters from the same odometry start; the final errors and their relative difference are in
  the row (``final_error``, ``gtsam_final_error``);
* ``sphere2500[:N] gnc, 5 % outliers`` — the first N poses (1,000 and, outside ``--quick``, all 2,500) with
  5 % false loop closures added (random rotation, translation uniform in ±10 m,
  :mod:`manipgraph.sim.pose_graph`): ``BatchSmoother("gnc")`` with its defaults against
  ``gtsam.GncLMOptimizer`` (default parameters, the odometry and the anchor as known inliers, GTSAM having no
  families); the row holds the outliers flagged, the true loop closures rejected, the clean graph's error at
  each solution and their relative difference.

``ratio`` = baseline / value (> 1: faster than the baseline).  The machine is shared: compare ratios, which
are measured in the same run.
"""

from __future__ import annotations

import os
import time

import gtsam
import numpy as np
from gtsam.symbol_shorthand import C

from benchmarks._timing import row, step_latencies
from manipgraph.estimators import BatchSmoother, FilterBaseline, FixedLagTracker, IncrementalTracker
from manipgraph.graph import Graph
from manipgraph.io import g2o
from manipgraph.sim.pose_graph import with_random_loop_closures
from manipgraph.sim.workload import tracking_problem

SIZES = (100, 1000, 5000, 10000)
REFERENCE = 1000  # growth is measured against this size
LAG_S = 5.0
BATCH_SIZE = 100
LAG_BATCH_SIZES = (1000, 5000)
NATIVE_SIZE = 1000
FILTER_STEPS = 200
WINDOW = 50
BATCH_SAMPLES = 3
OUTLIER_FRACTION = 0.05
OUTLIER_RANGE_M = 10.0  # false loop closures' translation, uniform in ± this per axis
GNC_SIZES = (1000, 2500)  # first poses of sphere2500 in the GNC rows
RAW_PRIOR_EVERY = 50
MS = 1e3
DATA = os.path.join(os.path.dirname(gtsam.__file__), "Data")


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


def raw_isam2_latencies(steps) -> np.ndarray:
    """Seconds per ``gtsam.ISAM2.update`` (default parameters) with each step's built-in factors, plus a loose
    prior (1 rad / 1 m) on every ``RAW_PRIOR_EVERY``-th new pose: without the Python factors the object chain is
    held by the regrasp factors alone and becomes numerically indeterminate after ~8,000 steps."""
    isam, out = gtsam.ISAM2(gtsam.ISAM2Params()), []
    loose = gtsam.noiseModel.Isotropic.Sigma(6, 1.0)
    for t, s in enumerate(steps):
        graph = gtsam.NonlinearFactorGraph()
        for f in s.factors:
            if not isinstance(f.factor, gtsam.CustomFactor):
                graph.add(f.factor)
        if t % RAW_PRIOR_EVERY == 0:
            for k, v in s.values.items():
                if isinstance(v, gtsam.Pose3):
                    graph.add(gtsam.PriorFactorPose3(k, v, loose))
        used = {k for i in range(graph.size()) for k in graph.at(i).keys()}
        values = gtsam.Values()
        for k, v in s.values.items():
            if k in used:
                values.insert(k, v)
        t0 = time.perf_counter()
        isam.update(graph, values)
        out.append(time.perf_counter() - t0)
    return np.array(out)


def tracking_rows(sizes=SIZES) -> list[dict]:
    problem = tracking_problem(max(sizes), seed=0, contacts_per_finger=3, tof_beams=3, vision_every=None)
    steps = problem.steps
    ref = min(REFERENCE, max(sizes))
    isam = step_latencies(IncrementalTracker(), steps)
    online = FixedLagTracker(LAG_S, persistent=[C(0)])
    lag = step_latencies(online, steps)
    raw = raw_isam2_latencies(steps)
    rows = []
    for n in sizes:
        (med, p95), (omed, op95), (rmed, rp95) = _at(isam, n), _at(lag, n), _at(raw, n)
        if n == BATCH_SIZE:
            baseline, value = "batch LM re-solve (warm start)", _batch_resolve(steps, n)
        else:
            baseline, value = f"isam2 median @ {ref} steps", _at(isam, ref)[0]
        rows.append(row(f"isam2 per-step median @ {n} steps", med, "ms", baseline, value, lower_is_better=True))
        rows.append(row(f"isam2 per-step p95 @ {n} steps", p95, "ms", baseline, value, lower_is_better=True))
        rows.append(row(f"raw gtsam.ISAM2 per-step median @ {n} steps, built-in factors", rmed, "ms",
                        f"raw gtsam.ISAM2 median @ {ref} steps", _at(raw, ref)[0], lower_is_better=True))
        rows.append(row(f"raw gtsam.ISAM2 per-step p95 @ {n} steps, built-in factors", rp95, "ms",
                        f"raw gtsam.ISAM2 median @ {ref} steps", _at(raw, ref)[0], lower_is_better=True))
        rows.append(row(f"online tracker per-step median @ {n} steps", omed, "ms", f"isam2 median @ {n} steps", med,
                        lower_is_better=True))
        rows.append(row(f"online tracker per-step p95 @ {n} steps", op95, "ms", f"isam2 p95 @ {n} steps", p95,
                        lower_is_better=True))
        if n != ref:
            rows.append(row(f"online tracker growth, median @ {n} / @ {ref} steps", omed / _at(lag, ref)[0], "×",
                            "flat (1.0)", 1.0, lower_is_better=True))
    smooth_steps = steps[:ref]
    partial = FixedLagTracker(LAG_S, persistent=[C(0)])
    for s in smooth_steps:
        partial.update(s)
    t0 = time.perf_counter()
    partial.smooth()
    smooth = time.perf_counter() - t0
    graph = Graph()
    for s in smooth_steps:
        graph.add_step(s)
    t0 = time.perf_counter()
    BatchSmoother().solve(graph)
    rows.append(row(f"online tracker smooth() @ {ref} steps", smooth, "s", "BatchSmoother() from the raw start",
                    time.perf_counter() - t0, lower_is_better=True))
    if NATIVE_SIZE <= max(sizes):
        native = _at(step_latencies(IncrementalTracker(linearize_python="gtsam"), steps[:NATIVE_SIZE]), NATIVE_SIZE)
        for label, mine, theirs in zip(("median", "p95"), _at(isam, NATIVE_SIZE), native):
            rows.append(row(f"isam2 per-step {label} @ {NATIVE_SIZE} steps, Python factors by the tracker", mine,
                            "ms", f"Python factors inside iSAM2, {label}", theirs, lower_is_better=True))
    lag_sizes = [n for n in LAG_BATCH_SIZES if n <= max(sizes)]
    if lag_sizes:
        lat = step_latencies(FixedLagTracker(LAG_S, backend="batch", persistent=[C(0)]), steps[:max(lag_sizes)])
        for n in lag_sizes:
            med, p95 = _at(lat, n)
            ref_n = _at(isam, n)[0]
            rows.append(row(f"fixed-lag batch (5 s) per-step median @ {n} steps", med, "ms",
                            f"isam2 median @ {n} steps", ref_n, lower_is_better=True))
            rows.append(row(f"fixed-lag batch (5 s) per-step p95 @ {n} steps", p95, "ms",
                            f"isam2 median @ {n} steps", ref_n, lower_is_better=True))
    short = steps[:FILTER_STEPS]
    ref200 = MS * float(np.median(isam[:FILTER_STEPS]))  # (fewer steps when quick: the problem is shorter)
    for label, kind in (("EKF", "ekf"), ("UKF", "ukf")):
        est = FilterBaseline(kind, persistent=[C(0)])
        rows.append(row(f"{label} per-step median @ {FILTER_STEPS} steps",
                        MS * float(np.median(step_latencies(est, short))), "ms", f"isam2 median @ {FILTER_STEPS} steps",
                        ref200, lower_is_better=True))
    return rows


def _nonlinear(graph: Graph) -> gtsam.NonlinearFactorGraph:
    nl = gtsam.NonlinearFactorGraph()
    for f in graph.factors:
        nl.add(f.factor)
    return nl


def gnc_row(clean: Graph, label: str) -> dict:
    """``BatchSmoother("gnc")`` (defaults) against ``gtsam.GncLMOptimizer`` on ``clean`` with 5 % false loop
    closures; both solutions scored on the clean graph."""
    dirty, injected = with_random_loop_closures(clean, OUTLIER_FRACTION, seed=0, translation_range=OUTLIER_RANGE_M)
    t0 = time.perf_counter()
    robust = BatchSmoother("gnc").solve(dirty)
    ours_s = time.perf_counter() - t0
    params = gtsam.GncLMParams()
    params.setKnownInliers([i for i, f in enumerate(dirty.factors) if f.family in ("odometry", "anchor")])
    t0 = time.perf_counter()
    optimizer = gtsam.GncLMOptimizer(_nonlinear(dirty), dirty.initial(), params)
    theirs = optimizer.optimize()
    gtsam_s = time.perf_counter() - t0
    flagged = set(robust.report().solver["outlier_factors"])
    gtsam_flagged = set(np.flatnonzero(np.asarray(optimizer.getWeights()) < 0.5).tolist())
    injected_set = set(injected)
    ours, ref = clean.error(robust.values()), clean.error(theirs)
    return {**row(f"{label} gnc, {round(100 * OUTLIER_FRACTION)} % outliers", ours_s, "s",
                  "gtsam GncLMOptimizer (odometry known inliers)", gtsam_s, lower_is_better=True),
            "injected": len(injected), "flagged_injected": len(flagged & injected_set),
            "true_rejected": len(flagged - injected_set),
            "gtsam_flagged_injected": len(gtsam_flagged & injected_set),
            "gtsam_true_rejected": len(gtsam_flagged - injected_set),
            "clean_error_at_solution": ours, "gtsam_clean_error_at_solution": ref,
            "relative_difference": abs(ours - ref) / max(ref, np.finfo(float).tiny),
            "iterations": robust.report().solver["iterations"]}


def pose_graph_rows(name: str = "sphere2500.txt", gnc_sizes: tuple[int | None, ...] = GNC_SIZES) -> list[dict]:
    clean = g2o.load(os.path.join(DATA, name))
    label = name.split(".")[0]
    nl = _nonlinear(clean)
    t0 = time.perf_counter()
    theirs = gtsam.LevenbergMarquardtOptimizer(nl, clean.initial(), gtsam.LevenbergMarquardtParams()).optimize()
    gtsam_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    est = BatchSmoother().solve(clean)
    ours_s = time.perf_counter() - t0
    ours, ref = est.report().solver["final_error"], nl.error(theirs)
    rows = [{**row(f"{label} batch solve", ours_s, "s", "gtsam LevenbergMarquardtOptimizer (defaults)", gtsam_s,
                   lower_is_better=True),
             "final_error": ours, "gtsam_final_error": ref, "relative_difference": abs(ours - ref) / ref,
             "unobserved": len(est.report().unobserved)}]
    for n in gnc_sizes:
        rows.append(gnc_row(g2o.first_poses(clean, n), label if n is None else f"{label}[:{n}]"))
    return rows


def run(quick: bool = False) -> list[dict]:
    """Every row; ``quick``: 20 and 50 steps and the 5-pose ``pose3example`` graph (a smoke run)."""
    if quick:
        return tracking_rows((20, 50)) + pose_graph_rows("pose3example.txt", (None,))
    return tracking_rows() + pose_graph_rows()
