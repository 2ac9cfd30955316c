"""A damaged recording stops ``track`` with the named error before anything is estimated; Ctrl-C leaves
consistent files; the CLI prints a rig typo as one line (exit status 1)."""

import json
import sys

import pytest

from manipgraph.errors import MeasurementError
from manipgraph.io import tum
from manipgraph.tracking.pipeline import track

from .bags import rewrite
from .conftest import CAN_RIG


def test_shuffled_topic_is_refused_beyond_the_reorder_window(can_bag, can_rig, tmp_path):
    bad = rewrite(can_bag, tmp_path / "shuffled", shuffle="/gelsight_0/pose")
    strict = can_rig.model_copy(update={"reorder_window": 0.0})
    with pytest.raises(MeasurementError, match=r"topic /gelsight_0/pose: stamp .* is older than the previous one"
                                               r".*reorder_window"):
        track(bad, strict, tmp_path / "out")
    assert not (tmp_path / "out" / "online.tum").exists()


def test_shuffled_topic_within_the_reorder_window_tracks_as_the_ordered_one(can_bag, can_rig, can_tracked, tmp_path):
    """The four steps span 0.3 s, inside the default 0.5 s window: the reader puts the pad poses back in order."""
    shuffled = track(rewrite(can_bag, tmp_path / "shuffled", shuffle="/gelsight_0/pose"), can_rig, tmp_path / "out")
    assert shuffled.stamps == can_tracked.stamps and not shuffled.skipped
    for a, b in zip(shuffled.smoothed, can_tracked.smoothed):
        assert a.equals(b, 1e-12)


def test_missing_camera_frame_is_refused(can_bag, can_rig, tmp_path):
    bad = rewrite(can_bag, tmp_path / "no_tf", drop=("/tf_static",))
    with pytest.raises(MeasurementError, match=r"no transform from 'world' to frame 'head_camera'"):
        track(bad, can_rig, tmp_path / "out")


def test_ctrl_c_leaves_the_online_steps_done(can_bag, can_rig, tmp_path):
    calls = []

    def interrupt(done, total):  # called after every step
        calls.append(done)
        if len(calls) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        track(can_bag, can_rig, tmp_path, progress=interrupt)
    stamps, _ = tum.read_trajectory(tmp_path / "online.tum")
    assert len(stamps) == 2 and json.loads((tmp_path / "report.json").read_text())["interrupted"]
    assert not (tmp_path / "smoothed.tum").exists() and not list(tmp_path.glob("*.partial"))


def test_cli_rig_typo_is_one_line(can_bag, tmp_path, capsys, monkeypatch):
    from manipgraph.cli import main

    typo = tmp_path / "rig.yaml"
    typo.write_text(CAN_RIG.read_text().replace("patch_sigma:", "patch_sigam:"))
    monkeypatch.setattr(sys, "argv", ["manipgraph", "track", str(can_bag), "--rig", str(typo), "--out",
                                      str(tmp_path / "o")])
    with pytest.raises(SystemExit) as exit_:
        main()
    err = capsys.readouterr().err
    assert exit_.value.code == 1 and err.strip().count("\n") == 0
    assert "tactile.0.patch_sigam" in err and "Traceback" not in err
