"""``manipgraph view``: serves a recording and prints a URL that answers; a bad path is one line, status 1."""

from __future__ import annotations

import subprocess
import sys
import time
import urllib.request

import pytest

from manipgraph.cli import main
from manipgraph.io.recording import Recording, serve, verify

MANIPGRAPH = [sys.executable, "-c", "from manipgraph.cli import main; main()"]


def test_view_prints_the_url_of_the_served_viewer(tmp_path):
    path = tmp_path / "copy.RRD"  # the suffix in any case
    path.write_bytes(_recording(tmp_path / "trial_0.rrd").read_bytes())
    proc = subprocess.Popen([*MANIPGRAPH, "view", str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("viewer: http://127.0.0.1:"), line + proc.stderr.read() if proc.poll() else line
        url = line.split()[1]
        with urllib.request.urlopen(url, timeout=30) as page:
            assert page.status == 200 and b"rerun" in page.read().lower()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    # the viewer went with the command (no orphaned server)
    for _ in range(100):
        try:
            urllib.request.urlopen(url, timeout=1)
        except OSError:
            break
        time.sleep(0.1)
    else:
        raise AssertionError(f"{url} still answers after `manipgraph view` was stopped")


def _recording(path):
    with Recording(path) as rec:
        rec.step(0)
        rec.scalar("x", 1.0)
    return path


def _text(path):
    path.write_text("not a recording\n")
    return path


def _empty(path):
    path.write_bytes(b"")
    return path


def _truncated(path):
    whole = _recording(path.with_name("whole.rrd")).read_bytes()
    path.write_bytes(whole[: len(whole) // 2])
    return path


def _folder(path):
    path.mkdir()
    return path


# (file name, how it is made, what the one line must say)
BAD_FILES = [
    ("nope.rrd", lambda p: p, "no such file"),
    ("runs", _folder, "is a folder"),
    ("trial_0.txt", _text, "not an .rrd file"),
    ("renamed.rrd", _text, "not a rerun recording"),
    ("empty.rrd", _empty, "empty file"),
    ("cut.rrd", _truncated, "truncated or corrupt"),
]


@pytest.mark.parametrize(("name", "make", "says"), BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_a_bad_path_is_one_line_saying_what_is_wrong_with_status_1(tmp_path, monkeypatch, capsys, name, make, says):
    """The console entry point in this process (its exit and its output are what the command gives)."""
    path = make(tmp_path / name)
    monkeypatch.setattr(sys, "argv", ["manipgraph", "view", str(path)])
    with pytest.raises(SystemExit) as exit_:
        main()
    out, err = capsys.readouterr()
    assert exit_.value.code == 1, out + err
    assert out == "" and err.strip().count("\n") == 0, err
    assert err.startswith(f"error: {path}: {says}"), err


def test_verify_passes_a_complete_recording(tmp_path):
    path = _recording(tmp_path / "trial_0.rrd")
    assert verify(path) == path


def test_the_served_page_runs_the_offline_guard_first_and_links_no_other_host(tmp_path):
    with serve(_recording(tmp_path / "t.rrd")) as viewer:
        with urllib.request.urlopen(viewer.url, timeout=30) as page:
            html = page.read().decode()
    assert "https://" not in html.split("<script", 1)[0]  # no stylesheet or preconnect to another host
    guard, viewer_script = html.index("manipgraph view is offline"), html.index("re_viewer.js")
    assert guard < viewer_script
    assert "fonts.googleapis.com" not in html
