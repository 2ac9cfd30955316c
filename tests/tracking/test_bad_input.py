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


def test_shuffled_topic_is_refused(can_bag, can_rig, tmp_path):
    bad = rewrite(can_bag, tmp_path / "shuffled", shuffle="/gelsight_0/pose")
    with pytest.raises(MeasurementError, match=r"topic /gelsight_0/pose: stamp .* is older than the previous one"):
        track(bad, can_rig, tmp_path / "out")
    assert not (tmp_path / "out" / "online.tum").exists()


def test_missing_camera_frame_is_refused(can_bag, can_rig, tmp_path):
    bad = rewrite(can_bag, tmp_path / "no_tf", drop=("/tf_static",))
    with pytest.raises(MeasurementError, match=r"no transform from 'world' to frame 'head_camera'"):
        track(bad, can_rig, tmp_path / "out")


def test_ctrl_c_leaves_the_online_steps_done(can_bag, can_rig, tmp_path):
    def interrupt(done, total):
        if done > 8:  # after the second step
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
