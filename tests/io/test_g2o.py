"""g2o / TORO loader on the pose graphs shipped in GTSAM's wheel, solved by the library and by GTSAM directly."""

import os
import time

import gtsam
import numpy as np
import pytest

from manipgraph.errors import MeasurementError
from manipgraph.estimators import BatchSmoother
from manipgraph.io import g2o

DATA = os.path.join(os.path.dirname(gtsam.__file__), "Data")


def gtsam_lm(graph):
    """GTSAM's own Levenberg–Marquardt with its default parameters on the same factors and start."""
    nl = gtsam.NonlinearFactorGraph()
    for f in graph.factors:
        nl.add(f.factor)
    start = time.perf_counter()
    result = gtsam.LevenbergMarquardtOptimizer(nl, graph.initial(), gtsam.LevenbergMarquardtParams()).optimize()
    return nl.error(result), time.perf_counter() - start


@pytest.mark.parametrize("name,kind,poses,loops", [("pose2example.txt", "Pose2", 11, 2), ("w100.graph", "Pose2", 100, 201),
                                                   ("pose3example.txt", "Pose3", 5, 2), ("toyExample.g2o", "Pose3", 5, 2)])
def test_planar_and_spatial_files_solve_as_gtsam_does(name, kind, poses, loops):
    """2-D files stay planar (Pose2), and the default smoother's final error is GTSAM's."""
    graph = g2o.load(os.path.join(DATA, name))
    assert set(graph.kinds().values()) == {kind} and len(graph.keys()) == poses
    assert sum(f.family == "loop_closure" for f in graph.factors) == loops
    est = BatchSmoother().solve(graph)
    rep = est.report()
    assert rep.unobserved == ()
    assert rep.solver["final_error"] == pytest.approx(gtsam_lm(graph)[0], rel=1e-9)
    assert rep.solver["final_error"] == pytest.approx(graph.error(est.values()), rel=1e-12)


def test_poses_without_vertices_start_from_composed_odometry():
    """sphere2500 has only edges: each pose starts at its predecessor composed with the odometry."""
    graph = g2o.load(os.path.join(DATA, "sphere2500.txt"))
    assert len(graph.keys()) == 2500 and len(graph) == 4949 + 1
    values = graph.initial()
    odometry = next(f.factor for f in graph.factors if f.keys == (7, 8))
    assert np.allclose(values.atPose3(7).compose(odometry.measured()).matrix(), values.atPose3(8).matrix())
    assert {f.family for f in graph.factors} == {"anchor", "odometry", "loop_closure"}


def test_without_the_anchor_the_gauge_is_named_once():
    graph = g2o.load(os.path.join(DATA, "pose2example.txt"), anchor=False)
    (u,) = BatchSmoother().solve(graph).report().unobserved
    assert u.joint and len(u.labels) == 3


def test_bad_files_are_refused_with_the_path(tmp_path):
    with pytest.raises(MeasurementError, match="no such g2o/TORO file"):
        g2o.load(tmp_path / "missing.g2o")
    text = tmp_path / "notes.txt"
    text.write_text("hello\nworld\n")
    with pytest.raises(MeasurementError, match="notes.txt: no g2o/TORO vertex or edge line"):
        g2o.load(text)
    short = tmp_path / "short.g2o"  # the second edge lacks its information matrix: GTSAM would reuse the first one's
    full = "EDGE3 0 1 1 0 0 0 0 0 " + " ".join(["10 0 0 0 0 0 10 0 0 0 0 10 0 0 0 100 0 0 100 0 100"])
    short.write_text(full + "\nEDGE3 1 2 1 0 0 0 0 0\n")
    with pytest.raises(MeasurementError, match="short.g2o:2: EDGE3 needs 29 fields .*, got 8"):
        g2o.load(short)
    mixed = os.path.join(DATA, "example.graph")  # has bearing-range landmarks
    with pytest.raises(MeasurementError, match="expected only 2-D pose edges"):
        g2o.load(mixed)


@pytest.mark.slow
def test_sphere2500_default_smoother_equals_gtsam():
    """The default BatchSmoother (observability check on) on sphere2500: GTSAM's final error within 1e-6
    relative, nothing flagged, and the reported final error is the graph's own (benchmarks/bench_estimators.py
    times it)."""
    graph = g2o.load(os.path.join(DATA, "sphere2500.txt"))
    est = BatchSmoother().solve(graph)
    ours = est.report().solver["final_error"]
    assert est.report().unobserved == ()
    assert ours == pytest.approx(gtsam_lm(graph)[0], rel=1e-6)
    assert ours == pytest.approx(graph.error(est.values()), rel=1e-12)
