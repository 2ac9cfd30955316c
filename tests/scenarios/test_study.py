"""The estimator study: the same trials under each kind, side by side."""

import json

import pytest

from manipgraph.errors import ConfigError
from manipgraph.scenarios import runner
from manipgraph.scenarios.can.config import CanConfig
from manipgraph.scenarios.config import build_config
from manipgraph.scenarios.study import estimator_study, study_table

SETS = ["methods=image,graph", "gelsight.stride=16"]


def test_a_study_is_one_table_of_the_kinds(tmp_path):
    """Fast version of the next test: the method that ignores the estimator, under two kinds."""
    results = estimator_study("can", ["lm", "ukf"], trials=1, out=tmp_path, overrides=["methods=image"], workers=1)
    lm, ukf = (r.summary["methods"]["image"] for r in results)
    assert lm["mae_x_m"] == ukf["mae_x_m"] and study_table("can", results).row_count == 2


@pytest.mark.slow
def test_each_kind_sees_the_same_trials(tmp_path):
    """The baseline that ignores the estimator is identical under every kind; the graph method is the kind's
    own (the default kind's trial is exactly the scenario's default run)."""
    results = estimator_study("can", ["dogleg", "ekf"], trials=1, out=tmp_path, overrides=SETS, workers=1)
    assert [r.kind for r in results] == ["dogleg", "ekf"] and all(r.failure is None for r in results)
    dogleg, ekf = (r.summary["methods"] for r in results)
    assert {k: v for k, v in dogleg["image"].items() if k != "median_ms"} == \
        {k: v for k, v in ekf["image"].items() if k != "median_ms"}
    assert dogleg["graph"]["mae_x_m"] != ekf["graph"]["mae_x_m"]
    line = json.loads((tmp_path / "dogleg" / runner.TRIALS_FILE).read_text().splitlines()[0])
    default = runner.run_trial("can", build_config(CanConfig, overrides=SETS).model_dump(mode="json"), line["seed"])
    assert line["result"]["methods"]["graph"]["error"] == default["methods"]["graph"]["error"]
    assert study_table("can", results).row_count == 4


def test_an_unknown_kind_is_refused_before_any_trial(tmp_path):
    with pytest.raises(ConfigError, match="kalman.*the kinds are lm"):
        estimator_study("can", ["dogleg", "kalman"], trials=1, out=tmp_path)
    assert not any(tmp_path.iterdir())
