"""One rubiks trial end to end: reproducible from (config, seed), the four methods side by side."""

import numpy as np

from manipgraph.scenarios import harness
from manipgraph.scenarios.config import build_config
from manipgraph.scenarios.rubiks.config import RubiksConfig
from manipgraph.scenarios.rubiks.scenario import run_trial, summarize

SHORT = ["min_turns=6", "max_turns=6"]


def test_trial_is_reproducible_from_config_and_seed():
    config = build_config(RubiksConfig, {}, SHORT + ["methods=baseline,pretouch_reset"])
    assert harness.timeless(run_trial(config, 11)) == harness.timeless(run_trial(config, 11))
    assert run_trial(config, 11)["moves"] != run_trial(config, 12)["moves"]


def test_trial_reports_every_method():
    config = build_config(RubiksConfig, {}, SHORT)
    a = run_trial(config, 11)
    assert set(a["methods"]) == {"baseline", "pretouch_reset", "graph_online", "graph_batch"}
    online, batch = a["methods"]["graph_online"], a["methods"]["graph_batch"]
    assert (batch["solved"], batch["turns_completed"], batch["events"]) == (online["solved"], online["turns_completed"],
                                                                           online["events"])
    for rec in a["methods"].values():
        assert rec["events"] == len(rec["rmsd_m"]) == len(rec["kinds"]) >= 1
        assert rec["solved"] == (rec["failure"] is None) and rec["turns_completed"] <= a["n_turns"] == 6
    assert len(online["step_ms"]) >= online["events"]
    # Scanning methods know where the cube is; dead reckoning drifts.
    assert np.median(online["rmsd_m"]) < 3e-3 and np.median(online["rmsd_m"]) < np.median(a["methods"]["baseline"]["rmsd_m"])


def test_without_errors_every_method_solves_and_the_baseline_is_exact():
    quiet = dict(calibration_sigma=0, calibration_sigma_rot=0, regrasp_sigma=0, turn_slip_sigma=0, pickup_sigma=0,
                 encoder_sigma=0, regrasp_sigma_rot=0, pinch_sigma=0, spurious_rate=0, missed_edge_rate=0)
    config = RubiksConfig(min_turns=4, max_turns=4, methods=("baseline", "pretouch_reset"), errors=quiet)
    result = run_trial(config, 3)
    assert all(r["solved"] and r["turns_completed"] == 4 for r in result["methods"].values())
    assert max(result["methods"]["baseline"]["rmsd_m"]) < 1e-9
    summary = summarize([result])
    assert summary["baseline"]["solved_rate"] == 1.0 and summary["baseline"]["median_rmsd_m"] < 1e-9
    assert "median_step_ms" not in summary["baseline"]
