"""Vision pose and vision centroid factors: exactness, visible-side bias, Jacobians, χ² consistency, bad input."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import C, X

import manipgraph as mg
from manipgraph import se3
from manipgraph.errors import FactorError, MeasurementError, ModelError
from manipgraph.factors.vision import (
    VisibleSurface,
    camera_in_object,
    vision_centroid,
    vision_pose,
    vision_pose_known,
)
from manipgraph.records import CentroidObservation, PoseDetection
from manipgraph.testing import check_jacobians_random

CUBE_EDGE = 0.025


@pytest.fixture(scope="module")
def cube():
    return mg.objects.get("calibration_cube")


def _values(W_T_C, W_T_O):
    v = gtsam.Values()
    v.insert(C(0), W_T_C)
    v.insert(X(0), W_T_O)
    return v


def _random_spd(rng, dim, scale):
    A = rng.normal(size=(dim, dim))
    return scale**2 * (A @ A.T / dim + 0.2 * np.eye(dim))


def _chi2_mean(rng, trials, draw):
    """Mean of 2·error (the whitened χ²) over ``trials`` draws of (factor, values at the truth)."""
    return np.mean([2.0 * f.error(v) for f, v in (draw(rng) for _ in range(trials))])


def test_look_at_points_the_optical_axis_at_the_target():
    W_T_C = se3.look_at([0.4, -0.2, 0.5], [0.0, 0.1, 0.0])
    z = se3.rotation(W_T_C)[:, 2]
    assert np.allclose(z, np.array([-0.4, 0.3, -0.5]) / np.linalg.norm([-0.4, 0.3, -0.5]))
    assert se3.rotation(W_T_C)[2, 0] == pytest.approx(0.0, abs=1e-12)  # image x is horizontal
    behind = np.array([0.8, -0.5, 1.0])  # eye + (eye − target)
    assert W_T_C.transformTo(behind)[2] < 0 < W_T_C.transformTo(np.array([0.0, 0.1, 0.0]))[2]
    with pytest.raises(MeasurementError, match="up is parallel"):
        se3.look_at([0, 0, 1], [0, 0, 0])


# ------------------------------------------------------------------ vision pose
def test_vision_pose_is_the_exact_between_factor(rng):
    W_T_C, W_T_O = se3.random_pose(rng), se3.random_pose(rng)
    det = PoseDetection(C_T_O=W_T_C.between(W_T_O), covariance=_random_spd(rng, 6, 0.01))
    f = vision_pose(C(0), X(0), det)
    assert f.family == "vision_pose" and isinstance(f.factor, gtsam.BetweenFactorPose3)
    assert f.keys == (C(0), X(0))
    assert f.factor.error(_values(W_T_C, W_T_O)) == pytest.approx(0.0, abs=1e-18)
    assert np.allclose(f.factor.noiseModel().covariance(), det.covariance)
    assert isinstance(vision_pose(C(0), X(0), det, robust="cauchy").factor.noiseModel(), gtsam.noiseModel.Robust)


def test_a_known_extrinsic_is_the_between_factor_with_the_camera_held(rng):
    """Same error and the same X-block of the linearisation as vision_pose with C fixed at W_T_C."""
    W_T_C, W_T_O = se3.random_pose(rng), se3.random_pose(rng)
    det = PoseDetection(C_T_O=se3.perturb(W_T_C.between(W_T_O), 1e-4 * np.eye(6), rng),
                        covariance=_random_spd(rng, 6, 0.01))
    known, free = vision_pose_known(X(0), W_T_C, det), vision_pose(C(0), X(0), det)
    assert known.family == "vision_pose" and known.keys == (X(0),)
    for _ in range(3):
        values = _values(W_T_C, se3.perturb(W_T_O, 1e-2 * np.eye(6), rng))
        assert known.factor.error(values) == pytest.approx(free.factor.error(values), rel=1e-9)
        A_known = known.factor.linearize(values).jacobian()[0]
        A_free = free.factor.linearize(values).jacobian()[0][:, 6:]  # the X columns
        assert np.allclose(A_known, A_free, atol=1e-9)
    with pytest.raises(FactorError, match="W_T_C must be a gtsam.Pose3"):
        vision_pose_known(X(0), np.eye(4), det)


def test_vision_pose_whitened_residual_is_chi2_6(rng):
    def draw(rng):
        W_T_C, W_T_O = se3.random_pose(rng), se3.random_pose(rng)
        cov = _random_spd(rng, 6, 0.02)
        det = PoseDetection(C_T_O=se3.perturb(W_T_C.between(W_T_O), cov, rng), covariance=cov)
        return vision_pose(C(0), X(0), det).factor, _values(W_T_C, W_T_O)

    trials = 400
    assert abs(_chi2_mean(rng, trials, draw) - 6.0) < 4.0 * np.sqrt(2 * 6 / trials)


@pytest.mark.parametrize("build, err, msg", [
    (lambda d: vision_pose(C(0), C(0), d), FactorError, "X_key and C_key are the same key c0"),
    (lambda d: vision_pose(C(0), X(0), {"C_T_O": d.C_T_O}), FactorError, "detection must be a manipgraph.records.PoseDetection"),
    (lambda d: vision_pose(C(0), X(0), d, robust="l1"), FactorError, "unknown robust kernel 'l1'"),
    (lambda d: PoseDetection(C_T_O=d.C_T_O, covariance=np.eye(3)), MeasurementError, r"covariance: expected shape \(6, 6\)"),
    (lambda d: PoseDetection(C_T_O=np.eye(4), covariance=np.eye(6)), MeasurementError, "C_T_O: expected a gtsam.Pose3"),
    (lambda d: PoseDetection(C_T_O=gtsam.Pose3(gtsam.Rot3(), np.array([np.nan, 0.0, 0.5])), covariance=np.eye(6)),
     MeasurementError, "C_T_O: pose contains NaN"),
    (lambda d: PoseDetection(C_T_O=d.C_T_O, covariance=np.full((6, 6), np.nan)), MeasurementError, "covariance: contains NaN"),
])
def test_vision_pose_bad_input(build, err, msg):
    det = PoseDetection(C_T_O=gtsam.Pose3(), covariance=np.eye(6) * 1e-4)
    with pytest.raises(err, match=msg):
        build(det)


# -------------------------------------------------------------- vision centroid
def _centroid_view(rng, case="random"):
    """An object pose and a camera looking at it from 0.15–0.8 m (``grazing``: almost in a face plane)."""
    W_T_O = se3.random_pose(rng, sigma_rot=1.0, sigma_t=0.2)
    if case == "grazing":  # 0.5° above the plane of the +z face: that face is seen edge-on
        heading = rng.uniform(0.0, 2.0 * np.pi)
        eye_O = np.array([0.3 * np.cos(heading), 0.3 * np.sin(heading), CUBE_EDGE / 2 + 0.3 * np.tan(np.radians(0.5))])
    elif case == "close":
        eye_O = rng.normal(size=3)
        eye_O *= 0.06 / np.linalg.norm(eye_O)
    else:
        eye_O = rng.normal(size=3)
        eye_O *= rng.uniform(0.15, 0.8) / np.linalg.norm(eye_O)
    up = rng.normal(size=3)
    return se3.look_at(W_T_O.transformFrom(eye_O), W_T_O.translation(), up), W_T_O


def test_vision_centroid_jacobians(rng, cube):
    cases = iter(["random"] * 16 + ["close"] * 4 + ["grazing"] * 4)

    def build(rng):
        W_T_C, W_T_O = _centroid_view(rng, next(cases))
        obs = CentroidObservation(p_C=W_T_C.transformTo(W_T_O.translation()), covariance=_random_spd(rng, 3, 0.003))
        return vision_centroid(C(0), X(0), obs, cube, n_samples=300, seed=int(rng.integers(1000))).factor, \
            _values(W_T_C, W_T_O)

    assert check_jacobians_random(build, n=24, seed=11) == 24


def test_cube_seen_from_a_corner_is_biased_toward_the_camera_by_the_visible_faces(cube):
    """Three equal faces visible: their centroid is (a/6)(1, 1, 1) from the centre, a/(2√3) = 7.2 mm for 25 mm."""
    corner = np.ones(3) / np.sqrt(3.0)
    W_T_O = se3.expmap([0.3, -0.2, 0.5, 0.6, 0.1, 0.05])
    W_T_C = se3.look_at(W_T_O.transformFrom(0.5 * corner), W_T_O.translation(), W_T_O.rotation().matrix()[:, 0])
    naive = CentroidObservation(p_C=W_T_C.transformTo(W_T_O.translation()), covariance=np.eye(3) * 1e-6)
    f = vision_centroid(C(0), X(0), naive, cube, n_samples=20000, seed=5)
    bias_C = f.factor.unwhitenedError(_values(W_T_C, W_T_O))  # predicted − object origin, camera frame
    expected_C = W_T_C.rotation().unrotate(W_T_O.rotation().rotate(CUBE_EDGE / 6.0 * np.ones(3)))
    assert np.linalg.norm(expected_C) == pytest.approx(CUBE_EDGE / (2 * np.sqrt(3)))
    assert np.allclose(bias_C, expected_C, atol=3e-4)
    assert bias_C[2] < -0.007  # toward the camera, along the optical axis


def test_centroid_graph_recovers_the_object_position_without_the_bias(cube):
    """Known camera and cube orientation: the biased centroid places the cube's centre, not its visible side."""
    W_T_O = se3.expmap([0.0, 0.0, 0.4, 0.55, -0.1, 0.0125])
    W_T_C = se3.look_at([0.9, 0.35, 0.5], W_T_O.translation())
    truth_C = VisibleSurface(cube, 20000, 99, "truth").predict_centroid(W_T_C, W_T_O, (C(0), X(0)), False)[0]
    obs = CentroidObservation(p_C=truth_C, covariance=np.eye(3) * 1e-8)
    naive_W = W_T_C.transformFrom(obs.p_C)
    assert np.linalg.norm(naive_W - W_T_O.translation()) > 0.005  # the bias the thesis reports

    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(C(0), W_T_C, gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    graph.add(gtsam.PriorFactorPose3(X(0), W_T_O, gtsam.noiseModel.Diagonal.Sigmas([1e-3] * 3 + [1.0] * 3)))
    graph.add(vision_centroid(C(0), X(0), obs, cube).factor)
    init = _values(W_T_C, gtsam.Pose3(W_T_O.rotation(), naive_W))
    est = gtsam.LevenbergMarquardtOptimizer(graph, init).optimize()
    assert np.linalg.norm(est.atPose3(X(0)).translation() - W_T_O.translation()) < 5e-4


def test_vision_centroid_whitened_residual_is_chi2_3(rng, cube):
    def draw(rng):
        W_T_C, W_T_O = _centroid_view(rng)
        surface_seed = int(rng.integers(1 << 30))
        pred = VisibleSurface(cube, 200, surface_seed, "truth").predict_centroid(W_T_C, W_T_O, (C(0), X(0)), False)[0]
        cov = _random_spd(rng, 3, 0.004)
        obs = CentroidObservation(p_C=rng.multivariate_normal(pred, cov), covariance=cov)
        return vision_centroid(C(0), X(0), obs, cube, n_samples=200, seed=surface_seed).factor, _values(W_T_C, W_T_O)

    trials = 300
    assert abs(_chi2_mean(rng, trials, draw) - 3.0) < 4.0 * np.sqrt(2 * 3 / trials)


def test_no_visible_point_is_refused_naming_the_keys(cube):
    obs = CentroidObservation(p_C=[0.0, 0.0, 0.3], covariance=np.eye(3) * 1e-6)
    f = vision_centroid(C(0), X(0), obs, cube, n_samples=100)
    inside = _values(se3.look_at([0.001, 0.002, 0.0], [0.0, 0.0, 0.3]), gtsam.Pose3())
    assert np.allclose(camera_in_object(inside.atPose3(C(0)), gtsam.Pose3()), [0.001, 0.002, 0.0])
    with pytest.raises(FactorError, match=r"vision_centroid: no model point is visible .*\['c0', 'x0'\]"):
        f.factor.linearize(inside)


@pytest.mark.parametrize("build, err, msg", [
    (lambda o, m: vision_centroid(X(0), X(0), o, m), FactorError, "X_key and C_key are the same key x0"),
    (lambda o, m: vision_centroid(C(0), X(0), o, m, n_samples=0), FactorError, "n_samples must be a positive int"),
    (lambda o, m: vision_centroid(C(0), X(0), o, "cube"), ModelError, "model must be a manipgraph ObjectModel"),
    (lambda o, m: vision_centroid(C(0), X(0), o.p_C, m), FactorError, "observation must be a manipgraph.records.CentroidObservation"),
    (lambda o, m: vision_centroid(C(0), X(0), CentroidObservation(p_C=[0.0, 0.01, -0.3], covariance=o.covariance), m),
     FactorError, r"observation.p_C has z = -0.3 m ≤ 0"),
    (lambda o, m: CentroidObservation(p_C=[0.0, np.nan, 0.3], covariance=o.covariance), MeasurementError, "p_C: contains NaN"),
    (lambda o, m: CentroidObservation(p_C=[0.0, 0.3], covariance=o.covariance), MeasurementError, r"p_C: expected shape \(3,\)"),
    (lambda o, m: CentroidObservation(p_C=[0.0, 0.0, 300.0], covariance=o.covariance), MeasurementError, "looks like millimetres"),
])
def test_vision_centroid_bad_input(build, err, msg, cube):
    obs = CentroidObservation(p_C=[0.0, 0.0, 0.3], covariance=np.eye(3) * 1e-6)
    with pytest.raises(err, match=msg):
        build(obs, cube)
