"""Scenario ``inhand`` (the in-hand RGB+GelSight paper): the graph recovers a flipped start, a trial end to end, config."""

import json

import numpy as np
import pytest

import manipgraph.objects as objects
from manipgraph import se3
from manipgraph.errors import ConfigError
from manipgraph.metrics import position_error, rotation_error
from manipgraph.scenarios import harness, registry
from manipgraph.scenarios.config import build_config
from manipgraph.scenarios.inhand import ablation, methods, scenario, world
from manipgraph.scenarios.inhand.config import SUBJECT_NAMES, InHandConfig
from manipgraph.sim import templates

TUBE = world.SUBJECTS["test_tube"]
SMALL = ["matcher.encoder=pca", "matcher.coarse_angle=0.4", "matcher.coarse_length=0.01",
         "matcher.penetrations=[0.0006]", "matcher.fine_window=2", "graph.hypotheses=2"]
MILD = ["mask_noise.dropout_probability=0", "mask_noise.refraction_dropout_probability=0", "mask_noise.grow_px=2",
        "gelsight.contact_grow_px=0", "graph.patch_erode_px=0"]


def test_graph_recovers_a_flipped_test_tube_from_its_top_k():
    """The thesis's ×¹ failure: a test tube estimated upside down.  Given the flipped pose first and a rough
    correct one second, the graph picks the correct one by whitened error and refines it — when the masks keep
    the tube's ends (no lost part: a lost end leaves the flip unobservable) and the two starts are equally
    probable a priori (``graph.matcher_prior`` 0.5: the likelihood alone decides)."""
    config = build_config(InHandConfig, overrides=[*MILD, "graph.matcher_prior=0.5"])
    model = objects.get("test_tube")
    rig = world.config_rig(config)
    params = np.array([0.3, 0.01, 0.001, 5e-4])
    ho = world.handover(harness.Trial(config, 4), TUBE, params)
    flipped = TUBE.family.pose(params * [1, -1, -1, 1] + [np.pi, 0, 0, 0], rig)  # same place, ends swapped
    rough = TUBE.family.pose(params + [np.radians(4.0), 0.003, 0.001, 0.0], rig)
    sym = model.symmetry  # the turn about the tube's own axis is unobservable; the flip is not
    assert rotation_error(ho.G_T_O, flipped, sym) > np.radians(170.0)
    G_T_O, cov, winner, _ = methods.best_start(config, ho, model, rig, [flipped, rough])
    assert winner == 1
    assert position_error(ho.G_T_O, G_T_O) < 0.003
    assert rotation_error(ho.G_T_O, G_T_O, sym) < np.radians(3.0)
    assert cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(cov) > 0)
    tip = scenario.tip_errors(TUBE, ho.G_T_O, flipped)
    assert tip["flipped"] and abs(tip["tip_error_m"][2]) > 0.09  # the bottom tip lands near the top end
    assert not scenario.tip_errors(TUBE, ho.G_T_O, G_T_O)["flipped"]


def test_flip_alternative_recovers_a_tube_the_matcher_turned_end_for_end():
    """The matcher's only hypothesis is the flipped tube (its ends' features lost): ``methods.flip`` of it is a
    start near the truth, and the graph chooses it (equal priors); a flip is its own inverse and keeps the tube
    between the pads."""
    config = build_config(InHandConfig, overrides=[*MILD, "graph.matcher_prior=0.5"])
    model, rig = objects.get("test_tube"), world.config_rig(config)
    params = np.array([-0.5, -0.012, 0.002, 7e-4])
    ho = world.handover(harness.Trial(config, 9), TUBE, params)
    flipped = TUBE.family.pose(params * [1, -1, -1, 1] + [np.pi + np.radians(3.0), 0.002, 0, 0], rig)
    back = methods.flip(flipped, TUBE)
    assert scenario.tip_errors(TUBE, ho.G_T_O, flipped)["flipped"]
    assert not scenario.tip_errors(TUBE, ho.G_T_O, back)["flipped"] and position_error(ho.G_T_O, back) < 0.01
    assert methods.flip(back, TUBE).equals(flipped, 1e-9)
    G_T_O, _, winner, _ = methods.best_start(config, ho, model, rig, [flipped, back])
    assert winner == 1 and position_error(ho.G_T_O, G_T_O) < 0.003


def test_start_prior_favours_the_matchers_best_by_its_measured_reliability():
    config = build_config(InHandConfig, overrides=["graph.matcher_prior=0.8"])
    lp = methods.start_log_prior(config, 4)
    assert np.exp(lp).sum() == pytest.approx(1.0) and lp[0] - lp[1] == pytest.approx(np.log(0.8 * 3 / 0.2))
    assert methods.start_log_prior(config, 1).tolist() == [0.0]


def test_series_b_objects_fit_the_hand_and_score_their_tips():
    """Every Table 1 proxy: its handovers fit the hand, its tip errors vanish at the truth and equal a known
    offset along the long axis, and series B hands the five over in turn by seed."""
    config = build_config(InHandConfig, overrides=["series=B"])
    assert set(world.SUBJECTS) == set(SUBJECT_NAMES) and set(world.SERIES["B"]) == set(scenario.THESIS_TABLE1)
    assert [world.subject(config, s).name for s in range(5)] == list(world.SERIES["B"])
    rig = world.config_rig(config)
    for name in world.SERIES["B"]:
        sub = world.SUBJECTS[name]
        params = world.draw_pose(config, sub, np.random.default_rng(1))
        G_T_O = sub.family.pose(params, rig)
        assert templates.fits(objects.get(name), rig, G_T_O)
        zero = scenario.tip_errors(sub, G_T_O, G_T_O)
        np.testing.assert_allclose(zero["tip_error_m"], 0.0, atol=1e-12)
        along = G_T_O.compose(se3.pose(t=0.004 * np.asarray(sub.family.axis_O)))  # 4 mm along the long axis
        np.testing.assert_allclose(scenario.tip_errors(sub, G_T_O, along)["tip_error_m"], [0, 0, 0.004], atol=1e-9)


def test_trial_and_summary(tmp_path, monkeypatch):
    monkeypatch.setenv("MANIPGRAPH_CACHE", str(tmp_path))
    config = build_config(InHandConfig, overrides=SMALL)
    result = scenario.run_trial(config, 0)
    assert result["category"] in ("I", "II")
    assert list(result["methods"]) == ["template", "graph"]
    g = result["methods"]["graph"]
    assert g["position_error_m"] < scenario.SUCCESS_POSITION and g["rotation_error_rad"] < scenario.SUCCESS_ROTATION
    assert g["nees"] >= 0 and list(tmp_path.glob("templates/*.npz"))
    summary = scenario.summarize([result])
    for m in ("template", "graph"):
        assert {"success_rate", "success_rate_symmetric", "median_position_error_m", "median_rotation_error_rad",
                "median_ms", "trials"} <= set(summary[m])
    assert registry.get("inhand") is scenario.SCENARIO


def test_ablation_bars_read_the_sweeps_and_refuse_unknown_sets(tmp_path):
    row = {"success_rate": 0.5, "median_position_error_m": 0.01, "median_rotation_error_rad": 0.1, "trials": 4}
    for name in ("GS12+Cam12", "GS12"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(json.dumps({"methods": {"template": row, "graph": row}}))
    out = ablation.main(["--out", str(tmp_path / "bars.png"), *(f"{n}={tmp_path / n}" for n in ("GS12+Cam12", "GS12"))])
    assert out.stat().st_size > 0
    with pytest.raises(ConfigError, match="unknown sensor set 'GS3'"):
        ablation.read({"GS3": tmp_path / "GS12"})
    with pytest.raises(ConfigError, match="no summary.json"):
        ablation.read({"Cam12": tmp_path})


def test_config_refuses_typos_and_unknown_sensor_sets():
    with pytest.raises(ConfigError, match="matcher.sensor"):
        build_config(InHandConfig, overrides=["matcher.sensor=GS12"])
    with pytest.raises(ConfigError, match="matcher.sensors"):
        build_config(InHandConfig, overrides=["matcher.sensors=GS3"])
    with pytest.raises(ConfigError, match="series"):
        build_config(InHandConfig, overrides=["series=C"])
    with pytest.raises(ConfigError, match="object"):
        build_config(InHandConfig, overrides=["object=teapot"])


def test_series_b_trial_reports_the_table1_layout(tmp_path, monkeypatch):
    monkeypatch.setenv("MANIPGRAPH_CACHE", str(tmp_path))
    """One series-B trial, under mild noise (no lost mask part, exact contact areas): its tip errors, the
    per-object summary against the paper's means, the Table 1 figure."""
    config = build_config(InHandConfig, overrides=[*SMALL, *MILD, "series=B", "object=test_tube", "methods=graph"])
    result = scenario.run_trial(config, 0)
    g = result["methods"]["graph"]
    assert result["object"] == "test_tube" and not g["flipped"]
    assert np.linalg.norm(g["tip_error_m"]) < 0.005
    row = scenario.summarize([result])["graph"]["objects"]["test_tube"]
    assert row["trials"] == 1 and row["flips"] == 0 and row["below_thesis"]
    assert [p.name for p in scenario.figures([result], tmp_path)] == ["errors_scatter.png", "table1.png"]


def test_graph_is_at_least_as_accurate_as_template_under_the_calibrated_noise(tmp_path, monkeypatch):
    """Six fixed handovers under the default (calibrated) mask drop-out: the graph, which starts from the
    template's answer among others and keeps the start its sensor factors explain best, has the smaller summed
    normalised error (Δp / 15 mm + Δω / 15°); and its starts begin with the template's answer."""
    monkeypatch.setenv("MANIPGRAPH_CACHE", str(tmp_path))
    config = build_config(InHandConfig, overrides=SMALL)
    total = {"template": 0.0, "graph": 0.0}
    for seed in range(6):
        ho = world.observe(harness.Trial(config, seed))
        starts, _ = methods.starts(config, ho)
        template = methods.template(config, ho)
        assert starts[0].equals(template, 1e-12) and len(starts) == 1 + config.graph.hypotheses
        for name, T in (("template", template), ("graph", methods.graph(config, ho).G_T_O)):
            total[name] += position_error(ho.G_T_O, T) / 0.015 + rotation_error(ho.G_T_O, T) / np.radians(15.0)
    assert total["graph"] < 0.95 * total["template"]
