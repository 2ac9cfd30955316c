"""Timing and row helpers shared by the ``bench_*`` modules (not a benchmark itself: the harness in
``benchmarks/__main__.py`` discovers ``bench_*.py`` only)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np


def block_times(fn: Callable[[], Any], repeats: int, inner: int = 1) -> np.ndarray:
    """Wall time of one call of ``fn``, in seconds, in each of ``repeats`` blocks of ``inner`` calls (after one
    warm-up call).  Their minimum is what the code costs with the least interference from other processes."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        times.append((time.perf_counter() - t0) / inner)
    return np.array(times)


def median_time(fn: Callable[[], Any], repeats: int, inner: int = 1) -> float:
    """Median of :func:`block_times`: the wall time of one call of ``fn``, in seconds."""
    return float(np.median(block_times(fn, repeats, inner)))


def step_latencies(estimator, steps: Iterable) -> np.ndarray:
    """Wall time in seconds of each ``estimator.update(step)``, in order."""
    out = []
    for step in steps:
        t0 = time.perf_counter()
        estimator.update(step)
        out.append(time.perf_counter() - t0)
    return np.array(out)


def row(name: str, value: float, unit: str, baseline: str, baseline_value: float, *,
        lower_is_better: bool) -> dict:
    """One row of the benchmark table; ``ratio`` > 1 means better than the baseline: baseline / value for
    a time (``lower_is_better=True``), value / baseline for a rate."""
    ratio = baseline_value / value if lower_is_better else value / baseline_value
    return {"name": name, "value": value, "unit": unit, "baseline": baseline, "baseline_value": baseline_value,
            "ratio": ratio}
