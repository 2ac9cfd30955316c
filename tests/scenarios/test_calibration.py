"""The ``calibration`` scenario (RGB-D/proximity thesis, §4.1, Algorithm 1, Table 4.1)."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import C, X

from manipgraph import se3
from manipgraph.errors import ConfigError, MeasurementError
from manipgraph.factors.vision import VisibleSurface
from manipgraph.scenarios import harness, registry
from manipgraph.scenarios.calibration import world
from manipgraph.scenarios.calibration.config import CalibrationConfig
from manipgraph.scenarios.calibration.methods import (
    contact_center,
    orientation_detection,
    rigid_fit,
    seed_correction,
    seed_translation_svd,
    translation_update,
    visible_area_centroid,
)
from manipgraph.scenarios.calibration.scenario import SCENARIO, matcher, run_trial
from manipgraph.scenarios.config import build_config

H = 0.0125
EXACT_TOUCH = {"errors": {"centering_step": 0.0, "ir_sigma": 1e-12, "encoder_sigma": 0.0, "arm_sigma": 0.0,
                          "contact_offset_max": 0.0}}


def _random_rotation(rng):
    return se3.rotation(se3.random_pose(rng))


# ----------------------------------------------------------------------------- geometry
def test_seen_centroid_is_biased_toward_the_visible_faces():
    config = CalibrationConfig()
    scene = world.sample_scene(config, harness.Trial(config, 3))
    for i, W_T_O in enumerate(scene.W_T_O):
        com_W = scene.W_T_C.transformFrom(world.see(config, scene, i, harness.Trial(config, 3)).centroid.p_C)
        bias_O = W_T_O.transformTo(com_W)
        cam_O = W_T_O.transformTo(scene.W_T_C.translation())
        # toward every face the camera sees (camera beyond the face plane), away from none it does not
        seen = np.abs(cam_O) > H
        assert np.all(np.sign(bias_O[seen]) == np.sign(cam_O[seen]))
        assert np.all(np.abs(bias_O[~seen]) < 1e-3)
        assert 0.003 < np.linalg.norm(bias_O) < 0.0125  # at most three faces: within half an edge


def test_visible_area_centroid_matches_the_visible_surface_model_better_than_the_plain_com():
    config = CalibrationConfig.model_validate({"errors": {"depth_sigma_1m": 1e-9}})
    model = VisibleSurface(world.cube_model(CalibrationConfig().object), 20000, 0, "truth")
    plain, area = [], []
    for seed in range(2):
        scene = world.sample_scene(config, harness.Trial(config, seed))
        for i in range(config.scene.n_cubes):
            p_C = world.see(config, scene, i, harness.Trial(config, seed)).p_C
            pred = model.predict_centroid(scene.W_T_C, scene.W_T_O[i], (C(0), X(0)), False)[0]
            plain.append(np.linalg.norm(p_C.mean(axis=0) - pred))
            area.append(np.linalg.norm(visible_area_centroid(p_C) - pred))
    assert np.mean(area) < 0.6 * np.mean(plain)
    with pytest.raises(MeasurementError, match="p_C"):
        visible_area_centroid(np.zeros((3, 3)))


def test_algorithm_1_centroid_of_four_exact_contacts_is_the_cube_centre():
    config = CalibrationConfig.model_validate(EXACT_TOUCH)
    scene = world.sample_scene(config, harness.Trial(config, 5))
    for i, W_T_O in enumerate(scene.W_T_O):
        touch = world.touch(config, scene, i, harness.Trial(config, 5))
        c = se3.translation(W_T_O)
        P = touch.P_W
        # P0, P1 on the −x/+x faces, P2, P3 on the −y/+y faces, at the height of the centre
        np.testing.assert_allclose(np.abs(P[:2, 0] - c[0]), H, atol=2e-4)  # placement yaw ≤ a few mrad
        np.testing.assert_allclose(np.abs(P[2:, 1] - c[1]), H, atol=2e-4)
        np.testing.assert_allclose(P[:, 2], c[2], atol=1e-9)
        np.testing.assert_allclose(touch.centroid.p_W, c, atol=1e-9)
        np.testing.assert_allclose(contact_center(P, H), c, atol=1e-9)


def test_algorithm_1_com_carries_half_of_each_closings_offset_along_the_face():
    config = CalibrationConfig.model_validate({"errors": {**EXACT_TOUCH["errors"], "contact_offset_max": H,
                                                          "placement_yaw_sigma": 0.0}})
    scene = world.sample_scene(config, harness.Trial(config, 7))
    touch = world.touch(config, scene, 0, harness.Trial(config, 7))
    c = scene.centers_W[0]
    P = touch.P_W
    offsets = np.array([P[2, 0] - c[0], P[0, 1] - c[1]])  # where along the face each closing landed
    assert np.all(np.abs(offsets) <= H) and np.any(np.abs(offsets) > 1e-4)
    np.testing.assert_allclose(touch.centroid.p_W[:2] - c[:2], offsets / 2.0, atol=1e-9)
    np.testing.assert_allclose(contact_center(P, H), c, atol=1e-9)  # what the contacts observe is exact


def test_the_extrinsic_prior_covers_the_drawn_calibration_errors():
    config = CalibrationConfig()
    nees = []
    for seed in range(1500):
        scene = world.sample_scene(config, harness.Trial(config, seed))
        xi = se3.local(scene.W_T_C_believed, scene.W_T_C)
        P = world.extrinsic_prior_covariance(config, scene.W_T_C_believed)
        nees.append(xi @ np.linalg.solve(P, xi))
    assert abs(np.mean(nees) - 6.0) < 0.6  # second moments of the error model, to first order in the angle
    shift = [np.mean(np.linalg.norm(se3.transform_points(s.W_T_C_believed.compose(s.W_T_C.inverse()), s.centers_W)
                                    - s.centers_W, axis=1)) for s in map(lambda k: world.sample_scene(config, harness.Trial(config, k)),
                                                                          range(200))]
    assert 0.025 < np.mean(shift) < 0.045  # the thesis's "typical scene offset of 3cm" at the cubes


def test_orientation_detection_resolves_the_cube_symmetry_with_the_believed_camera():
    config = CalibrationConfig()
    scene = world.sample_scene(config, harness.Trial(config, 2))
    for i in range(2):
        view = world.see(config, scene, i, harness.Trial(config, 2))
        det = orientation_detection(matcher(config.object, 1, 5000), view.p_C, 0.0016,
                                    se3.rotation(scene.W_T_C_believed),
                                    np.radians(20.0))
        R_true = se3.rotation(scene.W_T_C.between(scene.W_T_O[i]))
        assert se3.rotation_angle(R_true.T @ se3.rotation(det.C_T_O)) < np.radians(5.0)
        assert np.all(np.diag(det.covariance)[3:] >= 0.99)  # the position is left to the centroid
    # a believed camera 90° off about the optical axis puts every equivalent far from the robot axes: no match
    turned = se3.rotation(scene.W_T_C_believed) @ se3.rotation(gtsam.Pose3(gtsam.Rot3.Rz(np.radians(45)), np.zeros(3)))
    assert orientation_detection(matcher(config.object, 1, 5000), view.p_C, 0.0016, turned, np.radians(20.0)) is None


# ----------------------------------------------------------------------------- the thesis's update
def test_rigid_fit_recovers_an_exact_rigid_transform_from_noise_free_points(rng):
    for _ in range(5):
        R, t = _random_rotation(rng), rng.normal(0, 0.1, 3)
        C_o = rng.uniform(-0.2, 0.2, (int(rng.integers(3, 7)), 3))
        T = rigid_fit(C_o, C_o @ R.T + t)
        np.testing.assert_allclose(se3.rotation(T), R, atol=1e-10)
        np.testing.assert_allclose(se3.translation(T), t, atol=1e-10)


def test_rigid_fit_never_returns_a_reflection_and_refuses_collinear_points(rng):
    C_o = rng.uniform(-0.1, 0.1, (4, 3))
    T = rigid_fit(C_o, C_o * np.array([1.0, 1.0, -1.0]))  # a mirror image: the best rotation, not the mirror
    assert np.linalg.det(se3.rotation(T)) == pytest.approx(1.0)
    line = np.outer(np.arange(3.0), [0.1, 0.0, 0.0])
    with pytest.raises(MeasurementError, match="collinear"):
        rigid_fit(line, line + 0.01)
    with pytest.raises(MeasurementError, match="at least 3"):
        rigid_fit(C_o[:2], C_o[:2])


def test_translation_update_of_one_and_two_cubes_is_the_average_difference():
    C_o = np.array([[0.6, 0.1, 0.02], [0.7, -0.1, 0.01]])
    C_f = C_o + np.array([[0.03, -0.01, 0.005], [0.01, 0.01, -0.005]])
    np.testing.assert_allclose(se3.translation(translation_update(C_o[:1], C_f[:1])), [0.03, -0.01, 0.005])
    T = seed_correction(C_o, C_f)
    np.testing.assert_allclose(se3.translation(T), [0.02, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(se3.rotation(T), np.eye(3))
    assert seed_correction(np.zeros((0, 3)), np.zeros((0, 3))).equals(gtsam.Pose3(), 0.0)


def test_seed_update_corrects_the_extrinsic_exactly_from_three_unbiased_centroids(rng):
    W_T_C = se3.look_at([1.3, 0.4, 0.65], [0.65, 0.0, 0.0])
    believed = se3.expmap(np.r_[np.radians(10.0) * np.array([0.3, -0.5, 0.8]), 0.02, -0.01, 0.02]).compose(W_T_C)
    centers = np.array([[0.6, 0.05, H], [0.7, -0.08, H], [0.55, -0.1, H], [0.75, 0.1, H]])
    p_C = se3.transform_points(W_T_C.inverse(), centers)
    one = seed_translation_svd(believed, p_C[:1], centers[:1])
    np.testing.assert_allclose(one.transformFrom(p_C[0]), centers[0], atol=1e-12)  # the touched cube lands
    three = seed_translation_svd(believed, p_C[:3], centers[:3])
    assert three.equals(W_T_C, 1e-9)


# ----------------------------------------------------------------------------- the scenario
@pytest.fixture(scope="module")
def trials():
    config = CalibrationConfig()
    return [run_trial(config, seed) for seed in range(3)]


def test_graph_beats_the_seed_method_on_the_same_seeds(trials):
    seed = np.array([t["methods"]["seed_translation_svd"]["offset_m"] for t in trials])
    graph = np.array([t["methods"]["graph"]["offset_m"] for t in trials])
    assert seed.shape == graph.shape == (3, 6)
    assert np.all(graph[:, 1:].mean(axis=0) < 0.6 * seed[:, 1:].mean(axis=0))
    assert np.all(graph[:, 3:] < 0.004)  # few mm once three cubes are touched
    assert seed[:, 0].mean() > 0.02  # the uncorrected camera is centimetres off
    nees = np.array([t["methods"]["graph"]["nees"] for t in trials])
    assert np.all(np.isfinite(nees)) and nees.mean() < 20.0


def test_summary_and_figure_follow_the_scenario_protocol(trials, tmp_path):
    assert registry.get("calibration") is SCENARIO
    summary = SCENARIO.summarize(trials)
    assert set(summary) == {"thesis_table_4_1", "seed_translation_svd", "graph"}
    for m in ("seed_translation_svd", "graph"):
        assert len(summary[m]["offset_cm_by_cubes"]) == 6
        assert summary[m]["offset_cm_3"] == pytest.approx(summary[m]["offset_cm_by_cubes"][3])
    assert len(summary["graph"]["nees_by_cubes"]) == 6 and summary["graph"]["anees_bounds"][0] < 6.0
    [png] = SCENARIO.figures(trials, tmp_path)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_config_rejects_unknown_methods_and_impossible_layouts():
    with pytest.raises(ConfigError, match="methods"):
        build_config(CalibrationConfig, {}, ["methods=seed_translation_svd,icp"])
    config = build_config(CalibrationConfig, {}, ["scene.n_cubes=8", "scene.area_half=0.05"])
    with pytest.raises(ConfigError, match="area_half"):
        world.sample_scene(config, harness.Trial(config, 0))


def test_a_user_mesh_cube_is_seen_and_touched_like_the_catalogue_cube(tmp_path):
    import trimesh

    trimesh.creation.box(extents=[25.0, 25.0, 25.0]).export(tmp_path / "cube.obj")
    config = build_config(CalibrationConfig, {}, [f"object.path={tmp_path / 'cube.obj'}", "object.units=mm",
                                                  "object.symmetry=cube"])
    reference = CalibrationConfig()
    scene = world.sample_scene(config, harness.Trial(config, 0))
    own = world.see(config, scene, 0, harness.Trial(config, 0))
    ref = world.see(reference, scene, 0, harness.Trial(reference, 0))
    np.testing.assert_allclose(own.centroid.p_C, ref.centroid.p_C, atol=2e-4)
    np.testing.assert_allclose(world.touch(config, scene, 0, harness.Trial(config, 0)).centroid.p_W,
                               world.touch(reference, scene, 0, harness.Trial(reference, 0)).centroid.p_W, atol=1e-9)
    bad = build_config(CalibrationConfig, {}, ["object=tomato_soup_can"])
    with pytest.raises(ConfigError, match="24 rotations of a cube"):
        world.sample_scene(bad, harness.Trial(bad, 0))
