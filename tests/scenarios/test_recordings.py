"""Every scenario records through the harness: a recorded can and calibration trial hold their scenes."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from manipgraph.scenarios import harness, registry
from manipgraph.scenarios.can import methods as can_methods
from manipgraph.scenarios.can import world as can_world
from manipgraph.scenarios.can.config import CanConfig
from manipgraph.scenarios.runner import run_trial
from tests.rrd import read_rrd


def _recorded(tmp_path, scenario: str, seed: int = 2, **fields):
    config = registry.get(scenario).config_cls(**fields).model_dump(mode="json")
    path = tmp_path / "trial_0.rrd"
    return run_trial(scenario, config, seed, str(path)), read_rrd(path)


def test_every_scenario_takes_the_recorder():
    for name in registry.names():
        assert "record" in inspect.signature(registry.get(name).run_trial).parameters, name


def test_a_recorded_can_trial_holds_the_truth_every_estimate_and_the_touches(tmp_path):
    result, data = _recorded(tmp_path, "can", methods=("image", "graph"))
    assert {"/world/true/can", "/world/true/can/mesh", "/world/gelsight_0"} <= set(data)
    for m, rec in result["methods"].items():
        assert f"/world/{m}/can" in data
        error = data[f"/plots/position_error/{m}"]["Scalars:scalars"][0][0]
        assert error == pytest.approx(float(np.linalg.norm(rec["error"][:3])), rel=1e-9)
    # the graph's χ² per family is that of its solve, which the trial's data reproduce
    config = CanConfig(methods=("image", "graph"))
    trial = harness.Trial(config, 2)
    setup = can_world.draw(config, trial)
    residuals = can_methods.graph_estimate(config, can_world.observe(config, setup, trial, h=setup.h, pads=1),
                                           1).report().residuals
    assert set(residuals) == {"gtsam", "vision_pose", "tactile_patch"}
    for family, r in residuals.items():
        assert data[f"/plots/chi2/graph/{family}"]["Scalars:scalars"][0][0] == pytest.approx(r.chi2, rel=1e-9)
        assert data[f"/plots/dof/graph/{family}"]["Scalars:scalars"][0][0] == r.dof
    assert "/world/graph/can/sigma3" in data and "/plots/chi2/image" not in {k.rsplit("/", 1)[0] for k in data}


def test_a_recorded_calibration_trial_has_one_step_per_touched_cube(tmp_path):
    result, data = _recorded(tmp_path, "calibration")
    n = len(result["order"])
    for m, rec in result["methods"].items():
        assert data[f"/world/{m}/camera"]["step"] == list(range(n + 1))
        assert [v[0] for v in data[f"/plots/offset_m/{m}"]["Scalars:scalars"]] == rec["offset_m"]
    assert [v[0] for v in data["/plots/nees/graph"]["Scalars:scalars"]] == result["methods"]["graph"]["nees"]
    assert data["/plots/chi2/graph/tactile_contact"]["step"] == list(range(1, n + 1))  # touched cubes only
    assert data["/plots/chi2/graph/vision_centroid"]["step"] == list(range(n + 1))
    dof = [v[0] for v in data["/plots/dof/graph/tactile_contact"]["Scalars:scalars"]]
    assert dof == [dof[0] * k for k in range(1, n + 1)]  # the same contacts per touched cube
    assert len(data["/world/touched_centroids"]["Points3D:positions"][-1]) == n
