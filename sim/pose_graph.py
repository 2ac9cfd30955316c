"""Outlier loop closures for public pose graphs: the robust-estimation benchmark of GNC (Yang et al.,
"Graduated Non-Convexity for Robust Spatial Perception", RA-L 2020, §VI: random loop closures added to
sphere2500 and the other standard datasets)."""

from __future__ import annotations

import gtsam
import numpy as np

from manipgraph.errors import ConfigError
from manipgraph.factor import Factor
from manipgraph.graph import Graph

OUTLIER_FAMILY = "loop_closure"  # injected outliers look like any other loop closure to the estimator


def with_random_loop_closures(graph: Graph, fraction: float, seed: int, *,
                              translation_range: float | None = None) -> tuple[Graph, list[int]]:
    """A copy of ``graph`` with ``round(fraction × loop closures)`` random loop closures between random pairs of
    non-consecutive poses: uniformly random rotation, translation the difference of two points uniform in the
    trajectory's bounding box (or, with ``translation_range`` in m, uniform in ±range per axis), the noise model
    of a random existing loop closure.  Returns the graph and the injected factors' indices."""
    if translation_range is not None and not (np.isfinite(translation_range) and translation_range > 0):
        raise ConfigError(f"translation_range must be a positive number of metres or None, got {translation_range}")
    rng = np.random.default_rng(seed)
    keys = sorted(graph.keys())
    values = graph.initial()
    kinds = graph.kinds()
    spatial = kinds[keys[0]] == "Pose3"
    at = values.atPose3 if spatial else values.atPose2
    loops = [f for f in graph.factors if f.family == OUTLIER_FAMILY]
    n = int(round(fraction * len(loops)))
    t = np.array([at(k).translation() for k in keys])
    lo, hi = t.min(axis=0), t.max(axis=0)

    def offset() -> np.ndarray:
        if translation_range is None:
            return rng.uniform(lo, hi) - rng.uniform(lo, hi)
        return rng.uniform(-translation_range, translation_range, lo.shape)

    out = Graph()
    for k in keys:
        out.insert(k, at(k))
    for f in graph.factors:
        out.add(f)
    injected = []
    while len(injected) < n:
        a, b = (int(x) for x in rng.choice(len(keys), size=2, replace=False))
        if abs(a - b) <= 1:
            continue
        noise = loops[int(rng.integers(len(loops)))].factor.noiseModel() if loops else \
            gtsam.noiseModel.Isotropic.Sigma(6 if spatial else 3, 0.1)
        if spatial:
            R = gtsam.Rot3.Expmap(rng.normal(size=3) * np.pi / np.sqrt(3))
            wrong = gtsam.Pose3(R, offset())
            factor = gtsam.BetweenFactorPose3(keys[a], keys[b], wrong, noise)
        else:
            d = offset()
            wrong = gtsam.Pose2(d[0], d[1], rng.uniform(-np.pi, np.pi))
            factor = gtsam.BetweenFactorPose2(keys[a], keys[b], wrong, noise)
        injected.append(out.add(Factor(OUTLIER_FAMILY, factor)))
    return out, injected
