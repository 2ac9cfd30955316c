"""Batch smoother: Monte Carlo efficiency (CRLB) and consistency (ANEES), methods, outliers, under-constrained problems."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import G, X

import manipgraph as mg
from manipgraph import se3
from manipgraph.errors import ConfigError, EstimationError
from manipgraph.estimators import BatchSmoother
from manipgraph.estimators.consistency import anees_bounds, crlb, efficiency_bounds, nees, pose_error, rmse
from manipgraph.factors.base import Factor
from manipgraph.factors.tactile_contact import tactile_contact
from manipgraph.io import g2o
from manipgraph.records import ContactPoints
from manipgraph.sim.pose_graph import with_random_loop_closures
from manipgraph.sim.workload import tracking_problem

DESIGN_SEED = 11


def monte_carlo(n_trials: int, n_steps: int):
    """Errors (trials, K, 6), joint NEES per trial, and CRLB per trial of the object poses."""
    errors, joint_nees, bounds = [], [], []
    for trial in range(n_trials):
        pb = tracking_problem(n_steps, DESIGN_SEED, noise_seed=trial, contacts_per_finger=3, tof_beams=0)
        graph = pb.graph()
        est = BatchSmoother(check_observability=False).solve(graph)
        e = np.stack([pose_error(pb.truth.atPose3(k), est.pose(k)) for k in pb.object_keys])
        errors.append(e)
        joint_nees.append(nees(e.ravel(), est.joint_covariance(pb.object_keys)))
        bounds.append(np.stack([c for c in crlb(graph, pb.truth, pb.object_keys).values()]))
    return np.stack(errors), np.array(joint_nees), np.mean(bounds, axis=0)


def assert_efficient_and_consistent(n_trials, n_steps, rel_tol=None):
    errors, joint, P = monte_carlo(n_trials, n_steps)
    blocks = [(k, b) for k in range(n_steps) for b in (se3.ROT, se3.TRANS)]
    confidence = 1.0 - 0.01 / len(blocks)  # Bonferroni: 1 % family-wise false-failure rate
    for k, b in blocks:
        ratio = rmse(errors[:, k, b]) / np.sqrt(np.trace(P[k][b, b]))
        lo, hi = efficiency_bounds(P[k][b, b], n_trials, confidence)
        assert lo <= ratio <= hi, f"x{k} {b}: RMSE/√tr(CRLB) = {ratio:.3f} outside [{lo:.3f}, {hi:.3f}]"
        if rel_tol is not None:
            assert abs(ratio - 1.0) <= rel_tol, f"x{k} {b}: RMSE/√tr(CRLB) = {ratio:.3f}"
    lo, hi = anees_bounds(6 * n_steps, n_trials, 0.95)
    assert lo <= joint.mean() <= hi, f"joint ANEES {joint.mean():.2f} outside the 95 % band [{lo:.2f}, {hi:.2f}]"


def test_batch_is_efficient_and_consistent_60_trials():
    assert_efficient_and_consistent(60, 6)


@pytest.mark.slow
def test_batch_is_efficient_and_consistent_300_trials():
    assert_efficient_and_consistent(300, 50, rel_tol=0.10)


def test_overconfident_covariance_fails_the_anees_band():
    """The ANEES test has teeth: the same errors against a quarter of the covariance leave the band."""
    errors, _, P = monte_carlo(20, 4)
    values = [nees(e, 0.25 * P[-1]) for e in errors[:, -1]]
    lo, hi = anees_bounds(6, 20)
    assert np.mean(values) > hi


@pytest.mark.parametrize("method", ["gauss_newton", "dogleg", "gnc"])
def test_methods_agree_with_lm_on_a_clean_problem(method):
    pb = tracking_problem(8, 2, contacts_per_finger=3, tof_beams=0)
    ref = BatchSmoother(check_observability=False).solve(pb.graph())
    est = BatchSmoother(method, check_observability=False, known_inliers=("kinematic", "calibration")).solve(pb.graph())
    for k in pb.object_keys:
        assert np.linalg.norm(se3.local(ref.pose(k), est.pose(k))) < 1e-5
    assert est.report().solver["method"] == method


def _object_errors(est, pb):
    """RMSE of the object poses: (rotation rad, translation m)."""
    e = np.stack([pose_error(pb.truth.atPose3(k), est.pose(k)) for k in pb.object_keys])
    return np.array([rmse(e[:, se3.ROT]), rmse(e[:, se3.TRANS])])


def test_gnc_and_robust_kernels_survive_ten_percent_gross_outliers():
    """Vision is the only absolute object measurement here, so its outliers (1 rad, 25 cm) hurt the plain solver."""
    kw = dict(contacts_per_finger=0, tof_beams=0)
    clean = tracking_problem(30, 4, **kw)
    dirty = tracking_problem(30, 4, outlier_fraction=0.1, **kw)
    cauchy = tracking_problem(30, 4, outlier_fraction=0.1, robust="cauchy", **kw)
    plain = BatchSmoother(check_observability=False)
    reference = _object_errors(plain.solve(clean.graph()), clean)
    gnc = BatchSmoother("gnc", check_observability=False, known_inliers=("kinematic", "calibration", "regrasp")).solve(dirty.graph())
    assert np.all(_object_errors(plain.solve(dirty.graph()), dirty) > 2.0 * reference)
    assert np.all(_object_errors(gnc, dirty) < 2.0 * reference)
    assert np.all(_object_errors(plain.solve(cauchy.graph()), cauchy) < 2.0 * reference)
    assert gnc.report().solver["outliers"] == {"vision_pose": 3}  # exactly the injected ones


def test_gnc_defaults_reject_exactly_the_false_loop_closures_and_end_at_the_clean_optimum():
    clean = g2o.first_poses(g2o.load(f"{gtsam.__path__[0]}/Data/sphere2500.txt"), 120)
    dirty, injected = with_random_loop_closures(clean, 0.05, seed=0, translation_range=10.0)
    assert len(injected) >= 3
    est = BatchSmoother("gnc").solve(dirty)  # defaults: the anchor and the odometry chain trusted
    assert est.report().solver["outlier_factors"] == sorted(injected)
    optimum = gtsam.LevenbergMarquardtOptimizer(clean.factor_graph(), clean.initial(),
                                                gtsam.LevenbergMarquardtParams()).optimize()
    assert clean.error(est.values()) == pytest.approx(clean.error(optimum), rel=1e-9)
    # without the chain trusted, false loop closures outvote odometry edges
    untrusted = BatchSmoother("gnc", known_inliers=()).solve(dirty).report().solver["outlier_factors"]
    assert set(untrusted) != set(injected)


def _single_face_graph():
    """Contacts on the +z face only, gripper known: the object's yaw and x/y translation are free."""
    cube = mg.objects.get("rubiks_cube")
    half = cube.extent[2] / 2
    graph = mg.Graph(cube)
    W_T_G = gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, half]))
    graph.add(Factor("kinematic", gtsam.PriorFactorPose3(G(0), W_T_G, gtsam.noiseModel.Isotropic.Sigma(6, 1e-3))))
    p_S = np.array([[0.01, 0.01, 0.0], [-0.01, 0.012, 0.0], [0.0, -0.015, 0.0], [0.012, -0.01, 0.0]])
    graph.add(tactile_contact(G(0), X(0), ContactPoints(p_S, 5e-4), cube, mount=gtsam.Pose3()))
    graph.insert(G(0), W_T_G)
    graph.insert(X(0), se3.expmap([0.01, -0.02, 0.03, 0.002, -0.001, 0.001]))
    return graph


@pytest.mark.parametrize("method", ["lm", "gauss_newton", "dogleg"])
def test_under_constrained_variable_is_named_with_its_directions(method):
    graph = _single_face_graph()
    est = BatchSmoother(method).solve(graph)
    (u,) = est.report().unobserved
    assert u.key == X(0)
    assert set(u.labels) == {"rotation about z (yaw)", "translation along x", "translation along y"}
    assert u.message == "x0: rotation about z (yaw), translation along x and translation along y are not observed; a weak prior was used"
    # the weak prior holds the free directions at their initial values instead of letting them drift
    moved = se3.local(graph.initial().atPose3(X(0)), est.pose(X(0)))
    assert np.abs(moved[[2, 3, 4]]).max() < 1e-4 < np.abs(moved[[0, 1, 5]]).max()
    assert np.sqrt(est.covariance(X(0))[2, 2]) > 0.5  # honest: the prior's 1 rad, not false certainty


def test_under_constrained_can_be_refused():
    with pytest.raises(EstimationError, match=r"x0: rotation about z \(yaw\), translation along x and translation along y "
                                              r"are not observed; add a measurement or a prior"):
        BatchSmoother(on_unobserved="raise").solve(_single_face_graph())


def test_gtsam_indeterminate_message_is_translated():
    with pytest.raises(EstimationError, match=r"under-constrained near x0") as info:
        BatchSmoother("gauss_newton", check_observability=False).solve(_single_face_graph()).covariance(X(0))
    assert "Indeterminate" not in str(info.value)


def _chain(n: int, step: np.ndarray, sigma_t: float, prior: bool) -> mg.Graph:
    graph = mg.Graph()
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, 0.01), np.full(3, sigma_t)])
    for t in range(n):
        graph.insert(X(t), se3.expmap(t * step + 0.01 * np.sin(t + np.arange(6)) * np.abs(step).max()))
        if t:
            graph.add(gtsam.BetweenFactorPose3(X(t - 1), X(t), se3.expmap(step), noise))
    if prior:
        graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), noise))
    return graph


def test_gauge_freedom_of_a_chain_is_detected_once_and_fixed_without_bending_the_chain():
    """Only relative measurements: the six-dimensional gauge is named once, at the variable where it is fixed,
    and the relative poses are exactly the measured ones."""
    step = np.array([0, 0, 0.1, 0.1, 0, 0])
    graph = _chain(4, step, 0.01, prior=False)
    est = BatchSmoother().solve(graph)
    (u,) = est.report().unobserved
    assert u.joint and len(u.labels) == 6 and "gauge freedom" in u.message
    for t in range(1, 4):
        assert np.allclose(se3.local(est.pose(X(t - 1)).compose(se3.expmap(step)), est.pose(X(t))), 0, atol=1e-9)
    assert est.report().solver["final_error"] == pytest.approx(graph.error(est.values()), abs=1e-12)
    assert est.report().solver["final_error"] < 1e-12


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e3])
def test_observability_verdict_does_not_depend_on_the_problem_scale(scale):
    """A well-posed chain is well posed at millimetre, metre and kilometre scale (σ scaled alike), and the
    check leaves its solution exactly as GTSAM's."""
    graph = _chain(30, scale * np.array([0.0, 0.0, 0.0, 0.1, 0.05, 0.0]) + np.array([0.02, 0.01, 0.1, 0, 0, 0]),
                   0.01 * scale, prior=True)
    checked, plain = (BatchSmoother(check_observability=c).solve(graph) for c in (True, False))
    assert checked.report().unobserved == ()
    assert checked.report().solver["final_error"] == plain.report().solver["final_error"]
    assert all(np.array_equal(checked.pose(k).matrix(), plain.pose(k).matrix()) for k in graph.keys())


def test_report_has_residuals_per_family_and_covariance_frames():
    pb = tracking_problem(5, 1, contacts_per_finger=3, tof_beams=2)
    est = BatchSmoother().solve(pb.graph())
    rep = est.report()
    assert set(rep.residuals) == {"calibration", "kinematic", "regrasp", "vision_pose", "tactile_contact", "proximity_range"}
    assert rep.residuals["tactile_contact"].dof == 5 * 2 * 3
    assert rep.unobserved == ()
    k = X(2)
    T = est.pose(k)
    assert np.allclose(est.covariance_world(k), se3.cov_body_to_world(T, est.covariance(k)))
    R = se3.rotation(T)
    assert np.allclose(est.position_covariance_world(k), R @ est.covariance(k)[3:, 3:] @ R.T, atol=1e-15)
    assert "tactile_contact" in str(rep)


def test_estimate_refuses_unknown_keys_and_bad_config():
    est = BatchSmoother().solve(_single_face_graph())
    with pytest.raises(EstimationError, match="x7 is not a variable"):
        est.pose(X(7))
    with pytest.raises(ConfigError, match="method"):
        BatchSmoother("newton")


# ------------------------------------------------------------------ solvers that fail are reported
V0 = gtsam.symbol("v", 0)


def _scalar_graph(residual, derivative, x0: float) -> mg.Graph:
    """One scalar variable v0 at ``x0`` under one factor of residual ``residual(x)`` (σ 0.1)."""
    from manipgraph.factors.base import custom_factor, noise_model

    def evaluate(values, want_H):
        x = values.atVector(V0)[0]
        return np.array([residual(x)]), ([np.array([[derivative(x)]])] if want_H else None)

    graph = mg.Graph()
    graph.add(custom_factor([V0], [1], noise_model(sigmas=[0.1]), evaluate, "probe"))
    graph.insert(V0, np.array([x0]))
    return graph


def test_a_rising_error_is_reported_with_a_remedy_not_already_set():
    """Gauss–Newton on atan(x) from x = 2 overshoots (Newton's step on atan diverges beyond |x| ≈ 1.39): GTSAM
    stops after the error rose and returns the worse point; the report says so and recommends LM."""
    graph = _scalar_graph(np.arctan, lambda x: 1.0 / (1.0 + x * x), 2.0)
    report = BatchSmoother("gauss_newton", check_observability=False).solve(graph).report()
    assert report.solver["final_error"] > report.solver["initial_error"]
    (warning,) = report.warnings
    assert "raised the graph's error" in warning and "method='lm'" in warning
    assert str(report).startswith("WARNING: gauss_newton raised")
    lm = BatchSmoother(check_observability=False).solve(graph).report()
    assert lm.warnings == () and lm.solver["final_error"] < 1e-12  # LM converges from the same start


def test_no_progress_far_above_the_dof_and_the_iteration_limit_are_reported():
    """½((cos x + 1)/σ)² has zero gradient at its maximum x = 0: LM takes no step there and returns the start."""
    stuck = BatchSmoother(check_observability=False).solve(_scalar_graph(lambda x: np.cos(x) + 1.0, np.sin, 0.0))
    (warning,) = stuck.report().warnings
    assert stuck.report().solver["iterations"] == 0 and "made no progress" in warning
    assert "method='lm'" not in warning  # LM is what ran: it is not recommended again
    graph = _scalar_graph(np.arctan, lambda x: 1.0 / (1.0 + x * x), 2.0)
    (limit,) = BatchSmoother(max_iterations=1, check_observability=False).solve(graph).report().warnings
    assert "max_iterations=1" in limit


@pytest.mark.parametrize("options,says,not_says", [
    ({"method": "dogleg"}, "method='lm'", "on_unobserved='prior'"),
    ({"method": "lm"}, "closer to the solution", "method='lm'"),
    ({"on_unobserved": "raise"}, "on_unobserved='prior'", "check_observability"),
    ({"check_observability": False}, "check_observability=True", "on_unobserved"),
])
def test_an_indeterminate_system_recommends_only_options_not_set(options, says, not_says):
    from manipgraph.estimators.observability import translate

    exc = RuntimeError(f"Indeterminate linear system detected while working near variable {X(0)} (Symbol: x0).")
    message = str(translate(exc, "batch solve", BatchSmoother(**options)._indeterminate_remedy()))
    assert "near x0" in message and says in message and not_says not in message
