"""``manipgraph run``: known errors are one line on stderr with exit status 1."""

import subprocess
import sys
from pathlib import Path

MANIPGRAPH = [sys.executable, "-c", "from manipgraph.cli import main; main()"]


def _run(*args, cwd):
    return subprocess.run([*MANIPGRAPH, *args], capture_output=True, text=True, cwd=cwd, timeout=120)


def test_unknown_set_key_is_one_line_naming_it(tmp_path):
    proc = _run("run", "rubiks", "--trials", "1", "--out", str(tmp_path / "o"), "--set", "errors.bogus=1", cwd=tmp_path)
    assert proc.returncode == 1
    assert proc.stderr.strip().count("\n") == 0 and "errors.bogus" in proc.stderr and "Traceback" not in proc.stderr


def test_run_prints_the_table_and_writes_the_report(tmp_path):
    out = tmp_path / "o"
    proc = _run("run", "rubiks", "--trials", "1", "--workers", "1", "--out", str(out), "--set", "methods=baseline",
                "--set", "min_turns=1", "--set", "max_turns=1", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "baseline" in proc.stdout and "solved" in proc.stdout
    assert (Path(out) / "summary.json").exists() and (Path(out) / "config.json").exists()
