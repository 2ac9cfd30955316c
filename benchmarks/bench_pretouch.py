"""Choosing the next ``info`` scan region of the ``pretouch`` scenario (pre-touch Rubik's cube thesis, ch. 5).

The choice predicts every candidate rectangle's scan at the current estimate and scores its
information over the sigma points (:func:`manipgraph.scenarios.pretouch.proposals.next_info_rectangle`:
one ray cast and one SDF query for all candidates).  The baseline, in the same run, is the same
choice one candidate at a time — a ray cast and an SDF query per candidate, as the scenario first
did; the two must pick the same rectangle.
"""

from __future__ import annotations

import time

import numpy as np

from benchmarks._timing import row
from manipgraph.errors import MeasurementError
from manipgraph.scenarios.pretouch import methods, proposals, world
from manipgraph.scenarios.pretouch.config import PretouchConfig
from manipgraph.sim.scans import perimeter_scan

REPEATS = 3


def one_at_a_time(config: PretouchConfig, w: world.ObjectWorld, graph: methods.ScanGraph, candidates):
    """The per-candidate baseline: each candidate's predicted scan and gain computed on its own."""
    W_T_O, cov = graph.object_estimate()
    best, best_gain = candidates[0], -np.inf
    for rect in candidates:
        try:
            scan = perimeter_scan(world.raycaster(w.name), W_T_O, w.image, rect, w.scan_height,
                                  world.tof_sensor(config), None, spacing=world.spacing(config, w, rect))
        except MeasurementError:
            continue
        gain = proposals.information_gain(graph.model, *proposals.scan_rows_points(scan, config.graph.free_samples),
                                          W_T_O, cov, config.info.sigma_points, config.info.sigma_directions)
        if gain > best_gain:
            best, best_gain = rect, gain
    return best, best_gain


def run(quick: bool = False) -> list[dict]:
    config = PretouchConfig(info={"candidates": 4 if quick else 32})
    rng = np.random.default_rng(3)
    w = world.build(config, "controller", rng)
    graph = methods.ScanGraph(config, w)
    graph.object_estimate()
    candidates = proposals.random_proposals(config, w, rng, config.info.candidates)
    fast, slow = [], []
    for _ in range(1 if quick else REPEATS):
        t0 = time.perf_counter()
        chosen, _ = proposals.next_info_rectangle(config, w, graph, candidates)
        fast.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        reference, _ = one_at_a_time(config, w, graph, candidates)
        slow.append(time.perf_counter() - t0)
    if chosen != reference:
        raise AssertionError(f"the batched choice {chosen} differs from the per-candidate one {reference}")
    return [row(f"pretouch.info next region ({config.info.candidates} candidates, controller)", min(fast), "s",
                "one candidate at a time (same choice)", min(slow), lower_is_better=True)]
