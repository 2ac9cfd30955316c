"""The ``transparent`` scenario (SilRef): simulation facts, refinement against the paper's method, bad input."""

from __future__ import annotations

import dataclasses
import json

import gtsam
import numpy as np
import pytest
from scipy import ndimage

from manipgraph import se3
from manipgraph.errors import ConfigError, MeasurementError
from manipgraph.records import ContactPoints, SilhouetteMask
from manipgraph.scenarios import harness, registry, runner
from manipgraph.scenarios.config import build_config
from manipgraph.scenarios.transparent import methods, scenario, world
from manipgraph.scenarios.transparent.config import TransparentConfig
from manipgraph.sim import transparent as sim


def scene_of(config: TransparentConfig, seed: int) -> world.Scene:
    return world.build(config, harness.Trial(config, seed).rng)


def test_grasp_contacts_lie_on_the_object_and_the_fingers_hide_part_of_it():
    config = TransparentConfig(masks="exact")
    s = scene_of(config, 0)
    h, pads = world.hand()
    # The measured contacts are the true ones plus noise and the reported hand is biased: the true grasp is exact.
    contacts = sim.grasp(h, pads, s.model, s.W_T_O, contact_tol=config.tactile.contact_tol)
    assert np.abs(s.model.sdf(se3.inverse_transform_points(s.W_T_O, contacts.p_G))).max() < 1e-9
    assert 3 <= len(contacts.pads) <= 13 and len(set(contacts.pads)) == len(contacts.pads)
    assert s.view.occluded.any() and s.view.visible.mask.sum() < s.view.unoccluded.mask.sum()
    np.testing.assert_array_equal(s.detection.mask, s.view.visible.mask)  # exact masks: what the camera sees


def test_transparent_depth_sees_through_the_object_except_near_its_edge():
    from manipgraph.sim.camera import render_depth

    config = TransparentConfig(masks="exact", depth={"sigma": 0.0, "edge_bias": 0.0})
    s = scene_of(config, 1)
    mask = s.view.visible.mask
    opaque = render_depth(harness.raycaster(s.model), s.W_T_C.between(s.W_T_O), s.detection.K, mask.shape)[mask]
    returned = np.abs(s.view.depth[mask] - opaque) < 1e-6
    assert 0.0 < returned.mean() < 0.25  # a few returns of the glass itself: what ICP gets ...
    inner = ndimage.binary_erosion(mask, iterations=config.depth.edge_px, border_value=1)[mask]
    assert not np.any(returned & inner)  # ... only in the band along the silhouette's edge
    assert np.all(s.view.depth[mask][~returned] > opaque[~returned])  # elsewhere: what lies behind the glass


@pytest.mark.parametrize("grow", [2, -2])
def test_a_dilated_mask_reads_the_object_closer_and_an_eroded_one_farther(grow):
    """SilRef §IV-D2: with the silhouette alone, a dilated mask pulls the estimate toward the camera."""
    from manipgraph.sim.masks import corrupt_mask

    config = TransparentConfig(scene="keypose", masks="exact")
    shifts = []
    for seed in range(2):
        s = scene_of(config, seed)
        mask = corrupt_mask(s.view.visible, np.random.default_rng(0), grow_px=grow)
        view = dataclasses.replace(s.views[0], detection=mask, rays=world.thinned_rays(mask, config))
        est = methods.graph(config, dataclasses.replace(s, views=(view,)), s.W_T_O, cue=False).W_T_O
        shifts.append(s.W_T_C.between(est).translation()[2] - s.W_T_C.between(s.W_T_O).translation()[2])
    assert np.all(np.sign(shifts) == -np.sign(grow)), shifts
    assert np.all(np.abs(shifts) > 0.001)


def test_a_sam2_propagation_failure_loses_or_takes_in_the_documented_share_of_the_mask():
    """Loss: the mask keeps 1 - f of its pixels, f in [max/4, max]; leak: it grows; both kinds occur."""
    s = scene_of(TransparentConfig(scene="keypose", masks="exact"), 0)
    area = s.view.visible.mask.sum()
    ratios = np.array([sim.sam2_failure(s.view.visible, np.random.default_rng(k), max_fraction=0.4).mask.sum() / area
                       for k in range(40)])
    lost, leaked = ratios[ratios < 1.0], ratios[ratios > 1.0]
    assert len(lost) + len(leaked) == 40 and 10 <= len(lost) <= 30, ratios
    assert np.all(lost >= 1.0 - 0.4 - 0.02) and np.all(lost <= 1.0 - 0.1 + 0.02), lost
    assert leaked.min() > 1.05, leaked


def test_sam2_failure_rate_and_gross_calibration_errors_reach_the_scenes():
    """``mask.sam2_fail_rate`` = 1 changes the detection far more than the 1-2 px noise does; a gross
    calibration error (``tactile.gross_rate`` = 1) moves the reported hand by centimetres, the bias alone by
    millimetres."""
    def overlap(config, seed):
        s = scene_of(config, seed)
        d, v = s.detection.mask, s.view.visible.mask
        return (d & v).sum() / (d | v).sum(), np.linalg.norm(se3.translation(s.W_T_G_reported))

    base = [overlap(TransparentConfig(mask={"sam2_fail_rate": 0.0}, tactile={"gross_rate": 0.0}), k)
            for k in range(4)]
    failed = [overlap(TransparentConfig(mask={"sam2_fail_rate": 1.0}, tactile={"gross_rate": 1.0}), k)
              for k in range(4)]
    assert np.mean([b[0] for b in base]) - np.mean([f[0] for f in failed]) > 0.1, (base, failed)
    assert max(b[1] for b in base) < 0.025 < np.median([f[1] for f in failed]), (base, failed)


def test_a_silhouette_too_small_for_the_yolo_resolution_is_a_miss():
    s = scene_of(TransparentConfig(masks="exact"), 0)
    tiny = np.zeros_like(s.view.visible.mask)
    tiny[10, 10] = True
    one_pixel = SilhouetteMask(tiny, s.view.visible.K)
    view = dataclasses.replace(s.view, visible=one_pixel, unoccluded=one_pixel)
    assert sim.yolo_like(view, np.random.default_rng(0), scale=4, p_fingers_ignored=0.5) is None
    assert sim.yolo_like(s.view, np.random.default_rng(0), scale=4, p_fingers_ignored=0.5) is not None


def test_keypose_scenes_draw_only_the_containers():
    assert set(TransparentConfig(scene="keypose").object_set) == {"beaker", "glass", "flask"}
    assert len(TransparentConfig().object_set) == 5
    assert TransparentConfig(scene="keypose", objects=("vial",)).object_set == ("vial",)


def test_graph_beats_silref_at_one_centimetre_on_the_same_runs():
    """One image of the sweep (keypose, trial 1 of seed 0: a beaker), the nine starts, both methods: the
    graph must be below 1 cm in ≥ 15 points more runs than SilRef (measured: 9 of 9 against 7 of 9)."""
    config = TransparentConfig(scene="keypose", methods=("silref", "graph"))
    summary = scenario.summarize([scenario.run_trial(config, runner.trial_seed(0, 1))])
    assert summary["graph"]["runs"] == summary["silref"]["runs"] == 9
    assert summary["graph"]["adds_pct_1cm"] >= summary["silref"]["adds_pct_1cm"] + 15.0, summary
    assert summary["graph"]["adds_pct_2cm"] >= summary["silref"]["adds_pct_2cm"], summary


def test_coplanar_parallel_grasp_contacts():
    config = TransparentConfig(tactile={"gripper": "parallel"})
    s = scene_of(config, 2)
    p = s.contacts.p_S
    centred = p - p.mean(axis=0)
    assert np.linalg.svd(centred, compute_uv=False)[2] < 3 * config.tactile.contact_sigma * np.sqrt(len(p))


def test_every_run_has_nine_starts_at_the_papers_magnitudes():
    config = TransparentConfig()
    s = scene_of(config, 3)
    assert len(s.starts) == 9
    for start, (angle, frac) in zip(s.starts, s.start_labels):
        delta = s.W_T_O.between(start)
        assert se3.rotation_angle(se3.rotation(delta)) == pytest.approx(angle, abs=1e-9)
        move = np.linalg.norm(se3.translation(start) - se3.translation(s.W_T_O))
        assert move == pytest.approx(frac * s.size, abs=1e-9)


def test_bad_input_is_refused_with_named_errors():
    config = TransparentConfig(masks="exact")
    s = scene_of(config, 0)
    with pytest.raises(MeasurementError, match="no pixel is set"):
        SilhouetteMask(np.zeros_like(s.view.visible.mask), s.view.visible.K)
    small = SilhouetteMask(s.view.visible.mask[:-8], s.view.visible.K)
    with pytest.raises(MeasurementError, match="detection: mask of shape"):
        dataclasses.replace(s.views[0], detection=small)
    p = s.contacts.p_S.copy()
    p[0, 1] = np.nan
    with pytest.raises(MeasurementError, match="p_S"):
        ContactPoints(p, 0.002)
    with pytest.raises(MeasurementError, match="ContactPoints"):
        dataclasses.replace(s, contacts=p)
    with pytest.raises(ConfigError, match="masks"):
        build_config(TransparentConfig, {}, ["masks=sam"])
    with pytest.raises(ConfigError, match="unknown config key 'graph.sigma'"):
        build_config(TransparentConfig, {}, ["graph.sigma=0.1"])


def test_sweep_writes_the_keys_the_checks_read(tmp_path):
    assert registry.get("transparent") is scenario.SCENARIO
    runner.run_sweep("transparent", trials=1, out=tmp_path, workers=1, progress=False,
                     overrides=["scene=keypose", "methods=icp,graph", "masks=yolo", "mask.yolo_miss_rate=0"])
    summary = json.loads((tmp_path / "summary.json").read_text())
    for m in ("icp", "graph"):
        row = summary["methods"][m]
        assert {"adds_pct_1cm", "adds_pct_2cm", "adds_pct_5cm", "median_ms", "runs"} <= set(row)
        assert row["runs"] == 9
    assert (tmp_path / "adds_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_graph_multistart_keeps_the_lowest_error():
    config = TransparentConfig(scene="keypose")
    s = scene_of(config, 4)
    starts = methods.alternatives(s, s.starts[8], 3)
    assert len(starts) == 3 and not starts[1].equals(starts[0], 1e-6)
    best = methods.graph_multistart(config, s, s.starts[8])
    assert best.error <= min(methods.graph(config, s, x).error for x in starts) + 1e-9
    assert isinstance(best.W_T_O, gtsam.Pose3)
