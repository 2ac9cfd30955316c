"""The rerun recording writer: what it writes is what rerun's own reader gives back; bad input is refused."""

from __future__ import annotations

import inspect

import gtsam
import numpy as np
import pytest

from manipgraph import se3
from manipgraph.errors import ConfigError, MeasurementError
from manipgraph.io import recording
from manipgraph.io.recording import BEAM_COLORS, NullRecording, Recording, position_ellipsoid, serve
from manipgraph.objects.primitives import Box
from manipgraph.records import ProximityBeams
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
    with pytest.raises(ConfigError, match="not an .rrd"):
        serve(tmp_path / "missing.rrd")


def test_the_viewer_binary_ships_with_the_sdk():
    assert recording.viewer_binary().is_file()
