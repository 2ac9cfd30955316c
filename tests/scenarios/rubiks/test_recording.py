"""A recorded rubiks trial, read back with rerun's own reader, holds what the trial computed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from manipgraph.scenarios import harness
from manipgraph.scenarios.rubiks import scene
from manipgraph.scenarios.rubiks.config import RubiksConfig
from manipgraph.scenarios.runner import RECORDING, TRIALS_FILE, run_sweep, run_trial
from tests.rrd import read_rrd

SEED = 5
ONLINE = ("baseline", "pretouch_reset", "graph_online")  # the methods that run (and log) a closed loop


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A short trial (2–3 face turns, all methods), recorded, and its entities read back."""
    config = RubiksConfig(min_turns=2, max_turns=3).model_dump(mode="json")
    path = tmp_path_factory.mktemp("rec") / "trial_0.rrd"
    result = run_trial("rubiks", config, SEED, str(path))
    return config, result, read_rrd(path)



def test_recording_does_not_change_the_trial(recorded):
    config, result, _ = recorded
    assert harness.timeless(run_trial("rubiks", config, SEED)) == harness.timeless(result)


def test_entity_paths_are_those_of_every_method(recorded):
    _, result, data = recorded
    for m in ONLINE:
        for entity in ("truth", "truth/mesh", "estimate", "estimate/mesh", "holder/gripper_pole"):
            assert f"/world/{m}/{entity}" in data
        for plot in ("rmsd_xz", "position_error", "rotation_error"):
            assert f"/plots/{plot}/{m}" in data
    for m in ("pretouch_reset", "graph_online"):  # the methods that scan
        assert {f"/world/{m}/scanner/gripper_pole", f"/world/{m}/tof"} <= set(data)
    assert "/world/baseline/tof" not in data
    assert {"/world/graph_online/estimate/sigma3", "/plots/nees/graph_online"} <= set(data)
    assert "/plots/nees/baseline" not in data  # no covariance, no NEES


def test_steps_and_logged_estimate_errors_equal_the_trials_values(recorded):
    _, result, data = recorded
    for m in ONLINE:
        record = result["methods"][m]
        steps = data[f"/world/{m}/estimate"]["step"]
        assert steps == list(range(1, record["events"] + 1))
        # the per-event error of the trial's result is the logged series, exactly (float64 scalars)
        logged = [v[0] for v in data[f"/plots/rmsd_xz/{m}"]["Scalars:scalars"]]
        assert logged == record["rmsd_m"]
    # at a chosen step the logged estimate and truth poses give the logged position error (poses are float32)
    m, k = "graph_online", 3
    est = np.asarray(data[f"/world/{m}/estimate"]["Transform3D:translation"][k - 1][0])
    true = np.asarray(data[f"/world/{m}/truth"]["Transform3D:translation"][k - 1][0])
    error = data[f"/plots/position_error/{m}"]["Scalars:scalars"][k - 1][0]
    assert np.linalg.norm(est - true) == pytest.approx(error, abs=1e-6)
    events = data["/events"]["TextLog:text"]
    assert sum(text[0].startswith(f"{m} event ") and "gate rejected" not in text[0] for text in events) == \
        result["methods"][m]["events"]


def test_chi2_per_family_and_the_smoothed_poses_are_logged(recorded):
    _, result, data = recorded
    events = result["methods"]["graph_online"]["events"]
    for m in ("graph_online", "graph_batch"):
        for family in ("kinematic", "grasp_slip", "proximity_range"):
            assert {f"/plots/chi2/{m}/{family}", f"/plots/dof/{m}/{family}"} <= set(data)
    # online: a χ² every CHI2_EVERY events from the first (each evaluates the whole graph); the dof grow with it
    rows = data["/plots/dof/graph_online/kinematic"]
    assert rows["step"] == list(range(1, events + 1, scene.CHI2_EVERY))
    dof = [v[0] for v in rows["Scalars:scalars"]]
    assert dof == sorted(dof) and dof[-1] > dof[0]
    # graph_batch: the smoothed cube at every event of the online run beside that run's truth, its per-event
    # error the trial's, and the same series as every other method
    assert data["/world/graph_batch/estimate"]["step"] == list(range(1, events + 1))
    assert data["/world/graph_batch/truth"]["Transform3D:translation"] == \
        data["/world/graph_online/truth"]["Transform3D:translation"]
    assert "/world/graph_batch/estimate/sigma3" in data
    logged = [v[0] for v in data["/plots/rmsd_xz/graph_batch"]["Scalars:scalars"]]
    assert logged == result["methods"]["graph_batch"]["rmsd_m"]
    for plot in ("position_error", "rotation_error", "nees"):
        assert data[f"/plots/{plot}/graph_batch"]["step"] == list(range(1, events + 1))
    assert data["/plots/chi2/graph_batch/kinematic"]["step"] == [events]
    assert not any(m in ("baseline", "pretouch_reset") for m in {k.split("/")[3] for k in data if "/chi2/" in k})


def test_a_sweep_records_the_trials_asked_for_beside_trials_jsonl(tmp_path):
    out = tmp_path / "o"
    run_sweep("rubiks", trials=2, out=out, workers=1, record={1}, progress=False,
              overrides=["methods=baseline", "min_turns=1", "max_turns=1"])
    assert (out / TRIALS_FILE).exists()
    assert not (out / RECORDING.format(0)).exists() and (out / RECORDING.format(1)).exists()
    line = next(json.loads(s) for s in (out / TRIALS_FILE).read_text().splitlines() if json.loads(s)["index"] == 1)
    data = read_rrd(out / RECORDING.format(1))
    assert data["/world/baseline/estimate"]["step"] == list(range(1, line["result"]["methods"]["baseline"]["events"] + 1))
