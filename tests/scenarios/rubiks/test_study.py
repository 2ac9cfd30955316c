"""The Table 3.1 calibration of the default error model, on a 60-trial study (slow: ~4 min on 2 cores).

The issue's targets are over 200 scrambles; with 60 the bounds below are the
targets widened by about two binomial standard deviations, so a default that
drifts off the thesis fails here.
"""

import pytest

from manipgraph.scenarios.runner import run_sweep


@pytest.mark.slow
def test_default_error_model_reproduces_table_3_1_and_graph_beats_it(tmp_path):
    methods = run_sweep("rubiks", trials=60, out=tmp_path, seed=0, workers=2, progress=False).summary["methods"]
    base, reset, online = methods["baseline"], methods["pretouch_reset"], methods["graph_online"]
    assert base["solved_rate"] <= 0.18 and 6.0 <= base["mean_turns_completed"] <= 13.0  # thesis 0/10, 9.6 turns
    assert 0.48 <= reset["solved_rate"] <= 0.97  # thesis 8/10
    assert online["solved_rate"] >= 0.98
    assert online["median_rmsd_m"] <= 0.003  # the goal; the thesis: mostly below 0.8 cm
    assert online["median_rmsd_m"] < reset["median_rmsd_m"] < base["median_rmsd_m"]
