"""``manipgraph view``: serves a recording and prints a URL that answers; a bad path is one line, status 1."""

from __future__ import annotations

import subprocess
import sys
import time
import urllib.request

from manipgraph.io.recording import Recording

MANIPGRAPH = [sys.executable, "-c", "from manipgraph.cli import main; main()"]


def test_view_prints_the_url_of_the_served_viewer(tmp_path):
    path = tmp_path / "trial_0.rrd"
    with Recording(path) as rec:
        rec.step(0)
        rec.scalar("x", 1.0)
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


def test_view_of_a_missing_file_is_one_line_with_status_1(tmp_path):
    proc = subprocess.run([*MANIPGRAPH, "view", str(tmp_path / "nope.rrd")], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 1
    assert proc.stderr.strip().count("\n") == 0 and "nope.rrd" in proc.stderr and "Traceback" not in proc.stderr
