"""The sweep runner: streamed trials.jsonl, resume after a kill, config checks, pool and Dask execution."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from manipgraph.errors import ConfigError
from manipgraph.scenarios.runner import TRIALS_FILE, run_sweep, trial_seed

TINY = ["methods=baseline", "min_turns=3", "max_turns=3"]


def _lines(out: Path) -> list[str]:
    return (out / TRIALS_FILE).read_text().splitlines()


def test_sweep_writes_config_trials_summary_and_figures(tmp_path):
    res = run_sweep("rubiks", trials=3, out=tmp_path, seed=5, overrides=TINY, workers=1, progress=False)
    assert res.computed == 3 and res.reused == 0
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["scenario"] == "rubiks" and config["config"]["methods"] == ["baseline"] and config["seed"] == 5
    records = [json.loads(line) for line in _lines(tmp_path)]
    assert sorted(r["index"] for r in records) == [0, 1, 2]
    assert [r["seed"] for r in sorted(records, key=lambda r: r["index"])] == [trial_seed(5, i) for i in range(3)]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["scenario"] == "rubiks" and summary["trials"] == 3
    assert {"solved_rate", "mean_turns_completed", "median_rmsd_m", "p95_rmsd_m"} <= set(summary["methods"]["baseline"])
    for png in res.figures:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_rerun_reuses_and_extends_and_refuses_another_config(tmp_path):
    run_sweep("rubiks", trials=2, out=tmp_path, seed=1, overrides=TINY, workers=1, progress=False)
    before = _lines(tmp_path)
    again = run_sweep("rubiks", trials=3, out=tmp_path, seed=1, overrides=TINY, workers=1, progress=False)
    assert (again.reused, again.computed) == (2, 1) and _lines(tmp_path)[:2] == before
    with pytest.raises(ConfigError, match="different sweep.*errors"):
        run_sweep("rubiks", trials=3, out=tmp_path, seed=1, overrides=TINY + ["errors.tof_sigma=0.002"], workers=1)
    with pytest.raises(ConfigError, match="seed 1"):
        run_sweep("rubiks", trials=3, out=tmp_path, seed=2, overrides=TINY, workers=1)
    assert len(_lines(tmp_path)) == 3


def test_unknown_scenario_and_bad_counts_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="unknown scenario 'rubix'.*rubiks"):
        run_sweep("rubix", trials=1, out=tmp_path)
    with pytest.raises(ConfigError, match="--trials"):
        run_sweep("rubiks", trials=0, out=tmp_path)
    with pytest.raises(ConfigError, match="unknown config key 'nope'"):
        run_sweep("rubiks", trials=1, out=tmp_path, overrides=["nope=1"])


_SCRIPT = """
import sys
from manipgraph.scenarios.runner import run_sweep

if __name__ == "__main__":
    run_sweep("rubiks", trials=int(sys.argv[2]), out=sys.argv[1], seed=3, overrides=sys.argv[3:], workers=2,
              progress=False)
"""


def test_killed_sweep_resumes_without_losing_or_duplicating_trials(tmp_path):
    """A 2-worker local pool in a subprocess, killed (with its workers) after some trials, then resumed."""
    out, n = tmp_path / "sweep", 40
    script = tmp_path / "sweep.py"
    script.write_text(_SCRIPT)
    proc = subprocess.Popen([sys.executable, str(script), str(out), str(n), *TINY], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    try:
        while not ((out / TRIALS_FILE).exists() and len(_lines(out)) >= 4):
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the sweep wrote no trials in time"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    text = (out / TRIALS_FILE).read_text()
    finished = [line for line in text.splitlines(keepends=True) if line.endswith("\n")]
    assert 4 <= len(finished) < n, "the kill must land mid-sweep"
    res = run_sweep("rubiks", trials=n, out=out, seed=3, overrides=TINY, workers=1, progress=False)
    assert res.reused == len(finished) and res.computed == n - len(finished)
    lines = _lines(out)
    assert [line + "\n" for line in lines[:len(finished)]] == finished  # finished trials kept byte for byte
    assert sorted(json.loads(line)["index"] for line in lines) == list(range(n))


def test_dask_cluster_runs_the_same_trials_as_in_process(tmp_path):
    distributed = pytest.importorskip("distributed")
    one = run_sweep("rubiks", trials=4, out=tmp_path / "one", seed=9, overrides=TINY, workers=1, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        dask = run_sweep("rubiks", trials=4, out=tmp_path / "dask", seed=9, overrides=TINY,
                         scheduler=cluster.scheduler_address, progress=False)

    def results(res):
        return {r["index"]: r["result"] for r in map(json.loads, _lines(res.out))}

    assert results(one) == results(dask)
    assert one.summary == dask.summary


def test_unreachable_scheduler_is_a_config_error(tmp_path):
    pytest.importorskip("distributed")
    with pytest.raises(ConfigError, match="--scheduler"):
        run_sweep("rubiks", trials=1, out=tmp_path, overrides=TINY, scheduler="tcp://127.0.0.1:9", progress=False)
