"""The ``pretouch`` scenario (pre-touch Rubik's cube thesis, ch. 4–5): scans, rectangles, proposals, the trial."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import G, X

from manipgraph import se3
from manipgraph.errors import ConfigError, MeasurementError
from manipgraph.factors import proximity_range
from manipgraph.objects import Box
from manipgraph.scenarios import registry
from manipgraph.scenarios.config import build_config
from manipgraph.scenarios.pretouch import methods, proposals, scenario, world
from manipgraph.scenarios.pretouch.config import PretouchConfig
from manipgraph.sim.raycast import Raycaster
from manipgraph.sim.scans import (
    Rectangle,
    TopImage,
    expected_scans,
    iou,
    perimeter_scan,
    random_rectangles,
    scan_path,
)
from manipgraph.sim.tof import TofSensor

BOX = Box([0.10, 0.08, 0.04], name="test_box")
W_T_BOX = se3.pose(t=[0.0, 0.0, 0.02])  # resting on the table, top face at z = 4 cm
PITCH = 0.002
HEIGHT = 0.07  # scan height: 3 cm above the top face


def box_image() -> TopImage:
    """A 200 × 200 height image (2 mm pixels, centred on the table origin) of the box's top face."""
    g = np.arange(-0.2, 0.2, PITCH) + PITCH / 2
    xx, yy = np.meshgrid(g, g)
    inside = (np.abs(xx) < 0.05) & (np.abs(yy) < 0.04)
    pts = np.column_stack([xx[inside], yy[inside], np.full(inside.sum(), 0.04)])
    return TopImage.from_points(pts, (-0.2, -0.2), PITCH, (200, 200))


def test_perimeter_scan_hits_the_top_face_inside_the_footprint_and_the_table_outside():
    image = box_image()
    np.testing.assert_allclose(image.bounding_rectangle(0.004), [75, 80, 125, 120])  # 10 × 8 cm at 2 mm
    rect = Rectangle(125.0, 100.0, 30.0, 30.0, 0.3)  # centred on the +x edge: half its perimeter over the box
    scan = perimeter_scan(Raycaster(BOX), W_T_BOX, image, rect, HEIGHT, TofSensor(), np.random.default_rng(0),
                          spacing=0.003)
    inside = (np.abs(scan.xy[:, 0]) < 0.05 - 1e-4) & (np.abs(scan.xy[:, 1]) < 0.04 - 1e-4)
    np.testing.assert_array_equal(scan.beams.returned, inside)
    assert 0.3 < inside.mean() < 0.7
    z = scan.points_W[:, 2]
    assert np.abs(z - 0.04).max() < 5e-3 and abs(z.mean() - 0.04) < 1e-3  # 3 cm range, σ = 1 mm
    np.testing.assert_allclose(scan.points_W[:, :2], scan.xy[inside])
    assert scan.table.origin_S.shape[0] == (~inside).sum()
    assert scan.table.max_range == pytest.approx(HEIGHT - 0.005)  # free space down to just above the table
    assert not scan.table.returned.any()


def test_bad_rectangles_and_an_all_miss_scan_are_named_errors():
    image = box_image()
    with pytest.raises(MeasurementError, match="zero area"):
        Rectangle(100.0, 100.0, 0.0, 20.0, 0.0)
    with pytest.raises(MeasurementError, match="finite"):
        Rectangle(np.nan, 100.0, 10.0, 20.0, 0.0)
    with pytest.raises(MeasurementError, match="leaves the 200×200 image"):
        perimeter_scan(Raycaster(BOX), W_T_BOX, image, Rectangle(195.0, 100.0, 30.0, 10.0, 0.0), HEIGHT,
                       TofSensor(), np.random.default_rng(0), spacing=0.003)
    with pytest.raises(MeasurementError, match="all 12 beams of the scan missed"):
        scan_path(Raycaster(BOX), W_T_BOX, np.column_stack([np.full(12, 0.15), np.linspace(-0.1, 0.1, 12)]),
                  HEIGHT, TofSensor(), np.random.default_rng(0))


def test_iou_and_algorithm1_rectangles():
    box = np.array([0.0, 0.0, 40.0, 20.0])
    assert iou(Rectangle(20.0, 10.0, 40.0, 20.0, 0.0), box) == pytest.approx(1.0)
    assert iou(Rectangle(40.0, 10.0, 40.0, 20.0, 0.0), box) == pytest.approx(1.0 / 3.0)  # half overlaps
    assert iou(Rectangle(20.0, 10.0, 40.0, 20.0, np.pi), box) == pytest.approx(1.0)
    rects = random_rectangles(np.random.default_rng(3), box, 50, (200, 200))
    assert all(iou(r, box) >= 0.15 and 0.1 * 800 <= r.area <= 0.5 * 800 + 1e-9 for r in rects)


def test_thesis_icp_recovers_a_rigid_offset_of_a_distinctive_scan():
    pts, _ = BOX.surface_samples(600, seed=1)
    offset = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.02, -0.03, 0.04), np.array([0.004, -0.003, 0.002]))
    T, fitness = methods.thesis_icp(PretouchConfig(), pts[:200], se3.transform_points(offset, pts))
    assert np.linalg.norm(se3.local(T, offset)) < 1e-2
    assert fitness < 1e-5


def _edge_and_face_scans():
    """Predicted scans of the box: a rectangle inside its top face, and one across its +x/+y corner."""
    image, ray, tof = box_image(), Raycaster(BOX), TofSensor()
    face = perimeter_scan(ray, W_T_BOX, image, Rectangle(100.0, 100.0, 36.0, 28.0, 0.0), HEIGHT, tof, None,
                          spacing=0.003)
    corner = perimeter_scan(ray, W_T_BOX, image, Rectangle(124.3, 119.3, 24.0, 24.0, 0.0), HEIGHT, tof, None,
                            spacing=0.003)
    return face, corner


def test_information_rows_equal_the_proximity_factors_linearisation():
    face, corner = _edge_and_face_scans()
    pose = W_T_BOX.retract(np.array([0.01, -0.02, 0.03, 0.004, 0.006, -0.003]))  # some samples inside the box
    for scan in (face, corner):
        hits, free, sigma = proposals.scan_rows_points(scan, 4)
        values = gtsam.Values()
        values.insert(G(0), gtsam.Pose3())
        values.insert(X(0), pose)
        info = np.zeros((6, 6))
        for beams in (b for b in (scan.beams, scan.table) if b is not None):
            f = proximity_range(G(0), X(0), beams, BOX, mount=gtsam.Pose3(), free_samples=4)
            A, _ = f.factor.linearize(values).jacobian()
            info += A[:, 6:].T @ A[:, 6:]
        cov = np.eye(6) * 1e-4
        expected = np.linalg.slogdet(np.eye(6) + 1e-4 * info)[1]
        assert proposals.information_gain(BOX, hits, free, sigma, pose, cov, "mean") == pytest.approx(expected,
                                                                                                      rel=1e-9)


def test_info_prefers_a_scan_across_an_edge_to_one_over_the_flat_face():
    """With height, roll and pitch known and the position uncertain, the corner scan observes what is
    missing; at the mean a flat-face scan has more (redundant) hits, and edges have zero Jacobian rows —
    the criterion must look at the current uncertainty (sigma points), not count hits."""
    face, corner = _edge_and_face_scans()
    assert face.beams.returned.sum() > corner.beams.returned.sum()
    cov = np.diag([1e-6, 1e-6, 0.05 ** 2, 0.01 ** 2, 0.01 ** 2, 1e-8])  # roll, pitch, z known; x, y, yaw not
    gain = {name: proposals.information_gain(BOX, *proposals.scan_rows_points(s, 4), W_T_BOX, cov)
            for name, s in (("face", face), ("corner", corner))}
    assert gain["corner"] > gain["face"] + 1.0
    at_mean = {name: proposals.information_gain(BOX, *proposals.scan_rows_points(s, 4), W_T_BOX, cov, "mean")
               for name, s in (("face", face), ("corner", corner))}
    assert at_mean["corner"] < 1.0  # blind at the mean: the ablation the sigma points fix


def test_learned_scorer_recovers_a_quadratic_and_narf_support_size():
    rng = np.random.default_rng(0)
    F = rng.normal(size=(400, 3))
    y = np.exp(0.5 + F[:, 0] - 0.3 * F[:, 2] ** 2)
    scorer = proposals.LearnedScorer.fit(F, y, ridge=1e-6)
    np.testing.assert_allclose(scorer.predict(F), np.log(y), atol=1e-3)
    box = np.array([0.0, 0.0, 100.0, 50.0])
    assert proposals.support_size(box_image(), box) == pytest.approx(2.0 * np.sqrt(5000 * 0.1 / np.pi))


SMALL = {"objects": ["wallet"], "scans": 2, "methods": ["random", "narf", "learned", "info"],
         "learned": {"train_objects": ["rubiks_cube"], "train_rectangles": 12, "train_trials": 1, "candidates": 20},
         "info": {"candidates": 8}}


def test_one_trial_end_to_end_summary_has_the_checked_outputs():
    config = build_config(PretouchConfig, SMALL)
    result = scenario.run_trial(config, 7)
    summary = scenario.summarize([result])
    for p in ("random", "narf", "learned", "info"):
        for e in ("icp", "graph"):
            row = summary[f"{p}_{e}"]
            assert set(row["mean_error_m_by_object"]) == {"wallet"} and np.isfinite(row["mean_error_m"])
            assert "std_error_m_by_object" in row and row["median_ms"] > 0
        assert len(summary[f"{p}_graph"]["error_m_after_scans"]) == 2
    # the fused graph with the information-driven scans corrects most of the miscalibration
    assert summary["info_graph"]["error_m_after_scans"][-1] < 0.5 * summary["kinect"]["mean_error_m"]


def test_line_protocol_and_config_errors():
    config = build_config(PretouchConfig, {"protocol": "line", "objects": ["coffee_can"]})
    summary = scenario.summarize([scenario.run_trial(config, 1)])
    assert summary["line_icp"]["fitness_m2_by_object"]["coffee_can"] > 0
    assert summary["line_icp"]["matched_fraction_by_object"]["coffee_can"] in (0.0, 1.0)
    with pytest.raises(ConfigError, match="unknown config key 'tof.sigmaa'"):
        build_config(PretouchConfig, {}, ["tof.sigmaa=0.001"])
    with pytest.raises(ConfigError, match="methods"):
        build_config(PretouchConfig, {}, ["methods=random,deep"])
    assert registry.get("pretouch").config_cls is PretouchConfig


def test_batched_predicted_scans_and_gains_equal_one_at_a_time():
    """``info`` scores all candidates in one ray cast and one SDF query; the numbers must be those of
    predicting and scoring each candidate alone (same choice, only faster)."""
    image, ray, tof = box_image(), Raycaster(BOX), TofSensor()
    rects = [Rectangle(100.0, 100.0, 36.0, 28.0, 0.0), Rectangle(124.3, 119.3, 24.0, 24.0, 0.0),
             Rectangle(126.0, 90.0, 30.0, 16.0, 0.7), Rectangle(170.0, 170.0, 10.0, 10.0, 0.0)]  # the last misses
    paths = [image.to_table(r.perimeter(1.5)) for r in rects]
    batched = expected_scans(ray, W_T_BOX, paths, HEIGHT, tof)
    assert batched[-1] is None
    cov = np.diag([1e-4, 2e-4, 3e-2, 1e-4, 2e-4, 3e-5])
    pose = W_T_BOX.retract(np.array([0.01, -0.02, 0.03, 0.004, 0.006, -0.003]))
    rows = []
    for xy, scan in zip(paths[:-1], batched[:-1]):
        alone = scan_path(ray, W_T_BOX, xy, HEIGHT, tof, None)
        np.testing.assert_array_equal(scan.points_W, alone.points_W)
        assert (scan.table is None) == (alone.table is None)
        if scan.table is not None:
            np.testing.assert_array_equal(scan.table.origin_S, alone.table.origin_S)
        rows.append(proposals.scan_rows_points(scan, 4))
    gains = proposals.information_gains(BOX, [(h, f) for h, f, _ in rows], rows[0][2], pose, cov)
    for gain, (h, f, s) in zip(gains, rows):
        assert gain == pytest.approx(proposals.information_gain(BOX, h, f, s, pose, cov), rel=1e-12)
    assert len(set(np.round(gains, 6))) == 3


def test_multistart_escapes_the_clock_rims_local_minimum():
    """From the Kinect pose alone Levenberg–Marquardt settles in a tilted local minimum of the clock's 6 mm
    rim; the multi-start keeps a solution of no higher cost, and on these seeded scans a lower error."""
    config = PretouchConfig()
    one = build_config(PretouchConfig, {}, ["graph.starts=0"])
    rng = np.random.default_rng([5, 1])
    w = world.build(config, "clock", rng)
    multi, single = methods.ScanGraph(config, w), methods.ScanGraph(one, w)
    errors = []
    for rect in proposals.random_proposals(config, w, rng, 4):
        scan = world.scan_rectangle(config, w, rect, rng)
        a, b = single.solve([scan]), multi.solve([scan])
        assert b.report().solver["final_error"] <= a.report().solver["final_error"] + 1e-9
        errors.append((w.alignment_error(a.pose(methods.C(0))), w.alignment_error(b.pose(methods.C(0)))))
    errors = np.array(errors)
    assert errors[:, 1].mean() < 0.7 * errors[:, 0].mean()


def test_shipped_scorer_is_the_default_configurations():
    """The shipped scorer was trained on the default settings (6 objects × 1,000 rectangles); a change of a
    setting the labels depend on retrains instead of silently using it."""
    config = PretouchConfig()
    with np.load(proposals.SHIPPED) as z:
        assert str(z["fingerprint"]) == proposals.fingerprint(config)
    scorer = proposals.trained_scorer(config)
    assert scorer.n_labels == len(config.learned.train_objects) * config.learned.train_rectangles
    assert proposals.fingerprint(build_config(PretouchConfig, {}, ["icp.band=0.01"])) != proposals.fingerprint(config)
    f = proposals.features(box_image(), np.array([75.0, 80.0, 125.0, 120.0]), Rectangle(125.0, 100.0, 30.0, 30.0, 0.3),
                           0.004)
    assert f.shape == (len(proposals.FEATURES),) and np.all(np.isfinite(f))


def test_a_flat_object_sunk_into_the_believed_table_is_still_segmented():
    """Seed 41 draws a downward miscalibration that puts the whole wallet's cloud below the 4 mm segmentation
    height of the believed table; the world segments at the cloud's lowest point instead, and the object's
    bounding rectangle still covers where its pixels are."""
    config = PretouchConfig()
    w = world.build(config, "wallet", np.random.default_rng(41))
    assert w.K_W[:, 2].max() <= config.image.min_height  # the sunk cloud: the case this covers
    mask = w.image.object_mask(config.image.min_height)
    v, u = np.nonzero(mask)
    assert mask.sum() > 20
    assert w.box[0] <= u.min() and w.box[2] >= u.max() + 1 and w.box[1] <= v.min() and w.box[3] >= v.max() + 1


def test_kinect_icp_restarts_and_ray_noise_fix_the_wallets_kinect_pose():
    """Trial 4 of seed 0, the wallet's world.  Point-to-surface ICP of its Kinect cloud from the detector's start
    slides to the other side of the 4 mm flap (~2 cm off, far outside its own covariance); restarted from ±1σ,
    ±2σ of the detector's error along each axis it keeps the right fit, still 0.019 rad off (point-to-surface
    is biased under the depth image's noise along rays); refined under the ray noise model it is within its
    own covariance."""
    from manipgraph.scenarios import harness
    from manipgraph.scenarios.runner import trial_seed

    errors = {}
    for noise, restarts in (("surface", ()), ("surface", (1.0, 2.0)), ("ray", (1.0, 2.0))):
        config = PretouchConfig(kinect={"icp_noise": noise, "icp_restarts": restarts})
        trial = harness.Trial(config, trial_seed(0, 4))
        w = world.build(config, "wallet", trial.rng("world", scenario.objects_of(config).index("wallet")))
        e = gtsam.Pose3.Logmap(w.kinect_pose.M_T_O.between(w.W_T_C.between(w.W_T_O)))
        errors[noise, restarts] = (float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:])),
                                   float(e @ np.linalg.solve(w.kinect_pose.covariance, e)))
    one, restarted, ray = errors.values()
    assert one[1] > 0.01 and one[2] > 1e3, errors
    assert restarted[1] < 0.002 and restarted[0] > 0.015 and restarted[2] > 50, errors
    assert ray[1] < 0.002 and ray[0] < 0.01 and ray[2] < 20, errors
