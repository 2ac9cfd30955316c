"""Calibration touch (RGB-D/proximity thesis, scene calibration): camera extrinsic corrected by touched cubes."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import C, L, X

import manipgraph as mg
from manipgraph import se3
from manipgraph.errors import FactorError, MeasurementError, ModelError
from manipgraph.factors.calibration import calibration_touch
from manipgraph.factors.vision import VisibleSurface
from manipgraph.records import CentroidObservation, TouchedCentroid
from manipgraph.testing import check_jacobians_random

HALF = 0.0125  # half edge of the 2.5 cm cubes
W_T_C_TRUE = se3.look_at([1.1, 0.25, 0.75], [0.5, 0.0, 0.0])


@pytest.fixture(scope="module")
def cube():
    return mg.objects.get("calibration_cube")


def _values(W_T_C, target_key, target):
    v = gtsam.Values()
    v.insert(C(0), W_T_C)
    v.insert(target_key, target)
    return v


def _seen(surface, W_T_C, W_T_O):
    """The centroid of the cube's visible surface in the camera frame (the point-cloud COM the camera reports)."""
    return surface.predict_centroid(W_T_C, W_T_O, (C(0), X(0)), False)[0]


def _random_spd(rng, scale):
    A = rng.normal(size=(3, 3))
    return scale**2 * (A @ A.T / 3 + 0.2 * np.eye(3))


def _view(rng, distance):
    W_T_O = se3.random_pose(rng, sigma_rot=1.0, sigma_t=0.3)
    eye = rng.normal(size=3)
    return se3.look_at(W_T_O.transformFrom(distance * eye / np.linalg.norm(eye)), W_T_O.translation(),
                       rng.normal(size=3)), W_T_O


def test_point_mode_jacobians(rng):
    def build(rng):
        W_T_C = se3.random_pose(rng)
        near = rng.random() < 0.25  # the centroid close to the camera centre
        L_W = W_T_C.transformFrom(rng.normal(0, 0.003 if near else 0.5, 3))
        touched = TouchedCentroid(p_W=L_W + 0.01, covariance=_random_spd(rng, 0.002))
        seen = CentroidObservation(p_C=[0.01, -0.02, 0.6], covariance=_random_spd(rng, 0.005))
        return calibration_touch(C(0), L(0), touched, seen).factor, _values(W_T_C, L(0), L_W)

    assert check_jacobians_random(build, n=24, seed=7) == 24


def test_object_mode_jacobians(rng, cube):
    def build(rng):
        W_T_C, W_T_O = _view(rng, 0.05 if rng.random() < 0.2 else rng.uniform(0.2, 1.0))
        touched = TouchedCentroid(p_W=W_T_O.translation() + rng.normal(0, 0.01, 3), covariance=_random_spd(rng, 0.002))
        seen = CentroidObservation(p_C=W_T_C.transformTo(W_T_O.translation()), covariance=_random_spd(rng, 0.005))
        return calibration_touch(C(0), X(0), touched, seen, model=cube, n_samples=300).factor, \
            _values(W_T_C, X(0), W_T_O)

    assert check_jacobians_random(build, n=24, seed=8) == 24


def test_residual_is_zero_when_the_seen_centroid_maps_onto_the_touched_one(cube):
    W_T_O = gtsam.Pose3(gtsam.Rot3(), np.array([0.5, 0.1, HALF]))
    surface = VisibleSurface(cube, 2000, 0, "truth")
    seen = CentroidObservation(p_C=_seen(surface, W_T_C_TRUE, W_T_O), covariance=np.eye(3) * 1e-6)
    touched = TouchedCentroid(p_W=W_T_O.translation(), covariance=np.eye(3) * 1e-6)
    f = calibration_touch(C(0), X(0), touched, seen, model=cube)
    assert f.family == "calibration_touch" and f.keys == (C(0), X(0))
    assert np.allclose(f.factor.unwhitenedError(_values(W_T_C_TRUE, X(0), W_T_O)), 0.0, atol=1e-12)
    # The thesis's W_T_C·p_C − p_W is not zero at the truth: that is the visible-side bias (~5–7 mm here).
    bias = W_T_C_TRUE.transformFrom(seen.p_C) - touched.p_W
    assert 0.004 < np.linalg.norm(bias) < 0.0075


@pytest.mark.parametrize("mode, dof", [("point", 6), ("object", 6)])
def test_whitened_residual_is_chi2(rng, cube, mode, dof):
    def draw(rng):
        W_T_C, W_T_O = _view(rng, rng.uniform(0.3, 1.0))
        cov_C, cov_W = _random_spd(rng, 0.004), _random_spd(rng, 0.001)
        touched = TouchedCentroid(p_W=rng.multivariate_normal(W_T_O.translation(), cov_W), covariance=cov_W)
        if mode == "point":
            pred = W_T_C.transformTo(W_T_O.translation())
            seen = CentroidObservation(p_C=rng.multivariate_normal(pred, cov_C), covariance=cov_C)
            return calibration_touch(C(0), L(0), touched, seen).factor, _values(W_T_C, L(0), W_T_O.translation())
        seed = int(rng.integers(1 << 30))
        pred = _seen(VisibleSurface(cube, 200, seed, "truth"), W_T_C, W_T_O)
        seen = CentroidObservation(p_C=rng.multivariate_normal(pred, cov_C), covariance=cov_C)
        return calibration_touch(C(0), X(0), touched, seen, model=cube, n_samples=200, seed=seed).factor, \
            _values(W_T_C, X(0), W_T_O)

    trials = 300
    chi2 = np.mean([2.0 * f.error(v) for f, v in (draw(rng) for _ in range(trials))])
    assert abs(chi2 - dof) < 4.0 * np.sqrt(2 * dof / trials)


def _calibrate(cube, n_cubes, model_bias, rng):
    """Seed 001's experiment: camera off by 3 cm and 15°, ``n_cubes`` axis-aligned 2.5 cm cubes seen and touched.

    Returns, before and after LM, the rotation error of the camera (rad) and the thesis's metric: the mean
    offset (m) between where the camera puts each cube centre and where it is.
    """
    cubes = [gtsam.Pose3(gtsam.Rot3(), np.array([x, y, HALF]))
             for x, y in [(0.45, -0.12), (0.62, 0.1), (0.4, 0.15), (0.55, -0.02), (0.7, -0.15)][:n_cubes]]
    axis = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])
    W_T_C0 = gtsam.Pose3(W_T_C_TRUE.rotation().compose(gtsam.Rot3.Expmap(np.radians(15.0) * axis)),
                         W_T_C_TRUE.translation() + np.array([0.02, -0.02, 0.014]))
    assert np.linalg.norm(W_T_C0.translation() - W_T_C_TRUE.translation()) > 0.03  # the 3 cm of the thesis

    truth = VisibleSurface(cube, 20000, 99, "truth")
    graph, init = gtsam.NonlinearFactorGraph(), gtsam.Values()
    init.insert(C(0), W_T_C0)
    for i, W_T_O in enumerate(cubes):
        seen = CentroidObservation(p_C=_seen(truth, W_T_C_TRUE, W_T_O) + rng.normal(0, 3e-4, 3),
                                   covariance=np.eye(3) * 1e-6)
        touched = TouchedCentroid(p_W=W_T_O.translation() + rng.normal(0, 3e-4, 3), covariance=np.eye(3) * 1e-6)
        guess_W = W_T_C0.transformFrom(seen.p_C)
        if model_bias:  # the cubes' orientation is known (aligned with the robot axes), their position is not
            graph.add(calibration_touch(C(0), X(i), touched, seen, model=cube).factor)
            graph.add(gtsam.PriorFactorPose3(X(i), gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas([0.01] * 3 + [1.0] * 3)))
            init.insert(X(i), gtsam.Pose3(gtsam.Rot3(), guess_W))
        else:
            graph.add(calibration_touch(C(0), L(i), touched, seen).factor)
            init.insert(L(i), guess_W)
    est = gtsam.LevenbergMarquardtOptimizer(graph, init).optimize().atPose3(C(0))

    def errors(W_T_C):
        offsets = [np.linalg.norm(W_T_C.transformFrom(W_T_C_TRUE.transformTo(T.translation())) - T.translation())
                   for T in cubes]
        return np.linalg.norm(se3.local(W_T_C_TRUE, W_T_C)[:3]), float(np.mean(offsets))

    return errors(W_T_C0), errors(est)


@pytest.mark.parametrize("n_cubes", [3, 5])
def test_camera_off_by_3cm_and_15deg_is_corrected_by_a_few_touched_cubes(cube, rng, n_cubes):
    (r0, offset0), (r, offset) = _calibrate(cube, n_cubes, model_bias=True, rng=rng)
    assert r0 > np.radians(14.0) and offset0 > 0.1  # 15° at ~0.9 m moves the cubes by decimetres
    assert r < np.radians(0.3) and offset < 0.0015  # the thesis's SVD fit reaches 0.49 cm


def test_modelling_the_visible_side_bias_beats_the_thesis_centroid_assumption(cube):
    """Point mode is Algorithm 1 (seen centroid = cube centre): the ~7 mm bias leaks into C; object mode removes it."""
    (_, _), (_, offset_point) = _calibrate(cube, 4, model_bias=False, rng=np.random.default_rng(1))
    (_, _), (_, offset_model) = _calibrate(cube, 4, model_bias=True, rng=np.random.default_rng(1))
    assert offset_point > 0.004 and offset_model < 0.2 * offset_point


@pytest.mark.parametrize("build, err, msg", [
    (lambda t, s, m: calibration_touch(C(0), C(0), t, s), FactorError, "target_key and C_key are the same key c0"),
    (lambda t, s, m: calibration_touch(C(0), L(0), s, t), FactorError, "touched must be a manipgraph.records.TouchedCentroid"),
    (lambda t, s, m: calibration_touch(C(0), L(0), t, t), FactorError, "observation must be a manipgraph.records.CentroidObservation"),
    (lambda t, s, m: calibration_touch(C(0), L(0), t, CentroidObservation(p_C=[0, 0, -0.5], covariance=np.eye(3))),
     FactorError, "observation.p_C has z = -0.5 m ≤ 0"),
    (lambda t, s, m: calibration_touch(C(0), X(0), t, s, model=object()), ModelError, "model must be a manipgraph ObjectModel"),
    (lambda t, s, m: calibration_touch(C(0), X(0), t, s, model=m, robust="hubber"), FactorError, "unknown robust kernel"),
    (lambda t, s, m: TouchedCentroid(p_W=[0.5, np.inf, 0.0], covariance=np.eye(3)), MeasurementError, "p_W: contains NaN or inf"),
    (lambda t, s, m: TouchedCentroid(p_W=[0.5, 0.0], covariance=np.eye(3)), MeasurementError, r"p_W: expected shape \(3,\)"),
    (lambda t, s, m: TouchedCentroid(p_W=[0.5, 0.0, 0.0], covariance=-np.eye(3)), MeasurementError, "covariance must be positive definite"),
])
def test_bad_input_is_refused_naming_the_field(build, err, msg, cube):
    touched = TouchedCentroid(p_W=[0.5, 0.0, HALF], covariance=np.eye(3) * 1e-6)
    seen = CentroidObservation(p_C=[0.0, 0.0, 0.8], covariance=np.eye(3) * 1e-6)
    with pytest.raises(err, match=msg):
        build(touched, seen, cube)
