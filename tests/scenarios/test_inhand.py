"""Scenario ``inhand`` (the in-hand RGB+GelSight paper): the graph recovers a flipped start, a trial end to end, config."""

import numpy as np
import pytest

import manipgraph.objects as objects
from manipgraph.errors import ConfigError
from manipgraph.metrics import position_error, rotation_error
from manipgraph.scenarios import harness, registry
from manipgraph.scenarios.config import build_config
from manipgraph.scenarios.inhand import methods, scenario, world
from manipgraph.scenarios.inhand.config import InHandConfig
from manipgraph.sim import templates

TUBE = templates.GraspFamily((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), 0.016, 2.0 * np.pi)
SMALL = ["matcher.encoder=pca", "matcher.coarse_angle=0.4", "matcher.coarse_length=0.01",
         "matcher.penetrations=[0.0006]", "matcher.fine_window=2", "graph.hypotheses=2"]


def test_graph_recovers_a_flipped_test_tube_from_its_top_k():
    """The thesis's ×¹ failure: a test tube estimated upside down.  Given the flipped pose first and a rough
    correct one second, the graph picks the correct one by whitened error and refines it."""
    config = InHandConfig()
    model = objects.get("test_tube")
    rig = world.config_rig(config)
    params = np.array([0.3, 0.01, 0.001, 5e-4])
    ho = world.handover(harness.Trial(config, 4), "test_tube", TUBE, params)
    flipped = TUBE.pose(params * [1, -1, -1, 1] + [np.pi, 0, 0, 0], rig)  # same place, ends swapped
    rough = TUBE.pose(params + [np.radians(4.0), 0.003, 0.001, 0.0], rig)
    sym = model.symmetry  # the turn about the tube's own axis is unobservable; the flip is not
    assert rotation_error(ho.G_T_O, flipped, sym) > np.radians(170.0)
    G_T_O, cov, winner, _ = methods.best_start(config, ho, model, rig, [flipped, rough])
    assert winner == 1
    assert position_error(ho.G_T_O, G_T_O) < 0.003
    assert rotation_error(ho.G_T_O, G_T_O, sym) < np.radians(3.0)
    assert cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(cov) > 0)


def test_trial_and_summary(tmp_path, monkeypatch):
    monkeypatch.setenv("MANIPGRAPH_CACHE", str(tmp_path))
    config = build_config(InHandConfig, overrides=SMALL)
    result = scenario.run_trial(config, 0)
    assert result["category"] in ("I", "II")
    assert list(result["methods"]) == ["template", "graph"]
    g = result["methods"]["graph"]
    assert g["position_error_m"] < 0.005 and g["rotation_error_rad"] < np.radians(5.0)
    assert g["nees"] >= 0 and list(tmp_path.glob("templates/*.npz"))
    summary = scenario.summarize([result])
    for m in ("template", "graph"):
        assert {"success_rate", "success_rate_symmetric", "median_position_error_m", "median_rotation_error_rad",
                "median_ms", "trials"} <= set(summary[m])
    assert registry.get("inhand") is scenario.SCENARIO


def test_config_refuses_typos_and_unknown_sensor_sets():
    with pytest.raises(ConfigError, match="matcher.sensor"):
        build_config(InHandConfig, overrides=["matcher.sensor=GS12"])
    with pytest.raises(ConfigError, match="matcher.sensors"):
        build_config(InHandConfig, overrides=["matcher.sensors=GS3"])
    with pytest.raises(ConfigError, match="series"):
        build_config(InHandConfig, overrides=["series=C"])
