"""g2o and TORO pose-graph files as a :class:`manipgraph.Graph`.

The public SLAM benchmarks (sphere2500, the Intel and MIT Manhattan worlds, city10000 …; several ship
inside GTSAM's wheel under ``gtsam/Data``) come as g2o (``VERTEX_SE2`` / ``EDGE_SE2``,
``VERTEX_SE3:QUAT`` / ``EDGE_SE3:QUAT``) or TORO (``VERTEX2`` / ``EDGE2``, ``VERTEX3`` / ``EDGE3``)
text files.  Parsing is GTSAM's own (``gtsam.readG2o``, which reads both dialects, with the information
matrices as Gaussian noise models); this module adds what a user needs on top:

* the dimension is read from the file's tags (2-D files give ``Pose2`` values and factors, never lifted to
  ``Pose3``);
* poses without a ``VERTEX`` line (sphere2500 has none) are initialised by composing the edges outward from
  the first pose (breadth first, in file order) — the odometry start of the benchmarks;
* edges between consecutive poses get the family ``"odometry"``, all others ``"loop_closure"``, so a report
  shows their χ² apart and ``BatchSmoother("gnc", known_inliers=("odometry",))`` trusts the chain;
* ``anchor=True`` adds the customary prior on the first pose (family ``"anchor"``, σ 1e-3 rad / 1e-2 m in
  the variance ratios of GTSAM's Pose3SLAMExample_g2o), which fixes the gauge.
"""

from __future__ import annotations

import os
from collections import deque
from pathlib import Path

import gtsam
import numpy as np

from manipgraph.errors import MeasurementError
from manipgraph.factor import Factor
from manipgraph.graph import Graph

_TAGS_3D = ("VERTEX_SE3", "EDGE_SE3", "VERTEX3", "EDGE3")
_TAGS_2D = ("VERTEX_SE2", "EDGE_SE2", "VERTEX2", "EDGE2")
ANCHOR_SIGMAS = {2: np.array([1e-2, 1e-2, 1e-3]), 3: np.r_[np.full(3, 1e-3), np.full(3, 1e-2)]}  # tangent order


# Fields of an edge line after its tag: two keys, the measurement, the upper triangle of the information matrix.
_EDGE_FIELDS = {"EDGE_SE3:QUAT": 2 + 7 + 21, "EDGE3": 2 + 6 + 21, "EDGE_SE2": 2 + 3 + 6, "EDGE2": 2 + 3 + 6}


def _tags(path: Path) -> dict[str, int]:
    """How many lines start with each tag; an edge line with too few fields is refused (GTSAM's reader would
    take the missing numbers from the next line or reuse the last information matrix)."""
    counts: dict[str, int] = {}
    with open(path) as fh:
        for number, line in enumerate(fh, 1):
            fields = line.split()
            if not fields:
                continue
            tag = fields[0]
            counts[tag] = counts.get(tag, 0) + 1
            need = _EDGE_FIELDS.get(tag)
            if need is not None and len(fields) - 1 < need:
                raise MeasurementError(f"{path}:{number}: {tag} needs {need} fields (two keys, the measurement and "
                                       f"the upper triangle of the information matrix), got {len(fields) - 1}")
    return counts


def dimension(tags: dict[str, int], path: Path) -> int:
    """2 or 3, from the file's vertex and edge tags."""
    if any(t.startswith(_TAGS_3D) for t in tags):
        return 3
    if any(t.startswith(_TAGS_2D) for t in tags):
        return 2
    raise MeasurementError(f"{path}: no g2o/TORO vertex or edge line (VERTEX_SE2/SE3, EDGE_SE2/SE3, VERTEX2/3, "
                           "EDGE2/3); is this a pose-graph file?")


def load(path: str | os.PathLike, *, anchor: bool = True) -> Graph:
    """The pose graph of a g2o / TORO file (module docstring), ready for an estimator."""
    path = Path(path)
    if not path.is_file():
        raise MeasurementError(f"{path}: no such g2o/TORO file")
    tags = _tags(path)
    dim = dimension(tags, path)
    # TORO 2-D edges hold the information in TORO's order (xx, xy, yy, θθ, xθ, yθ) or, in some files, g2o's
    toro = gtsam.NoiseFormat.NoiseFormatTORO
    readers = [lambda: gtsam.load2D(str(path), noiseFormat=toro)] if "EDGE2" in tags else []
    readers.append(lambda: gtsam.readG2o(str(path), dim == 3))
    for i, read in enumerate(readers):
        try:
            factors, values = read()
            break
        except (RuntimeError, ValueError) as exc:
            if i == len(readers) - 1:
                raise MeasurementError(f"{path}: GTSAM could not parse it as a {dim}-D g2o/TORO file: {exc}") from None
    between = gtsam.BetweenFactorPose3 if dim == 3 else gtsam.BetweenFactorPose2
    edges = [factors.at(i) for i in range(factors.size())]
    if not edges or not all(isinstance(e, between) for e in edges):
        raise MeasurementError(f"{path}: expected only {dim}-D pose edges, got "
                               f"{sorted({type(e).__name__ for e in edges}) or 'none'}")
    lines = sum(n for t, n in tags.items() if t.startswith("EDGE"))
    if len(edges) != lines:  # GTSAM skips lines it cannot read
        raise MeasurementError(f"{path}: GTSAM read {len(edges)} of its {lines} edge lines")
    at = values.atPose3 if dim == 3 else values.atPose2
    initial = {k: at(k) for k in values.keys()}
    _compose_missing(edges, initial, path)
    graph = Graph()
    for key in sorted(initial):
        graph.insert(key, initial[key])
    first = min(initial)
    if anchor:
        prior = gtsam.PriorFactorPose3 if dim == 3 else gtsam.PriorFactorPose2
        graph.add(Factor("anchor", prior(first, initial[first], gtsam.noiseModel.Diagonal.Sigmas(ANCHOR_SIGMAS[dim]))))
    for e in edges:
        a, b = e.keys()
        graph.add(Factor("odometry" if abs(int(b) - int(a)) == 1 else "loop_closure", e))
    return graph


def first_poses(graph: Graph, n: int | None) -> Graph:
    """The sub-graph of the poses with keys below ``n`` and the factors among them (all of it for None): a
    prefix of a public pose graph such as sphere2500, for studies at several sizes."""
    if n is None:
        return graph
    values, out = graph.initial(), Graph()
    for k in graph.keys():
        if k < n:
            out.insert(k, values.atPose3(k))
    for f in graph.factors:
        if all(k < n for k in f.keys):
            out.add(f)
    return out


def _compose_missing(edges, initial: dict, path: Path) -> None:
    """Initial values of the poses without a VERTEX line, composed along the edges from the known ones (the
    first pose is the origin when no vertex is given)."""
    keys = {int(k) for e in edges for k in e.keys()}
    if len(initial) == len(keys):
        return
    identity = type(edges[0].measured())()
    if not initial:
        initial[min(keys)] = identity
    adjacent: dict[int, list] = {}
    for e in edges:
        a, b = e.keys()
        adjacent.setdefault(a, []).append((b, e.measured()))
        adjacent.setdefault(b, []).append((a, e.measured().inverse()))
    queue = deque(sorted(initial))
    while queue:
        a = queue.popleft()
        for b, a_T_b in adjacent.get(a, ()):
            if b not in initial:
                initial[b] = initial[a].compose(a_T_b)
                queue.append(b)
    missing = sorted(keys - set(initial))
    if missing:
        raise MeasurementError(f"{path}: poses {missing[:5]} have no VERTEX line and no edge path to one that has")
