"""A Rubik's-cube trial → bag → ``manipgraph track`` gives the in-process ``graph_online`` / ``graph_batch`` estimates.

The recording carries joint states, ToF ranges placed by /tf, base calibrations and the grasp events; any frame,
stamp, unit or ordering slip moves the estimate far beyond 1e-9 (the ToF gate alone would drop other beams).
"""

import json
from pathlib import Path

import numpy as np
import pytest

from manipgraph import se3
from manipgraph.errors import MeasurementError
from manipgraph.io import rig as rig_file
from manipgraph.scenarios.rubiks import export
from manipgraph.scenarios.rubiks.config import RubiksConfig
from manipgraph.tracking.pipeline import track
from tests.rrd import read_rrd

SHORT = RubiksConfig(min_turns=3, max_turns=3)  # a short face sequence: every kind of event, a few seconds
SEED = 3
RIG = Path(__file__).resolve().parents[2] / "examples" / "rigs" / "rubiks.yaml"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """The short trial exported in every format (one closed-loop run each: the same draws, the same run)."""
    root = tmp_path_factory.mktemp("rubiks")
    return {fmt: export.export(SHORT, SEED, root / ("r.bag" if fmt == "ros1" else fmt), fmt=fmt)
            for fmt in ("ros2", "mcap", "ros1")}


def _rig():
    return rig_file.parse(export.rig_data(SHORT))


def test_the_example_rig_is_the_scenario_default():
    assert rig_file.load(RIG).model_dump() == rig_file.parse(export.rig_data(RubiksConfig())).model_dump()


@pytest.mark.parametrize("fmt", ["ros2", "mcap", "ros1"])
def test_tracked_bag_equals_the_scenario_run(fmt, exported, tmp_path):
    ex = exported[fmt]
    result = track(ex.path, _rig(), tmp_path / "out")
    assert ex.solved and len(ex.online) >= 4 and not result.skipped
    assert np.array_equal(result.stamps, ex.stamps)
    assert max(np.abs(se3.local(a, b)).max() for a, b in zip(ex.online, result.online)) < 1e-9
    assert max(np.abs(se3.local(a, b)).max() for a, b in zip(ex.smoothed, result.smoothed)) < 1e-9
    assert len(result.smoothed) == len(ex.smoothed)
    # The truth comes back too, and the estimate has the scenario's quality (mm, not a coincidence).
    # (1e-7: the true pose's rotation comes from a float32 forward-kinematics chain, orthonormal to ~1e-8, and a
    # quaternion keeps only its rotation part)
    assert max(np.abs(se3.local(a, b)).max() for a, b in zip(ex.truth, result.truth)) < 1e-7
    assert result.errors["smoothed"]["ate_m"] < 5e-3 and (tmp_path / "out" / "errors.json").exists()


def test_a_noise_slip_moves_the_estimate_and_a_unit_slip_is_refused(exported, tmp_path):
    """The same bag read with a ToF σ ten times the scenario's is no longer its estimate; σ given in mm as m is
    refused by the reader, naming the topic."""
    data = export.rig_data(SHORT)
    loose = {**data, "ranges": [dict(r, sigma=10 * r["sigma"]) for r in data["ranges"]]}
    result = track(exported["ros2"].path, rig_file.parse(loose), tmp_path / "loose")
    assert max(np.abs(se3.local(a, b)).max() for a, b in zip(exported["ros2"].smoothed, result.smoothed)) > 1e-6
    mm = {**data, "ranges": [dict(r, sigma=0.1) for r in data["ranges"]]}
    with pytest.raises(MeasurementError, match="topic /left_gripper/tof at .*sigma"):
        track(exported["ros2"].path, rig_file.parse(mm), tmp_path / "mm")


def _rewritten(src: Path, dst: Path, edit) -> Path:
    """A copy of ROS 2 bag ``src`` whose grasp events pass through ``edit(stamp_ns, text) -> text | None``."""
    from rosbags.rosbag2 import Reader, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with Reader(src) as reader, Writer(dst, version=9) as writer:
        conns = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=store) for c in reader.connections}
        for c, t, raw in reader.messages():
            if c.topic == export.EVENTS:
                text = edit(t, store.deserialize_cdr(raw, c.msgtype).data)
                if text is None:
                    continue
                raw = store.serialize_cdr(store.types["std_msgs/msg/String"](data=text), c.msgtype)
            writer.write(conns[c.id], t, raw)
    return dst


def test_bad_events_are_named(exported, tmp_path):
    src = exported["ros2"].path
    unknown = _rewritten(src, tmp_path / "a", lambda t, s: s.replace("right", "middle"))
    with pytest.raises(MeasurementError, match="unknown arm 'middle'"):
        track(unknown, _rig(), tmp_path / "a_out")
    garbled = _rewritten(src, tmp_path / "b", lambda t, s: "regrasp now" if s == "turn" else s)
    with pytest.raises(MeasurementError, match="event 'regrasp now' is not one of"):
        track(garbled, _rig(), tmp_path / "b_out")
    # Without its first scan event, that sweep's readings lie outside a scan: each is skipped and reported.
    first = min(t for t, s in _events(src) if s.startswith("scan"))
    unscanned = _rewritten(src, tmp_path / "c", lambda t, s: None if t == first else s)
    result = track(unscanned, _rig(), tmp_path / "c_out")
    assert len(result.online) == len(exported["ros2"].online) - 1
    assert len(result.skipped) == SHORT.scan.readings and all("outside a scan" in s for s in result.skipped)


def _events(src: Path) -> list[tuple[int, str]]:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with Reader(src) as reader:
        conns = [c for c in reader.connections if c.topic == export.EVENTS]
        return [(t, store.deserialize_cdr(raw, c.msgtype).data) for c, t, raw in reader.messages(connections=conns)]


@pytest.mark.slow
def test_export_and_track_from_the_command_line(tmp_path):
    import subprocess
    import sys

    cli = [sys.executable, "-c", "from manipgraph.cli import main; main()"]
    bag, out = tmp_path / "rubiks", tmp_path / "track"
    proc = subprocess.run([*cli, "export", "rubiks", "--seed", "3", "--format", "mcap", "--out", str(bag),
                           "--set", "min_turns=2", "--set", "max_turns=2"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and "scans" in proc.stdout, proc.stderr
    proc = subprocess.run([*cli, "track", str(bag), "--rig", str(RIG), "--out", str(out)], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    from manipgraph.io import tum

    stamps, poses = tum.read_trajectory(out / "smoothed.tum")
    assert len(stamps) >= 3 and np.allclose(np.diff(stamps), np.round(np.diff(stamps)))  # one scan a second


def test_a_recorded_grasp_bag_logs_the_trackers_chi2_and_the_smoothed_cube(exported, tmp_path):
    ex = exported["mcap"]
    result = track(ex.path, _rig(), tmp_path / "out", record=True)
    data = read_rrd(tmp_path / "out" / "track.rrd")
    n = len(result.stamps)
    assert data["/world/online/object"]["step"] == data["/world/smoothed/object"]["step"] == list(range(n))
    np.testing.assert_allclose(data["/world/smoothed/object"]["Transform3D:translation"][-1][0],
                               result.smoothed[-1].translation(), atol=1e-6)  # poses are float32
    final = json.loads((tmp_path / "out" / "report.json").read_text())
    for family in ("kinematic", "proximity_range"):
        assert data[f"/plots/chi2/online/{family}"]["step"] == list(range(n))
        assert data[f"/plots/chi2/online/{family}"]["Scalars:scalars"][-1][0] == \
            final["online"]["residuals"][family]["chi2"]
        assert data[f"/plots/chi2/smoothed/{family}"]["Scalars:scalars"] == \
            [[final["smoothed"]["residuals"][family]["chi2"]]]
