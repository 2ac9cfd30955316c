"""Sweeps under faults: a SIGKILLed parent leaves no worker behind, Ctrl-C exits 130 with a resumable folder,
two sweeps cannot share a folder, and a refused run leaves the folder as it was."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from manipgraph.errors import ConfigError
from manipgraph.scenarios import registry, runner
from manipgraph.scenarios.runner import TRIALS_FILE, run_sweep

# A scenario whose trials only sleep, registered at import so that the spawned pool workers (which import the
# script as __mp_main__) know it too; run through the CLI's entry point.
_SCRIPT = """
import sys, time
from manipgraph.scenarios import registry
from manipgraph.scenarios.config import ScenarioConfig


class SleepyConfig(ScenarioConfig):
    pause: float = 0.3


def trial(config, seed):
    time.sleep(config.pause)
    return {"x": seed % 7}


SCENARIO = registry.Scenario(name="sleepy", title="sleepy", config_cls=SleepyConfig, run_trial=trial,
                             summarize=lambda results: {"all": {"n": len(results)}},
                             figures=lambda results, out: [], columns=(registry.Column("n", "n"),))
registry._SCENARIOS["sleepy"] = "sleepy_sweep:SCENARIO"

if __name__ == "__main__":
    from manipgraph.cli import main

    sys.argv = ["manipgraph", "run", "sleepy", *sys.argv[1:]]
    main()
"""


def _start(tmp_path: Path, out: Path, trials: int) -> subprocess.Popen:
    script = tmp_path / "sleepy_sweep.py"
    script.write_text(_SCRIPT)
    # The sweep runs as a terminal's foreground job would, with Ctrl-C's default action: a test run started as a
    # background job (nohup, `cmd &` in a script) has SIGINT ignored, and an ignored signal is inherited.
    return subprocess.Popen([sys.executable, str(script), "--trials", str(trials), "--workers", "2", "--out", str(out)],
                            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _wait_for_trials(proc: subprocess.Popen, out: Path, n: int) -> None:
    deadline = time.monotonic() + 60
    while not ((out / TRIALS_FILE).exists() and len((out / TRIALS_FILE).read_text().splitlines()) >= n):
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline, "the sweep wrote no trials in time"
        time.sleep(0.05)


def _children(pid: int) -> list[int]:
    kids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(entry.name))
    return kids


def _alive(pid: int) -> bool:
    """Running (not gone, not a zombie waiting for a reaper)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to find the pool's workers")
def test_sigkill_of_the_parent_leaves_no_worker_alive_5_s_later(tmp_path):
    out = tmp_path / "sweep"
    proc = _start(tmp_path, out, trials=200)
    workers: list[int] = []
    try:
        _wait_for_trials(proc, out, 2)
        workers = _children(proc.pid)
        assert len(workers) >= 2  # the pool's workers (and multiprocessing's resource tracker)
        os.kill(proc.pid, signal.SIGKILL)  # the parent only: nothing tells the workers
        proc.wait()
        time.sleep(5.0)
        survivors = [pid for pid in workers if _alive(pid)]
        assert not survivors, f"workers {survivors} outlived their SIGKILLed parent"
    finally:  # a failed run must not leave its orphans computing
        for pid in workers + [proc.pid]:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_sigint_exits_130_naming_the_saved_trials_and_the_folder_resumes(tmp_path):
    out = tmp_path / "sweep"
    proc = _start(tmp_path, out, trials=200)
    try:
        _wait_for_trials(proc, out, 3)
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C does: the whole process group
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    saved = (out / TRIALS_FILE).read_text().splitlines()
    assert f"interrupted: {len(saved)} trials saved" in err and "re-run to resume" in err
    assert "Traceback" not in err
    done = sorted(json.loads(line)["index"] for line in saved)
    assert len(set(done)) == len(done)
    resumed = _start(tmp_path, out, trials=max(done) + 2)  # every saved trial is reused
    _, err = resumed.communicate(timeout=60)
    assert resumed.returncode == 0, err
    assert sorted(json.loads(line)["index"] for line in (out / TRIALS_FILE).read_text().splitlines()) == \
        list(range(max(done) + 2))


TINY = ["methods=baseline", "min_turns=1", "max_turns=1"]


def test_a_second_sweep_into_a_locked_folder_is_refused(tmp_path):
    with runner._locked(runner._folder(tmp_path)):
        with pytest.raises(ConfigError, match=rf"--out {tmp_path}: another sweep \(pid {os.getpid()}\)"):
            run_sweep("rubiks", trials=1, out=tmp_path, overrides=TINY, workers=1, progress=False)
        assert (tmp_path / runner.LOCK_FILE).exists()
    assert not (tmp_path / TRIALS_FILE).exists() and not (tmp_path / runner.CONFIG_FILE).exists()
    assert not (tmp_path / runner.LOCK_FILE).exists()  # removed when the holder ended


def test_a_refused_run_does_not_rewrite_config_json(tmp_path, monkeypatch):
    """Trials on disk of another sweep (config.json deleted) refuse the run — and the folder stays as it was,
    so the original command is still accepted."""
    monkeypatch.setitem(registry._SCENARIOS, "tiny", "tests.scenarios.test_runner:TINY_SCENARIO")
    run_sweep("tiny", trials=2, out=tmp_path, seed=1, workers=1, progress=False)
    (tmp_path / runner.CONFIG_FILE).unlink()
    with pytest.raises(ConfigError, match="trial of another config"):
        run_sweep("tiny", trials=2, out=tmp_path, seed=2, workers=1, progress=False)
    assert not (tmp_path / runner.CONFIG_FILE).exists()
    res = run_sweep("tiny", trials=2, out=tmp_path, seed=1, workers=1, progress=False)
    assert (res.reused, res.computed) == (2, 0)
    assert json.loads((tmp_path / runner.CONFIG_FILE).read_text())["seed"] == 1
