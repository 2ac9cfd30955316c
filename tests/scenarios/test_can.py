"""The ``can`` scenario (Tiago GelSight thesis, §4.3): geometry, the seed ICP, the graph, the sweep."""

import json

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from manipgraph import se3
from manipgraph.errors import ConfigError
from manipgraph.estimators import BatchSmoother
from manipgraph.metrics import per_axis_error
from manipgraph.scenarios import harness, registry, runner
from manipgraph.scenarios.can import methods, scenario, world
from manipgraph.scenarios.can.config import CanConfig
from manipgraph.scenarios.can.world import Setup
from manipgraph.scenarios.config import build_config

R = 0.03
NOISELESS = CanConfig(gelsight={"depth_sigma": 1e-9})
W_T_O = world.thesis_transform([0.55, -0.05, 0.86], [2.0, 0.7, 4.0])


def setup(image_error=(0.0,) * 6, support_error=(0.0,) * 6, alpha=0.0, delta=0.0, h=0.0, d=0.031, second=None):
    return Setup(W_T_O, np.array(image_error, float), np.array(support_error, float),
                 np.array(support_error if second is None else second, float), alpha, delta, h, d)


def test_thesis_transform_is_rx_ry_rz_then_translation():
    l_, m, n = 0.3, -0.7, 1.9
    Rx = np.array([[1, 0, 0], [0, np.cos(l_), -np.sin(l_)], [0, np.sin(l_), np.cos(l_)]])
    Ry = np.array([[np.cos(m), 0, np.sin(m)], [0, 1, 0], [-np.sin(m), 0, np.cos(m)]])
    Rz = np.array([[np.cos(n), -np.sin(n), 0], [np.sin(n), np.cos(n), 0], [0, 0, 1]])
    T = world.thesis_transform([0.1, 0.2, 0.3], [l_, m, n])
    np.testing.assert_allclose(T.rotation().matrix(), Rx @ Ry @ Rz, atol=1e-12)
    np.testing.assert_allclose(T.translation(), [0.1, 0.2, 0.3])


@pytest.mark.parametrize("alpha, delta, h, d", [(0.0, 0.0, 0.0, 0.031), (2.5, -1.1, 0.04, 0.0315),
                                                (-0.4, 3.0, -0.05, 0.0301)])
def test_pad_sits_on_the_can_facing_its_axis(alpha, delta, h, d):
    O_T_S = world.pad_on_can(R, alpha, delta, h, d)
    t, Rm = O_T_S.translation(), O_T_S.rotation().matrix()
    normal = np.array([np.cos(delta), np.sin(delta), 0.0])
    np.testing.assert_allclose(t, (2 * R - d) * normal + [0, 0, h], atol=1e-12)  # pressed d − r into the wall
    np.testing.assert_allclose(Rm[:, 2], -normal, atol=1e-12)  # +z into the can
    assert Rm[:, 0] @ [0, 0, 1] == pytest.approx(np.cos(alpha))  # α turns the long side off the axis
    O_T_S2 = world.opposite_pad(O_T_S, R, d)
    np.testing.assert_allclose(O_T_S2.translation(), -(2 * R - d) * normal + [0, 0, h], atol=1e-12)
    np.testing.assert_allclose(O_T_S2.rotation().matrix()[:, 2], normal, atol=1e-12)


def test_gelsight_patch_lies_on_the_support_can_and_its_pad():
    s = setup(support_error=(0.0008, -0.0005, 0.0009, 0.04, -0.03, 0.02), alpha=0.7, delta=1.2, h=0.02, d=0.0312)
    touch = world.observe(NOISELESS, s, harness.Trial(NOISELESS, 0), h=s.h, pads=1).touches[0]
    p_W = se3.transform_points(touch.W_T_S, touch.patch.p_S)
    W_T_SS = W_T_O.compose(world.thesis_transform(s.support_error[:3], s.support_error[3:]))
    can = world.can_model(CanConfig().object)
    assert np.abs(can.sdf(se3.inverse_transform_points(W_T_SS, p_W))).max() < 1e-6  # the yellow can's surface
    # ... which is the true can seen from the true pad pose: the support error is all proprioception's.
    O_T_S = world.pad_on_can(R, s.alpha, s.delta, s.h, s.d)
    assert np.abs(can.sdf(se3.transform_points(O_T_S, touch.patch.p_S))).max() < 1e-6
    assert np.abs(can.sdf(se3.inverse_transform_points(W_T_O, p_W))).mean() > 2e-4  # not at the reported pose
    half = np.array([world.PAD.width, world.PAD.height]) / 2
    assert np.all(np.abs(touch.patch.p_S[:, :2]) <= half + 1e-9)
    assert -touch.patch.p_S[:, 2].min() == pytest.approx(s.d - R, abs=2e-5)  # deepest point: the indentation
    assert len(touch.patch.p_S) > 1000


def test_a_line_contact_gives_no_patch_and_every_method_keeps_the_image():
    s = setup(image_error=(0.003, -0.002, 0.001, 0.05, 0.02, -0.04), d=R)
    obs = world.observe(NOISELESS, s, harness.Trial(NOISELESS, 0), h=0.0, pads=2)
    assert all(t.patch is None for t in obs.touches)
    for estimate in (methods.seed_icp(NOISELESS, obs), methods.graph(NOISELESS, obs, pads=2)):
        assert estimate.equals(obs.W_T_I, 1e-12)


def test_seed_icp_recovers_an_offset_along_the_pad_normal_and_trades_a_tangential_one_for_yaw():
    # Pad at δ = 0: its normal is the can's x axis, observed; y is tangential at the contact.
    e = per_axis_error(W_T_O, methods.seed_icp(NOISELESS, world.observe(NOISELESS, setup((0.002, 0, 0, 0, 0, 0)),
                                                                        harness.Trial(NOISELESS, 0), h=0.0,
                                                                        pads=1)))
    assert abs(e[0]) < 1e-4 and np.all(np.abs(e[3:5]) < 0.01)  # 2 mm along the normal: gone
    e = per_axis_error(W_T_O, methods.seed_icp(NOISELESS, world.observe(NOISELESS, setup((0, 0.002, 0, 0, 0, 0)),
                                                                        harness.Trial(NOISELESS, 0), h=0.0,
                                                                        pads=1)))
    assert abs(e[1]) < 2e-4  # the axis is put back ...
    assert abs(e[5]) > 0.02  # ... but the image had no yaw error and ICP added one (thesis §4.3.3)


# A patch on the rim: from the image pose its points lie nearer the bottom cap than the side wall.
RIM = dict(image_error=(-0.0002, -0.0034, 0.0023, -0.0773, -0.0218, 0.0033),
           support_error=(-0.0001, 0.0002, 0.0005, 0.0456, -0.0216, 0.0149), alpha=1.23, delta=-1.30, h=-0.0499,
           d=0.0319)


def test_graph_does_not_snap_a_rim_patch_onto_the_cap():
    config = CanConfig()
    s = setup(**RIM)
    obs = world.observe(config, s, harness.Trial(config, 3), h=s.h, pads=1)
    icp = per_axis_error(W_T_O, methods.seed_icp(config, obs))
    one_solve = per_axis_error(W_T_O, BatchSmoother("dogleg").solve(
        methods.build_graph(config, obs, 1, world.can_model(CanConfig().object))).pose(X(0)))
    assert np.abs(icp[3:5]).max() > 0.5 and np.abs(one_solve[3:5]).max() > 0.5  # both turn the can over
    e = per_axis_error(W_T_O, methods.graph(config, obs))
    assert np.abs(e[:2]).max() < 5e-4 and np.abs(e[3:5]).max() < 0.03
    assert abs(e[2]) < abs(s.image_error[2])  # the rim also says something about the height


def test_sensor_covariance_is_the_support_error_carried_to_the_pad():
    config = CanConfig()
    O_T_S = world.pad_on_can(R, 0.4, 2.0, 0.03, 0.031)
    rng = np.random.default_rng(0)
    xi = []
    for _ in range(4000):
        E = world.thesis_transform(rng.uniform(-1e-3, 1e-3, 3), rng.uniform(-0.05, 0.05, 3))
        xi.append(se3.logmap(O_T_S.between(E.compose(O_T_S))))  # true pad → reported pad, pad frame
    predicted = methods.sensor_covariance(config, W_T_O, W_T_O.compose(O_T_S))
    np.testing.assert_allclose(np.cov(np.array(xi).T), predicted, atol=0.08 * np.abs(predicted).max())


def test_shared_second_pad_error_keeps_the_finger_geometry():
    s = setup(support_error=(0.0008, -0.0005, 0.0009, 0.04, -0.03, 0.02), second=(0, 0, 0, 0, 0, 0))
    finger = world.opposite_pad(gtsam.Pose3(), R, s.d)
    shared = world.observe(NOISELESS, setup(support_error=s.support_error), harness.Trial(NOISELESS, 0), h=0.0, pads=2).touches
    assert shared[0].W_T_S.between(shared[1].W_T_S).equals(finger, 1e-9)
    independent = world.observe(NOISELESS, s, harness.Trial(NOISELESS, 0), h=0.0, pads=2).touches
    assert not independent[0].W_T_S.between(independent[1].W_T_S).equals(finger, 1e-4)
    both = world.draw(CanConfig(placement={"second_sensor_error": "shared"}), harness.Trial(None, 5))
    own = world.draw(CanConfig(), harness.Trial(None, 5))
    assert both.second_support_error is both.support_error
    np.testing.assert_array_equal(own.support_error, both.support_error)  # the first pad's draw is the same
    assert not np.allclose(own.second_support_error, own.support_error)


def test_height_filter_regrasps_within_the_band():
    config = CanConfig()
    for seed in range(5):
        trial = harness.Trial(config, seed)
        s = world.draw(config, trial)
        touch = scenario.filtered(config, s, trial).touches[0]
        W_T_SS = s.W_T_O.compose(world.thesis_transform(s.support_error[:3], s.support_error[3:]))
        h = W_T_SS.between(touch.W_T_S).translation()[2]
        assert h == pytest.approx(s.h * 0.4, abs=1e-12) and abs(h) <= 0.02


def test_graph_beats_image_and_seed_icp_on_the_same_seeds():
    config = CanConfig(methods=("image", "seed_icp", "graph", "graph_two_gelsight"))
    results = [scenario.run_trial(config, seed) for seed in range(16)]
    mae = {m: np.abs(scenario.errors(results, m)).mean(axis=0) for m in config.methods}
    assert np.all(mae["graph"] < mae["seed_icp"])  # every axis, z and yaw included
    assert np.all(mae["graph"][:2] < mae["image"][:2] / 2) and np.all(mae["graph"][3:5] < mae["image"][3:5] / 1.5)
    assert mae["graph"][2] <= mae["image"][2] * 1.01
    assert np.all(mae["graph_two_gelsight"][[0, 1, 3, 4]] < mae["graph"][[0, 1, 3, 4]])
    # No touch observes the rotation about the axis: every trial keeps the image's yaw up to second order
    # (tilt × yaw ≤ 0.1 × 0.1 rad): on average it is kept, where the thesis's ICP loses it.
    yaw = scenario.errors(results, "graph")[:, 5] - scenario.errors(results, "image")[:, 5]
    assert np.abs(yaw).max() < 0.01
    assert mae["graph"][5] == pytest.approx(mae["image"][5], rel=0.05)
    assert mae["seed_icp"][5] > 1.3 * mae["image"][5]


def test_sweep_through_the_registry_writes_the_summary_and_figures(tmp_path):
    assert registry.get("can") is scenario.SCENARIO
    result = runner.run_sweep("can", trials=2, out=tmp_path, workers=1, progress=False,
                              overrides=["methods=image,seed_icp_height_filter,graph"])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["methods"]) == {"image", "seed_icp_height_filter", "graph"}
    for row in summary["methods"].values():
        assert {"mae_x_m", "mae_y_m", "mae_z_m", "mae_roll_rad", "mae_pitch_rad", "mae_yaw_rad"} <= set(row)
        assert row["trials"] == 2
    assert [p.name for p in result.figures] == ["errors_per_axis.png", "error_by_height.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in result.figures)


def test_config_readings_and_refusals():
    assert build_config(CanConfig, {}, ["image.translation=0.05"]).image.translation == 0.05  # the "5 cm" reading
    assert CanConfig().image.translation == 0.005
    with pytest.raises(ConfigError, match="placement.depth_max"):
        build_config(CanConfig, {}, ["placement.depth_max=0.0295"])
    with pytest.raises(ConfigError, match="methods"):
        build_config(CanConfig, {}, ["methods=image,icp"])
    with pytest.raises(ConfigError, match="unknown config key 'gelsight.pitch'"):
        build_config(CanConfig, {}, ["gelsight.pitch=1e-4"])


def test_a_user_mesh_can_runs_the_experiment_and_a_non_cylinder_is_refused(tmp_path):
    import trimesh

    trimesh.creation.cylinder(radius=30.0, height=100.0, sections=128).export(tmp_path / "can.stl")
    config = build_config(CanConfig, {}, [f"object.path={tmp_path / 'can.stl'}", "object.units=mm",
                                          "object.symmetry=cylinder_z_flip"])
    s = setup(image_error=(0.002, -0.001, 0.001, 0.03, -0.02, 0.02), alpha=0.4, delta=0.9, h=0.01, d=0.0312)
    obs = world.observe(config, s, harness.Trial(config, 0), h=s.h, pads=2)
    assert all(t.patch is not None and len(t.patch.p_S) > 500 for t in obs.touches)
    e = per_axis_error(W_T_O, methods.graph(config, obs, pads=2))
    image = per_axis_error(W_T_O, obs.W_T_I)
    assert np.linalg.norm(e[:2]) < 0.5 * np.linalg.norm(image[:2])  # the patches fix the lateral position
    for bad, match in ((["object=duck"], "not declared so"),
                       (["object=tomato_soup_can", "placement.depth_min=0.029"], "must lie 0–5 mm beyond")):
        bad_config = build_config(CanConfig, {}, bad)
        with pytest.raises(ConfigError, match=match):
            world.observe(bad_config, s, harness.Trial(bad_config, 0), h=s.h, pads=1)
