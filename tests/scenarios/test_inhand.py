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
#: Without a start prior: a boundary offset that excuses every silhouette row at a close fit leaves the slide along
#: the tube to the pads alone (a singular covariance), so these refine with the lost-disc component only.
NO_START_PRIOR = ["graph.boundary_px=0"]


def test_graph_recovers_a_flipped_test_tube_from_its_top_k():
    """The thesis's ×¹ failure: a test tube estimated upside down.  Given the flipped pose first and a rough
    correct one second, the graph picks the correct one by whitened error and refines it — when the masks keep
    the tube's ends (no lost part: a lost end leaves the flip unobservable) and the two starts are equally
    probable a priori (``graph.matcher_prior`` 0.5: the likelihood alone decides)."""
    config = build_config(InHandConfig, overrides=[*MILD, *NO_START_PRIOR, "graph.matcher_prior=0.5"])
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
    start near the truth whose refinement lands on the truth; a flip is its own inverse and keeps the tube between
    the pads.  Which of the two ends the graph then *chooses* is not asserted: here the two solutions' sensor
    errors differ by 0.01–0.07 whitened units, either sign over noise draws (docs/scenarios/inhand.md,
    Diagnosis), which is why ``graph.flip_starts`` is off by default."""
    config = build_config(InHandConfig, overrides=[*MILD, *NO_START_PRIOR, "graph.matcher_prior=0.5"])
    model, rig = objects.get("test_tube"), world.config_rig(config)
    params = np.array([-0.5, -0.012, 0.002, 7e-4])
    ho = world.handover(harness.Trial(config, 9), TUBE, params)
    flipped = TUBE.family.pose(params * [1, -1, -1, 1] + [np.pi + np.radians(3.0), 0.002, 0, 0], rig)
    back = methods.flip(flipped, TUBE)
    assert scenario.tip_errors(TUBE, ho.G_T_O, flipped)["flipped"]
    assert not scenario.tip_errors(TUBE, ho.G_T_O, back)["flipped"] and position_error(ho.G_T_O, back) < 0.01
    assert methods.flip(back, TUBE).equals(flipped, 1e-9)
    G_T_O, _, _, _ = methods.best_start(config, ho, model, rig, [back])
    assert position_error(ho.G_T_O, G_T_O) < 0.003
    assert not scenario.tip_errors(TUBE, ho.G_T_O, G_T_O)["flipped"]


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
    """One series-A trial (the fingers not occluding: with them the cubes' hidden parts cost this small PCA
    matcher the case) and its summary, with the per-category block."""
    monkeypatch.setenv("MANIPGRAPH_CACHE", str(tmp_path))
    config = build_config(InHandConfig, overrides=[*SMALL, "camera.occlude=false"])
    result = scenario.run_trial(config, 0)
    assert result["category"] == "I" and result["hidden_px"] == {c: 0 for c in result["visible_px"]}
    assert list(result["methods"]) == ["template", "graph"]
    g = result["methods"]["graph"]
    assert g["position_error_m"] < scenario.SUCCESS_POSITION and g["rotation_error_rad"] < scenario.SUCCESS_ROTATION
    assert g["nees"] >= 0 and list(tmp_path.glob("templates/*.npz"))
    summary = scenario.summarize([result])
    for m in ("template", "graph"):
        assert {"success_rate", "success_rate_symmetric", "median_position_error_m", "median_rotation_error_rad",
                "median_ms", "trials", "categories"} <= set(summary[m])
        assert summary[m]["categories"]["I"]["trials"] == 1 and summary[m]["categories"]["II"]["trials"] == 0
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


def test_finger_box_entry_is_the_slab_distance():
    """Closed form: a unit ray along a box axis enters at (distance to the centre − half extent); a ray from
    inside enters at 0; a ray pointing away or passing beside the box never enters."""
    box = templates.FingerBox("b", np.eye(3), np.array([0.0, 1.0]), np.zeros((2, 3)), np.array([0.01, 0.02, 0.03]))
    o = np.array([0.0, 0.0, -0.1])
    d = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(box.at(0.5).entry(o, d), [0.07, np.inf, np.inf])
    assert box.at(0.5).entry(np.zeros(3), d[:1])[0] == 0.0
    side = np.array([0.0, 0.05, -0.1])  # beside the box (|y| > 0.02) on a ray parallel to z
    assert np.isinf(box.at(0.5).entry(side, d[:1])[0])


def test_finger_pads_boxes_face_the_gel_surfaces_over_the_stroke():
    """The occluder boxes come from the same kinematics as the GelSight pads: at every opening the ray from
    the grasp centre to a gel's origin enters that finger's pad box exactly at the gel (its inner face)."""
    rig = world.config_rig(InHandConfig())
    boxes = {b.name: b for b in rig.fingers}
    assert set(boxes) == set(templates.OCCLUDER_LINKS)
    for gap in (0.006, 0.016, 0.05):
        c = rig.grasp_centre(gap)
        for pad, side in zip(rig.pads, ("left", "right"), strict=True):
            o = se3.translation(pad.G_T_S(gap))
            d = (o - c) / np.linalg.norm(o - c)
            t = boxes[f"{side}_inner_finger_pad"].at(gap).entry(c, d[None])[0]
            assert t == pytest.approx(np.linalg.norm(o - c), abs=1e-6)


def test_a_finger_hides_an_object_behind_it_from_one_camera_grasp_category_ii():
    """A 5 mm sphere on camera 1's ray through the left pad box's centre, beyond the pad: camera 1's mask loses
    it (it is there without the fingers), camera 2 sees it past the finger — one camera does not see it, category
    II."""
    config = InHandConfig()
    rig, gap = world.config_rig(config), 0.02
    cam1, cam2 = (c.scaled(config.camera.observed_factor) for c in rig.cameras)
    o1 = se3.translation(cam1.G_T_C)
    pad = {b.name: b for b in rig.fingers}["left_inner_finger_pad"]
    behind = o1 + 1.4 * (pad.centre(gap) - o1)
    rc, G_T_O = templates.Raycaster(objects.primitives.Sphere(0.005)), se3.pose(t=behind)
    bare = templates.camera_mask(rc, rig, cam1, G_T_O, gap)
    hidden = templates.camera_mask(rc, rig, cam1, G_T_O, gap, occlude=True)
    other = templates.camera_mask(rc, rig, cam2, G_T_O, gap, occlude=True)
    assert bare.sum() > 20 and not hidden.any()
    assert other.sum() == templates.camera_mask(rc, rig, cam2, G_T_O, gap).sum() > 20
    visible = {cam1.name: int(hidden.sum()), cam2.name: int(other.sum())}
    assert world.grasp_category(visible, 1) == "II"


def test_masks_lose_exactly_what_the_fingers_hide_and_a_centred_tube_is_category_i():
    """The two-cube object's cubes reach past the pads: its handover masks are the bare masks less the pixels
    whose ray enters a finger box before the object; a test tube centred between the pads keeps both views
    (category I) and loses at most its pressed-in rim to the pads."""
    config = build_config(InHandConfig, overrides=MILD)
    rig = world.config_rig(config)
    sub = world.SUBJECTS["two_cubes_handle"]
    params = np.array([0.0, 0.0, 0.0, 5e-4])
    G_T_O, gap = sub.family.pose(params, rig), sub.family.gap(params)
    ho = world.handover(harness.Trial(config, 0), sub, params)
    rc = harness.raycaster(objects.get(sub.name))
    assert sum(ho.hidden_px.values()) > 100
    for c in rig.cameras:
        cam = c.scaled(config.camera.observed_factor)
        bare = templates.camera_mask(rc, rig, cam, G_T_O, gap)
        seen = templates.camera_mask(rc, rig, cam, G_T_O, gap, occlude=True)
        assert not (seen & ~bare).any() and ho.visible_px[cam.name] == seen.sum()
        d_C = templates.pixel_rays(cam.K, cam.shape).reshape(-1, 3)
        t, hit, _ = rc.cast(cam.G_T_C.between(G_T_O), np.zeros_like(d_C), d_C)
        d_G = se3.rotate_vectors(cam.G_T_C, d_C)
        first = np.min([b.at(gap).entry(se3.translation(cam.G_T_C), d_G) for b in rig.fingers], axis=0)
        np.testing.assert_array_equal((bare & ~seen).ravel(), hit & (first < t))
    tube = world.handover(harness.Trial(config, 0), TUBE, params)
    assert tube.category == "I"  # centred: both cameras see it
    assert min(tube.visible_px.values()) >= config.camera.category_min_pixels
    assert all(h <= 0.05 * v for h, v in zip(tube.hidden_px.values(), tube.visible_px.values(), strict=True))


def test_graph_silhouettes_excuse_what_the_fingers_hide():
    """The two-cube object's cubes reach behind the fingers: with ``graph.occluders`` the silhouette factors know
    the finger boxes (at the measured opening, in each camera's frame), so at the true pose of a mask that lost
    only what the fingers hide the samples behind them are no longer charged — each camera's silhouette error
    falls to a fraction of what it is with the option off."""
    sub, params = world.SUBJECTS["two_cubes_handle"], np.array([0.0, 0.0, 0.0, 5e-4])
    err = {}
    for on in (True, False):
        config = build_config(InHandConfig, overrides=[*MILD, "mask_noise.grow_px=0", f"graph.occluders={on}"])
        ho = world.handover(harness.Trial(config, 0), sub, params)
        assert min(ho.hidden_px.values()) > 100
        g = methods.build_graph(config, ho, objects.get(sub.name), world.config_rig(config), ho.G_T_O)
        err[on] = np.array([f.factor.error(g.initial()) for f in g.factors if f.family == "silhouette"])
    assert len(err[True]) == 2 and np.all(err[True] < 0.25 * err[False])


def test_defaults_are_the_fault_aware_silhouettes_sized_by_the_calibrated_mask_noise():
    """A user who changes nothing gets the fault-aware model, its boundary offset the segmentation's calibrated
    reach and its lost disc the calibrated drop-out's size; the switch off is both counts at 0."""
    config = InHandConfig()
    g, n = config.graph, config.mask_noise
    assert g.mask_faults == 1 and g.boundary_px == n.grow_px == g.fault_margin_px
    assert g.fault_radius == n.dropout_fraction and 0.0 < g.fault_prior < 1.0
    off = build_config(InHandConfig, overrides=["graph.mask_faults=0", "graph.boundary_px=0"])
    assert (off.graph.mask_faults, off.graph.boundary_px) == (0, 0)
