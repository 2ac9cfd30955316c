"""iSAM2 tracker: equals batch, rejects bad factors, survives GTSAM exceptions by rebuilding."""

import itertools

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import G, X

from manipgraph import se3
from manipgraph.errors import ConfigError, FactorError
from manipgraph.estimators import BatchSmoother, IncrementalTracker, Step
from manipgraph.factors.base import Factor, custom_factor, noise_model
from manipgraph.factors.tactile_contact import tactile_contact
from manipgraph.graph import Graph
from manipgraph.records import ContactPoints
from manipgraph.sim.workload import tracking_problem

# Converged to the optimum (GTSAM's default tolerances stop at a 1e-5 relative change of the error).
CONVERGED = dict(check_observability=False, relative_tol=1e-10, absolute_tol=1e-12)


def exact_tracker():
    return IncrementalTracker(relinearize_threshold=0.0, wildfire_threshold=0.0, relinearize_sigma=0.0)


def max_pose_gap(a, b, keys):
    return max(np.linalg.norm(se3.local(a.pose(k), b.pose(k))) for k in keys)


def test_final_estimate_equals_batch():
    pb = tracking_problem(30, 3, contacts_per_finger=3, tof_beams=2)
    tracker = exact_tracker()
    for step in pb.steps:
        tracker.update(step)
    est = tracker.refine()
    batch = BatchSmoother(**CONVERGED).solve(pb.graph())
    assert max_pose_gap(est, batch, batch.keys()) < 1e-6
    k = pb.object_keys[-1]
    assert np.allclose(est.covariance(k), batch.covariance(k), rtol=1e-5, atol=1e-12)
    assert est.report().residuals["tactile_contact"].factors == 60


def test_bad_factors_are_rejected_and_the_next_100_steps_match_batch():
    pb = tracking_problem(105, 7, contacts_per_finger=0, tof_beams=0)  # built-in factors only: fast
    tracker = exact_tracker()
    bad_nan = Factor("vision_pose", gtsam.PriorFactorPose3(X(4), gtsam.Pose3(gtsam.Rot3(), np.array([np.nan, 0, 0])),
                                                             gtsam.noiseModel.Isotropic.Sigma(6, 0.01)))
    bad_key = gtsam.BetweenFactorPose3(X(4), X(999), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 0.01))
    for t, step in enumerate(pb.steps):
        if t == 4:
            step = Step(list(step.factors) + [bad_nan, bad_key], step.values, step.stamp)
        est = tracker.update(step)
    reasons = {r.family: r.reason for r in tracker.rejected}
    assert "non-finite error" in reasons["vision_pose"] and "x999 is neither a variable of this estimator" in reasons["gtsam"]
    assert [r.step for r in tracker.rejected] == [4, 4]
    est = tracker.refine()
    batch = BatchSmoother(**CONVERGED).solve(pb.graph())
    assert max_pose_gap(est, batch, pb.object_keys[5:]) < 1e-6
    assert len(est.report().rejected) == 2


@pytest.mark.parametrize("mode,rebuilds,reason", [
    ("gtsam", 1, "GTSAM raised inside update: flaky: sensor driver went away"),
    ("tracker", 0, "relinearisation failed, factor removed: evaluation failed: flaky: sensor driver went away"),
])
def test_factor_that_raises_after_validation_is_dropped_and_the_tracker_keeps_running(mode, rebuilds, reason):
    """A factor that passes validation but raises on its second evaluation: inside ISAM2.update when iSAM2
    linearises it (a rebuild follows), or when the tracker relinearises it (it is removed from iSAM2)."""
    pb = tracking_problem(12, 5, contacts_per_finger=3, tof_beams=0)
    calls = itertools.count()

    def flaky(values, want_H):
        if next(calls) >= 1:
            raise FactorError("flaky: sensor driver went away")
        return np.zeros(1), [np.zeros((1, 6))] if want_H else None

    bad = custom_factor([X(6)], [6], noise_model(sigmas=[0.01]), flaky, "flaky")
    tracker = IncrementalTracker(relinearize_threshold=0.0, wildfire_threshold=0.0, relinearize_sigma=0.0,
                                 linearize_python=mode)
    for t, step in enumerate(pb.steps):
        if t == 6:
            step = Step(list(step.factors) + [bad], step.values, step.stamp)
        tracker.update(step)
    assert tracker.rebuilds == rebuilds
    assert [(r.step, r.family, r.reason) for r in tracker.rejected] == [(6, "flaky", reason)]
    est = tracker.refine()
    assert "flaky" not in est.report().residuals
    assert max_pose_gap(est, BatchSmoother(**CONVERGED).solve(pb.graph()), pb.object_keys) < 1e-6


def test_indeterminate_step_gets_a_weak_prior_and_is_reported():
    """A new object pose seen only by one flat contact patch: iSAM2 raises, the tracker names the free directions."""
    pb = tracking_problem(4, 2, contacts_per_finger=3, tof_beams=0)
    tracker = IncrementalTracker()
    for step in pb.steps:
        tracker.update(step)
    cube = pb.model
    p_S = np.array([[0.01, 0.01, 0.0], [-0.01, 0.012, 0.0], [0.0, -0.015, 0.0]])
    W_T_G = pb.truth.atPose3(G(3))
    lone = tactile_contact(G(3), X(50), ContactPoints(p_S, 5e-4), cube, mount=gtsam.Pose3())
    W_T_O = W_T_G.compose(gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, -cube.extent[2] / 2])))
    est = tracker.update(Step([lone], {X(50): W_T_O}))
    assert tracker.rebuilds == 1
    (u,) = tracker.unobserved
    assert u.key == X(50)
    assert set(u.labels) == {"rotation about z (yaw)", "translation along x", "translation along y"}
    assert "x50: " in est.report().unobserved[0].message
    assert X(50) in est and np.isfinite(est.covariance(X(50))).all()


def test_stale_estimate_refuses_to_answer():
    pb = tracking_problem(3, 1, contacts_per_finger=0, tof_beams=0)
    tracker = IncrementalTracker()
    first = tracker.update(pb.steps[0])
    tracker.update(pb.steps[1])
    with pytest.raises(Exception, match="stale"):
        first.pose(X(0))


def test_configuration_is_validated():
    for bad in (-0.01, (0.05, np.nan), (0.1, 0.2, 0.3), "fast"):
        with pytest.raises(ConfigError, match="relinearize_threshold"):
            IncrementalTracker(relinearize_threshold=bad)
    with pytest.raises(ConfigError, match="linearize_python"):
        IncrementalTracker(linearize_python="numpy")
    with pytest.raises(ConfigError, match="relinearize_skip"):
        IncrementalTracker(relinearize_skip=0)
    with pytest.raises(ConfigError, match="python_relinearize_skip"):
        IncrementalTracker(python_relinearize_skip=True)
    with pytest.raises(ConfigError, match="step_iterations"):
        IncrementalTracker(step_iterations=-1)


def test_each_step_returns_the_batch_solution_of_the_steps_so_far():
    """Online = smoothed at every step: with ``step_iterations=3`` the estimate right after each update is
    within 0.12 σ (the batch marginal's) of a converged batch solve of the same steps; with the fresh
    linearisations left for the next step (0, the default) the first step is ~0.2 σ off."""
    pb = tracking_problem(8, 3, contacts_per_finger=3, tof_beams=2)
    gaps = {}
    for iterations in (3, 0):
        tracker, graph, gap = IncrementalTracker(step_iterations=iterations), Graph(), []
        for t, step in enumerate(pb.steps):
            online = tracker.update(step)
            graph.add_step(step)
            batch = BatchSmoother(**CONVERGED).solve(graph)
            k = pb.object_keys[t]
            gap.append(np.max(np.abs(se3.local(batch.pose(k), online.pose(k))) / np.sqrt(np.diag(batch.covariance(k)))))
        gaps[iterations] = max(gap)
    assert gaps[3] < 0.12 < 0.15 < gaps[0], gaps


def test_python_factors_see_only_their_own_keys_and_the_estimate_follows_plain_isam2():
    """linearize_python="tracker" evaluates a Python factor on a Values of its own keys (iSAM2 hands its whole
    linearisation point to every evaluation, copied), and its estimate is as close to the batch optimum as
    plain iSAM2's."""
    pb = tracking_problem(40, 3, contacts_per_finger=3, tof_beams=2)
    batch = BatchSmoother(**CONVERGED).solve(pb.graph())
    seen = {"tracker": [], "gtsam": []}
    estimates = {}
    for mode, sizes in seen.items():
        def probe(values, want_H, sizes=sizes):  # no information: zero residual, zero Jacobians
            sizes.append(values.size())
            return np.zeros(1), [np.zeros((1, 6)), np.zeros((1, 6))] if want_H else None

        tracker = IncrementalTracker(relinearize_threshold=0.01, linearize_python=mode)
        for t, step in enumerate(pb.steps):
            extra = custom_factor([G(t), X(t)], [6, 6], noise_model(sigmas=[1.0]), probe, "probe")
            estimates[mode] = tracker.update(Step(list(step.factors) + [extra], step.values, step.stamp))
    assert set(seen["tracker"]) == {2} and max(seen["gtsam"]) > 40

    def gap(a, b):  # largest difference of an object pose, in batch marginal standard deviations
        return max(np.max(np.abs(se3.local(a.pose(k), b.pose(k))) / np.sqrt(np.diag(batch.covariance(k))))
                   for k in pb.object_keys)

    # relinearised by its own σ (relinearize_sigma), not iSAM2's threshold: as close to the batch optimum
    assert gap(estimates["tracker"], batch) < 0.1 and gap(estimates["gtsam"], batch) < 0.1


def test_a_cost_far_above_its_dof_is_reported_with_what_to_do():
    """Two priors 100 σ apart on one pose: no estimate explains both, and the online report says so, naming
    refine() and step_iterations (which is below 10)."""
    noise = gtsam.noiseModel.Isotropic.Sigma(6, 0.01)
    far = gtsam.Pose3(gtsam.Rot3(), np.array([1.0, 0.0, 0.0]))
    tracker = IncrementalTracker()
    est = tracker.update(Step([gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), noise),
                               gtsam.PriorFactorPose3(X(0), far, noise)], {X(0): gtsam.Pose3()}))
    (warning,) = est.report().warnings
    assert "far above its 6 degrees of freedom" in warning and "refine()" in warning and "step_iterations" in warning
    consistent = IncrementalTracker().update(Step([gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), noise)],
                                                  {X(0): gtsam.Pose3()}))
    assert consistent.report().warnings == ()
