"""The rerun recording writer: what it writes is what rerun's own reader gives back; bad input is refused."""

from __future__ import annotations

import inspect

import gtsam
import numpy as np
import pytest
import rerun.blueprint as rrb
import trimesh
from gtsam.symbol_shorthand import C, G, X

from manipgraph import se3
from manipgraph.errors import ConfigError, MeasurementError
from manipgraph.estimators import IncrementalTracker, Step
from manipgraph.factors import VISION_POSE, tactile_contact, vision_pose
from manipgraph.io import recording
from manipgraph.io.recording import BEAM_COLORS, NullRecording, Recording, position_ellipsoid, serve
from manipgraph.objects.primitives import Box
from manipgraph.records import ContactPoints, PoseDetection, ProximityBeams
from manipgraph.sim.workload import SIGMA_VISION, W_T_C_TRUE, tracking_problem
from tests.rrd import read_rrd


def test_null_recording_has_every_method_of_recording_with_the_same_signature():
    public = {n for n, f in inspect.getmembers(Recording, inspect.isfunction) if not n.startswith("_")}
    assert public - {"flush"} <= {n for n in dir(NullRecording) if not n.startswith("_")}
    for name in public - {"flush"}:
        assert inspect.signature(getattr(NullRecording, name)) == inspect.signature(getattr(Recording, name)), name


def test_position_ellipsoid_is_three_sigma_along_the_principal_axes(rng):
    R = se3.rotation(se3.random_pose(rng))
    sig = np.array([1e-3, 4e-3, 2e-3])
    cov = np.eye(6) * 1e-4
    cov[3:, 3:] = R @ np.diag(sig ** 2) @ R.T
    half, q = position_ellipsoid(cov)
    np.testing.assert_allclose(np.sort(half), 3.0 * np.sort(sig), rtol=1e-9)
    x, y, z, w = q
    V = np.asarray(gtsam.Rot3.Quaternion(w, x, y, z).matrix())
    np.testing.assert_allclose(V @ np.diag(half ** 2) @ V.T, 9.0 * cov[3:, 3:], atol=1e-12)


def test_recording_round_trip_through_rerun_reader(tmp_path, rng):
    box = Box(0.05)
    poses = [se3.random_pose(rng, 0.5, 0.2) for _ in range(6)]
    cov = np.diag([1e-4, 1e-4, 1e-4, 4e-6, 1e-6, 9e-6])
    beams = ProximityBeams(origin_S=np.zeros((3, 3)), direction_S=np.eye(3), range=np.array([0.05, 0.1, 0.2]),
                           sigma=1e-3, max_range=0.2, returned=np.array([True, True, False]))
    with Recording(tmp_path / "r.rrd", plots=["error"]) as rec:
        for k, T in enumerate(poses, start=1):
            rec.step(k, t=0.1 * k)
            rec.object_pose("est/box", box, T, covariance=cov)
            rec.frame("gripper", T)
            rec.proximity("tof", T, beams, used=[True, False, True])
            rec.points("contacts", rng.normal(size=(k, 3)) * 0.01)
            rec.scalar("error/position", 0.01 * k)
            rec.event(f"step {k}")
    data = read_rrd(tmp_path / "r.rrd")
    assert {"/world/est/box", "/world/est/box/mesh", "/world/est/box/sigma3", "/world/gripper", "/world/tof",
            "/world/contacts", "/plots/error/position", "/events"} <= set(data)
    est = data["/world/est/box"]
    assert est["step"] == list(range(1, 7))
    assert est["stamp"][0] is not None
    k = 4
    np.testing.assert_array_equal(np.asarray(est["Transform3D:translation"][k - 1][0], dtype=np.float32),
                                  se3.translation(poses[k - 1]).astype(np.float32))
    np.testing.assert_allclose(np.asarray(est["Transform3D:mat3x3"][k - 1][0]).reshape(3, 3, order="F"),
                               se3.rotation(poses[k - 1]), atol=1e-6)
    assert len(data["/world/est/box/mesh"]["static:Mesh3D:vertex_positions"][0]) == len(box.mesh.vertices)
    assert data["/plots/error/position"]["Scalars:scalars"][k - 1] == [0.01 * k]
    assert [len(p) for p in data["/world/contacts"]["Points3D:positions"]] == list(range(1, 7))
    # beam kinds: returned & used → hit, returned & left out → rejected, no return & used → free (to max_range)
    strips = data["/world/tof"]["LineStrips3D:strips"][k - 1]
    assert len(strips) == 3
    end_S = np.array([0.0, 0.0, 0.2])  # the third beam (no return) ends at max_range along z
    np.testing.assert_allclose(strips[2][1], se3.transform_points(poses[k - 1], end_S[None])[0], atol=1e-6)
    packed = [int.from_bytes(bytes(BEAM_COLORS[n]), "big") for n in ("hit", "rejected", "free")]
    assert data["/world/tof"]["LineStrips3D:colors"][k - 1] == packed
    assert data["/events"]["TextLog:text"][k - 1] == [f"step {k}"]


def test_flush_in_the_middle_keeps_every_row(tmp_path, monkeypatch):
    monkeypatch.setattr(Recording, "FLUSH_ROWS", 3)
    with Recording(tmp_path / "r.rrd") as rec:
        for k in range(10):
            rec.step(k)
            rec.scalar("x", k)
    rows = read_rrd(tmp_path / "r.rrd")["/plots/x"]
    assert sorted(rows["step"]) == list(range(10))
    assert sorted(v[0] for v in rows["Scalars:scalars"]) == [float(k) for k in range(10)]


def _tracked(path, corrupt_step=None):
    """iSAM2 over a 6-step tracking problem with each step's report recorded, then a step whose new pose a lone
    flat patch leaves unobserved (iSAM2 raises, the tracker rebuilds).  With ``corrupt_step`` that step's
    camera detection reads the object 5 cm off (6σ of the vision factor).  Returns the in-process reports."""
    pb = tracking_problem(6, 2, contacts_per_finger=3, tof_beams=0)
    tracker, reports = IncrementalTracker(), []
    W_T_G = pb.truth.atPose3(G(3))
    p_S = np.array([[0.01, 0.01, 0.0], [-0.01, 0.012, 0.0], [0.0, -0.015, 0.0]])
    lone = Step([tactile_contact(G(3), X(50), ContactPoints(p_S, 5e-4), pb.model, mount=gtsam.Pose3())],
                {X(50): W_T_G.compose(gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, -pb.model.extent[2] / 2])))})
    with Recording(path) as rec:
        for t, step in enumerate([*pb.steps, lone]):
            if t == corrupt_step:
                C_T_O = W_T_C_TRUE.between(pb.truth.atPose3(X(t))).compose(gtsam.Pose3(gtsam.Rot3(), [0.05, 0, 0]))
                bad = vision_pose(C(0), X(t), PoseDetection(C_T_O, np.diag(SIGMA_VISION ** 2)))
                step = Step([bad if f.family == VISION_POSE else f for f in step.factors], step.values, step.stamp)
            rec.step(t)
            reports.append(tracker.update(step).report())
            rec.report("isam2", reports[-1])
    return reports


def test_a_report_becomes_chi2_and_dof_per_family_and_solver_events(tmp_path):
    reports = _tracked(tmp_path / "clean.rrd")
    data = read_rrd(tmp_path / "clean.rrd")
    for family in ("calibration", "kinematic", "regrasp", "tactile_contact", "vision_pose"):
        rows = data[f"/plots/chi2/isam2/{family}"]
        steps = [t for t, r in enumerate(reports) if family in r.residuals]
        assert rows["step"] == steps
        assert [v[0] for v in rows["Scalars:scalars"]] == [reports[t].residuals[family].chi2 for t in steps]
        assert [v[0] for v in data[f"/plots/dof/isam2/{family}"]["Scalars:scalars"]] == \
            [reports[t].residuals[family].dof for t in steps]
        per_dof = data[f"/plots/{recording.CHI2_PER_DOF}/{family}/isam2"]  # what the χ²/dof views plot
        assert [v[0] for v in per_dof["Scalars:scalars"]] == \
            pytest.approx([reports[t].residuals[family].chi2 / reports[t].residuals[family].dof for t in steps])
    assert reports[-1].solver["rebuilds"] == 1
    events = dict(zip((e[0] for e in data["/events"]["TextLog:text"]), data["/events"]["step"]))
    assert events["isam2: iSAM2 rebuilt from the kept factors after a failed update (1 so far)"] == 6
    assert "/plots/chi2/isam2/weak_prior" in data  # the prior the rebuild gave the unobserved directions
    relinearised = [text for text in events if text.startswith("isam2: iSAM2 relinearised")]
    assert len(relinearised) >= 1


def test_a_corrupted_measurement_raises_its_familys_logged_chi2(tmp_path):
    _tracked(tmp_path / "clean.rrd")
    _tracked(tmp_path / "bad.rrd", corrupt_step=3)
    clean, bad = read_rrd(tmp_path / "clean.rrd"), read_rrd(tmp_path / "bad.rrd")

    def at(data, family, step):
        rows = data[f"/plots/chi2/isam2/{family}"]
        return rows["Scalars:scalars"][rows["step"].index(step)][0]

    # at the end of the sequence (step 5: iSAM2 takes one Gauss–Newton step per update, so at step 3 itself the
    # contacts, linearised where the step began, still disagree with the pulled estimate too)
    rise = {f: at(bad, f, 5) - at(clean, f, 5) for f in ("kinematic", "regrasp", "tactile_contact", "vision_pose")}
    assert rise["vision_pose"] > 15.0  # (5 cm / 8 mm)² ≈ 39, less what the estimate gives way to it
    assert rise["vision_pose"] > 5 * max(abs(v) for f, v in rise.items() if f != "vision_pose")
    assert at(bad, "vision_pose", 3) > at(clean, "vision_pose", 3) + 10.0


@pytest.mark.parametrize(("call", "error", "match"), [
    (lambda r: r.points("p", np.full((2, 3), np.nan)), MeasurementError, "NaN"),
    (lambda r: r.points("p", np.zeros(3)), MeasurementError, r"\(N, 3\)"),
    (lambda r: r.points("/p", np.zeros((1, 3))), ConfigError, "name"),
    (lambda r: r.beams("b", np.zeros((2, 3)), np.ones((2, 3)), ["hit", "bounce"]), ConfigError, "bounce"),
    (lambda r: r.beams("b", np.zeros((2, 3)), np.ones((2, 3)), ["hit"]), MeasurementError, "one of each"),
    (lambda r: r.camera("c", se3.pose(), np.eye(2), (4, 5)), MeasurementError, "K"),
    (lambda r: r.camera("c", se3.pose(), np.eye(3), (4, 5), depth=np.zeros((5, 4))), MeasurementError, "depth"),
    (lambda r: r.object_pose("o", Box(0.05), se3.pose(), covariance=np.zeros((6, 6))), MeasurementError, "definite"),
])
def test_bad_input_is_refused_with_the_field_named(tmp_path, call, error, match):
    with Recording(tmp_path / "r.rrd") as rec, pytest.raises(error, match=match):
        call(rec)


def test_paths_that_are_not_recordings_are_refused(tmp_path):
    with pytest.raises(ConfigError, match=".rrd"):
        Recording(tmp_path / "r.txt")
    with pytest.raises(ConfigError, match="missing.rrd: no such file"):
        serve(tmp_path / "missing.rrd")


def test_creases_of_a_box_are_its_twelve_edges_and_of_a_cylinder_its_rims():
    box = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    edges = recording.creases(box)
    lengths = np.sort(np.linalg.norm(box.vertices[edges[:, 0]] - box.vertices[edges[:, 1]], axis=1))
    np.testing.assert_allclose(lengths, np.repeat([0.1, 0.2, 0.3], 4), atol=1e-12)  # no face diagonal
    can = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=48)
    ends = can.vertices[recording.creases(can)]
    np.testing.assert_allclose(np.abs(ends[..., 2]), 0.05, atol=1e-12)  # both rims, no side seam
    assert len(ends) == 2 * 48


def _views(container) -> list:
    """Every time-series view under a blueprint container, depth first."""
    if isinstance(container, rrb.View):
        return [container]
    return [v for c in container.contents for v in _views(c)]


def test_plot_views_put_few_comparable_series_on_an_axis():
    methods = [f"m{i}" for i in range(3)]
    objects = [f"obj{i}" for i in range(4)]
    series = ([f"position_error/{m}" for m in methods]
              + [f"error/{o}/{p}/{e}" for o in objects for p in ("a", "b", "c") for e in ("icp", "graph", "fused")]
              + [f"{recording.CHI2_PER_DOF}/{f}/{m}" for f in ("vision", "tactile") for m in methods]
              + [f"chi2/{m}/vision" for m in methods] + [f"dof/{m}/vision" for m in methods])
    views = recording.plot_views(rrb, series, ["position_error", "error", "chi2", "dof", "nees"])
    names = [v.name for v in views]
    assert names == ["position_error", "error", "χ²/dof"]  # no view of its own for raw χ², dof, an empty group
    assert isinstance(views[0], rrb.TimeSeriesView)  # three series: one axis
    error = _views(views[1])
    assert len(error) == len(objects) * 3  # 36 series: a tab per object, in it a tab per proposal
    chi2 = _views(views[2])
    assert [v.name for v in chi2] == ["vision", "tactile"]  # a sensor at a time, though only 6 series
    # two proposals of one object are 6 series, but the legend would call two of them "icp": split
    two = recording.plot_views(rrb, [f"error/o/{p}/{e}" for p in ("a", "b") for e in ("icp", "graph", "fused")],
                               ["error"])
    assert [v.name for v in _views(two[0])] == ["a", "b"]


def test_the_viewer_binary_ships_with_the_sdk():
    assert recording.viewer_binary().is_file()
