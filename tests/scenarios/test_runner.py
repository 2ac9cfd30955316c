"""The sweep runner: streamed trials.jsonl, resume after a kill, config checks, pool and Dask execution."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from manipgraph.errors import ConfigError, ManipgraphError, TrialError
from manipgraph.scenarios import harness, registry, runner
from manipgraph.scenarios.config import ScenarioConfig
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
    assert not (tmp_path / runner.LOCK_FILE).exists()  # the sweep's lock went with it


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


def test_trial_seeds_are_64_bit_and_distinct():
    seeds = [trial_seed(0, i) for i in range(2000)]
    assert len(set(seeds)) == len(seeds) and all(0 <= s < 2**64 for s in seeds)
    assert max(seeds) >= 2**40  # not a 32-bit stream: ~2000 draws below 2⁴⁰ would be a 2⁻⁴⁸ fluke
    assert trial_seed(0, 1) == trial_seed(0, 1) != trial_seed(1, 1)


@pytest.mark.parametrize("cut", ["half", "newline"])
def test_resume_drops_a_cut_last_line_and_appends_after_a_newline(tmp_path, cut):
    """A kill mid-write leaves an unterminated line — half a record, or all of it but the newline: it is
    dropped and the file rewritten to end in a newline, so the next trial is not glued onto it."""
    run_sweep("rubiks", trials=1, out=tmp_path, seed=4, overrides=TINY, workers=1, progress=False)
    (complete,) = _lines(tmp_path)
    second = run_sweep("rubiks", trials=2, out=tmp_path / "other", seed=4, overrides=TINY, workers=1,
                       progress=False)
    record_1 = next(line for line in _lines(second.out) if json.loads(line)["index"] == 1)
    (tmp_path / TRIALS_FILE).write_text(complete + "\n" + (record_1[:len(record_1) // 2] if cut == "half" else record_1))
    res = run_sweep("rubiks", trials=3, out=tmp_path, seed=4, overrides=TINY, workers=1, progress=False)
    assert (res.reused, res.computed) == (1, 2)
    text = (tmp_path / TRIALS_FILE).read_text()
    assert text.endswith("\n") and text.startswith(complete + "\n")
    lines = _lines(tmp_path)
    assert sorted(json.loads(line)["index"] for line in lines) == [0, 1, 2]  # every line parses, none twice
    again = run_sweep("rubiks", trials=3, out=tmp_path, seed=4, overrides=TINY, workers=1, progress=False)
    assert (again.reused, again.computed) == (3, 0) and _lines(tmp_path) == lines


def test_resume_keeps_the_file_when_nothing_was_cut(tmp_path):
    run_sweep("rubiks", trials=2, out=tmp_path, seed=4, overrides=TINY, workers=1, progress=False)
    before = (tmp_path / TRIALS_FILE).stat()
    run_sweep("rubiks", trials=2, out=tmp_path, seed=4, overrides=TINY, workers=1, progress=False)
    after = (tmp_path / TRIALS_FILE).stat()
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)  # not rewritten


class _TinyConfig(ScenarioConfig):
    scale: float = 1.0


_FAILING_SEEDS: set[int] = set()


def _tiny_trial(config: _TinyConfig, seed: int) -> dict:
    if seed in _FAILING_SEEDS:
        raise ValueError("simulated bug\nover two lines")
    return {"x": config.scale * (seed % 1000)}


TINY_SCENARIO = registry.Scenario(
    name="tiny", title="runner test scenario", config_cls=_TinyConfig, run_trial=_tiny_trial,
    summarize=lambda results: {"all": {"mean_x": sum(r["x"] for r in results) / len(results)}},
    figures=lambda results, out_dir: [], columns=(registry.Column("mean_x", "mean x"),))


def test_a_failing_trial_keeps_every_other_trial_and_names_its_index_and_seed(tmp_path, monkeypatch):
    monkeypatch.setitem(registry._SCENARIOS, "tiny", f"{__name__}:TINY_SCENARIO")
    monkeypatch.setattr(f"{__name__}._FAILING_SEEDS", {trial_seed(7, 3)})
    with pytest.raises(TrialError, match=rf"tiny trial 3 \(seed {trial_seed(7, 3)}\) raised ValueError: "
                                         r"simulated bug over two lines;.* 5 finished trials") as info:
        run_sweep("tiny", trials=6, out=tmp_path, seed=7, workers=1, progress=False)
    assert isinstance(info.value, ManipgraphError) and "\n" not in str(info.value)
    assert any("_tiny_trial" in note for note in info.value.__notes__)  # the trial's traceback is kept
    assert sorted(json.loads(line)["index"] for line in _lines(tmp_path)) == [0, 1, 2, 4, 5]
    assert not (tmp_path / "summary.json").exists()
    monkeypatch.setattr(f"{__name__}._FAILING_SEEDS", set())  # the cause fixed: the re-run resumes
    res = run_sweep("tiny", trials=6, out=tmp_path, seed=7, workers=1, progress=False)
    assert (res.reused, res.computed) == (5, 1)
    assert sorted(json.loads(line)["index"] for line in _lines(tmp_path)) == list(range(6))
    assert res.summary["methods"]["all"]["mean_x"] == pytest.approx(sum(trial_seed(7, i) % 1000 for i in range(6)) / 6)


def test_unknown_scenario_and_bad_counts_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="unknown scenario 'rubix'.*rubiks"):
        run_sweep("rubix", trials=1, out=tmp_path)
    with pytest.raises(ConfigError, match="--trials"):
        run_sweep("rubiks", trials=0, out=tmp_path)
    with pytest.raises(ConfigError, match="unknown config key 'nope'"):
        run_sweep("rubiks", trials=1, out=tmp_path, overrides=["nope=1"])
    with pytest.raises(ConfigError, match="--workers 2 with --scheduler"):
        run_sweep("rubiks", trials=1, out=tmp_path, workers=2, scheduler="tcp://127.0.0.1:9")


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
        return {r["index"]: harness.timeless(r["result"]) for r in map(json.loads, _lines(res.out))}

    assert results(one) == results(dask)
    assert one.summary == dask.summary


def test_unreachable_scheduler_is_a_config_error(tmp_path):
    pytest.importorskip("distributed")
    with pytest.raises(ConfigError, match="--scheduler"):
        run_sweep("rubiks", trials=1, out=tmp_path, overrides=TINY, scheduler="tcp://127.0.0.1:9", progress=False)
