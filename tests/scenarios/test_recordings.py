"""Every scenario records through the harness: a recorded can and calibration trial hold their scenes."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from manipgraph.io.recording import BEAM_COLORS
from manipgraph.scenarios import harness, registry
from manipgraph.scenarios.can import methods as can_methods
from manipgraph.scenarios.can import world as can_world
from manipgraph.scenarios.can.config import CanConfig
from manipgraph.scenarios.config import build_config
from manipgraph.scenarios.inhand.config import InHandConfig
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


def test_a_recorded_transparent_trial_has_one_step_per_start(tmp_path):
    result, data = _recorded(tmp_path, "transparent", seed=1, scene="keypose", methods=("icp", "graph"))
    assert {"/world/true/object/mesh", "/world/camera_0/image", "/world/camera_1", "/world/table",
            "/world/start/object", "/world/icp/object", "/world/graph/object/sigma3"} <= set(data)
    starts = len(result["params"]["start_adds_m"])
    for m, rec in result["methods"].items():
        assert data[f"/world/{m}/object"]["step"] == list(range(starts))
        assert [v[0] for v in data[f"/plots/adds/{m}"]["Scalars:scalars"]] == rec["adds_m"]
    assert [v[0] for v in data["/plots/adds/start"]["Scalars:scalars"]] == result["params"]["start_adds_m"]
    assert {"/plots/chi2/graph/silhouette", "/plots/chi2/graph/supporting_surface",
            "/plots/dof/graph/silhouette"} <= set(data)
    assert "/plots/chi2/icp" not in {k.rsplit("/", 1)[0] for k in data}
    mask = data["/world/camera_0/image"]["SegmentationImage:buffer"][0][0]
    assert 0 < sum(mask) < len(mask)  # the detector's mask: some pixels of the image are the object


def test_a_recorded_inhand_trial_shows_the_handover_and_both_estimates(tmp_path, monkeypatch):
    monkeypatch.setenv("MANIPGRAPH_CACHE", str(tmp_path))
    from tests.scenarios.test_inhand import SMALL

    config = build_config(InHandConfig, overrides=SMALL)
    result, data = _recorded(tmp_path, "inhand", seed=0, **config.model_dump())
    assert {"/world/true/object/mesh", "/world/gripper/base_link_inertia", "/world/palm_camera_1/image",
            "/world/gelsight_left", "/world/template/object", "/world/graph/object/sigma3"} <= set(data)
    assert any(k.startswith("/world/gelsight_") and k.endswith("_patch") for k in data)
    for m, rec in result["methods"].items():
        assert data[f"/plots/position_error/{m}"]["Scalars:scalars"] == [[rec["position_error_m"]]]
        assert data[f"/plots/rotation_error/{m}"]["Scalars:scalars"] == [[rec["rotation_error_rad"]]]
    assert data["/plots/nees/graph"]["Scalars:scalars"] == [[result["methods"]["graph"]["nees"]]]
    assert {"/plots/chi2/graph/silhouette", "/plots/chi2/graph/tactile_patch"} <= set(data)


def test_a_recorded_pretouch_trial_has_one_step_per_scan(tmp_path):
    result, data = _recorded(tmp_path, "pretouch", seed=7, objects=("wallet",), scans=2, methods=("random",))
    row = result["methods"]["random"]["objects"]["wallet"]
    assert {"/world/wallet/truth/mesh", "/world/wallet/kinect", "/world/wallet/camera_true",
            "/world/wallet/kinect_cloud", "/world/wallet/random/graph/sigma3", "/world/wallet/random/camera"} <= set(data)
    assert data["/world/wallet/random/tof"]["step"] == [1, 2]
    for key in ("icp", "graph", "fused"):
        assert [v[0] for v in data[f"/plots/error/wallet/random/{key}"]["Scalars:scalars"]] == row[key]
    # beams coloured by outcome: the returns the graph used as range rows, the no-return beams as free space
    colors = {int.from_bytes(bytes(BEAM_COLORS[k]), "big"): k for k in BEAM_COLORS}
    assert {colors[c] for c in data["/world/wallet/random/tof"]["LineStrips3D:colors"][0]} == {"hit", "free"}
    assert data["/plots/chi2/wallet/random/proximity_range"]["step"] == [1, 2]


def test_a_recorded_pretouch_line_trial_has_its_one_scan(tmp_path):
    result, data = _recorded(tmp_path, "pretouch", seed=1, protocol="line", objects=("coffee_can",))
    row = result["methods"]["line"]["objects"]["coffee_can"]
    assert data["/world/coffee_can/line/tof"]["step"] == [1]
    assert data["/plots/error/coffee_can/line/graph"]["Scalars:scalars"] == [[row["graph_error_m"]]]
    assert data["/plots/error/coffee_can/line/icp"]["Scalars:scalars"] == [[row["error_m"]]]
    assert "/plots/chi2/coffee_can/line/proximity_range" in data
