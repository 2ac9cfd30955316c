"""Batch forward kinematics of the Panda: poses/s of one batched call (as Pose3 objects and as raw
4×4 matrices) vs a loop of single ``fk`` calls."""

from __future__ import annotations

import time

import numpy as np

from benchmarks._timing import row
from manipgraph.robots.assets import panda

BATCH_SIZES = (1, 100, 10_000)
LOOP_CALLS = 200  # single calls timed for the baseline rate


def run(quick: bool = False) -> list[dict]:
    sizes, loop_calls = ((1, 100), 20) if quick else (BATCH_SIZES, LOOP_CALLS)
    robot = panda()
    rng = np.random.default_rng(0)
    Q = rng.uniform(0.9 * robot.lower, 0.9 * robot.upper, (max(sizes), robot.n_joints))
    robot.fk_batch(Q[:10])  # warm-up (torch kernels, lazy caches)
    t0 = time.perf_counter()
    for q in Q[:loop_calls]:
        robot.fk(q)
    loop_rate = loop_calls / (time.perf_counter() - t0)
    rows = []
    for label, batched in (("Pose3", robot.fk_batch), ("4x4", robot.fk_matrices)):
        for n in sizes:
            batched(Q[:n])  # warm-up at this batch size: torch's first large allocation is several times slower
            repeats = max(3, 1000 // n)
            t0 = time.perf_counter()
            for _ in range(repeats):
                batched(Q[:n])
            rate = n * repeats / (time.perf_counter() - t0)
            rows.append(row(f"robots.fk batch {n} panda {label}", rate, "poses/s", "loop of single fk() calls",
                            loop_rate, lower_is_better=False))
    return rows
