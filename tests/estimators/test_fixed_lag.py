"""Fixed-lag tracker, both GTSAM backends, under the rubiks-like workload; fallback from incremental to batch."""

import itertools

import numpy as np
import pytest
from gtsam.symbol_shorthand import C, X

from manipgraph import se3
from manipgraph.errors import ConfigError, EstimationError, FactorError, MeasurementError
from manipgraph.estimators import BatchSmoother, FixedLagTracker, Step
from manipgraph.factors.base import custom_factor, noise_model
from manipgraph.sim.workload import tracking_problem

# Converged to the optimum (GTSAM's default tolerances stop at a 1e-5 relative change of the error).
CONVERGED = dict(check_observability=False, relative_tol=1e-10, absolute_tol=1e-12)


@pytest.fixture(scope="module")
def problem():
    return tracking_problem(16, 6, contacts_per_finger=3, tof_beams=2)


@pytest.fixture(scope="module")
def batch(problem):
    return BatchSmoother(**CONVERGED).solve(problem.graph())


@pytest.mark.parametrize("backend,tol", [("batch", 0.02), ("incremental", 0.15)])
def test_latest_pose_matches_the_full_smoother(problem, batch, backend, tol):
    """With all information about the newest pose inside the window, the fixed-lag answer equals the full one
    (to ``tol`` marginal σ: the incremental smoother's marginal factors stay linearised where iSAM2 was when a
    variable left the window — 0.1 σ in roll here — the batch one marginalises at its converged solution)."""
    tracker = FixedLagTracker(4.0, backend=backend, persistent=[C(0)])
    for step in problem.steps:
        est = tracker.update(step)
    last = problem.object_keys[-1]
    sigma = np.sqrt(np.diag(batch.covariance(last)))
    assert np.all(np.abs(se3.local(batch.pose(last), est.pose(last))) < tol * sigma)
    assert np.allclose(np.sqrt(np.diag(est.covariance(last))), sigma, rtol=0.02)
    assert X(0) not in est and C(0) in est  # marginalised out; calibration persists
    assert est.report().solver["window"] <= 2 * 6 + 1
    with pytest.raises(EstimationError, match="not a variable"):
        est.pose(X(0))


def test_late_factor_is_rejected(problem):
    tracker = FixedLagTracker(2.0, backend="batch", persistent=[C(0)])
    for step in problem.steps[:8]:
        tracker.update(step)
    late = problem.steps[1].factors[0]  # regrasp x0 → x1, long marginalised
    tracker.update(Step([late] + list(problem.steps[8].factors), problem.steps[8].values, problem.steps[8].stamp))
    (r,) = tracker.rejected
    assert r.family == "regrasp" and "x0 has been marginalised (it left the 2.0 s window)" in r.reason


def test_configuration_is_validated(problem):
    with pytest.raises(ConfigError, match="backend"):
        FixedLagTracker(1.0, backend="kalman")
    with pytest.raises(ConfigError, match="lag"):
        FixedLagTracker(0.0)
    with pytest.raises(MeasurementError, match="stamp"):
        FixedLagTracker(1.0).update(Step(problem.steps[0].factors, problem.steps[0].values))


@pytest.mark.parametrize("raising_calls,rejected", [({1}, []), (set(range(1, 1000)), [(6, "flaky")])])
def test_incremental_failure_falls_back_to_batch(problem, batch, raising_calls, rejected):
    """A factor whose callback raises inside the incremental smoother's update (its second evaluation; the
    first is validation): the tracker rebuilds a batch fixed-lag smoother from the kept window, retries the
    step — keeping the factor if it evaluates again, rejecting it if it keeps raising — and goes on."""
    calls = itertools.count()

    def flaky(values, want_H):
        if next(calls) in raising_calls:
            raise FactorError("flaky: sensor driver went away")
        return np.zeros(1), [np.zeros((1, 6))] if want_H else None

    tracker = FixedLagTracker(4.0, persistent=[C(0)], linearize_python="gtsam")
    for t, step in enumerate(problem.steps):
        if t == 6:
            bad = custom_factor([X(6)], [6], noise_model(sigmas=[0.01]), flaky, "flaky")
            step = Step(list(step.factors) + [bad], step.values, step.stamp)
        est = tracker.update(step)
        assert tracker.backend == ("incremental" if t < 6 else "batch")
    assert tracker.fallback.startswith("the incremental smoother raised at step 6 (flaky: sensor driver went away); "
                                       "rebuilt as a batch fixed-lag smoother from the ")
    solver = est.report().solver
    assert solver["method"] == "fixed_lag_batch" and solver["fallback"] == tracker.fallback
    assert [(r.step, r.family) for r in tracker.rejected] == rejected
    last = problem.object_keys[-1]
    sigma = np.sqrt(np.diag(batch.covariance(last)))
    assert np.all(np.abs(se3.local(batch.pose(last), est.pose(last))) < 0.05 * sigma)
    assert np.allclose(np.sqrt(np.diag(est.covariance(last))), sigma, rtol=0.02)


def test_whole_history_stays_smoothable(problem, batch):
    """smooth() solves every accepted factor of the sequence, marginalised ones included: the batch optimum."""
    tracker = FixedLagTracker(2.0, persistent=[C(0)])
    for step in problem.steps:
        tracker.update(step)
    assert X(0) not in tracker.estimate()
    full = tracker.smooth(BatchSmoother(**CONVERGED))
    assert max(np.abs(se3.local(batch.pose(k), full.pose(k))).max() for k in problem.object_keys) < 1e-6
    assert full.report().residuals["tactile_contact"].factors == 2 * len(problem.steps)


def test_compaction_keeps_the_estimate(monkeypatch):
    """The incremental smoother is rebuilt from the factors it holds once marginalisation has emptied most of its
    slots (the rebuild keeps a step's cost flat over long sequences); the rebuilt smoother holds the same linear
    system, so every step's estimate and marginal covariance equal those of a tracker that never compacts."""
    from manipgraph.estimators import fixed_lag

    problem = tracking_problem(400, seed=1, contacts_per_finger=3, tof_beams=3, vision_every=None)
    compacting = FixedLagTracker(5.0, persistent=[C(0)])
    monkeypatch.setattr(fixed_lag, "COMPACT_SLOTS_PER_FACTOR", 10**9)
    plain = FixedLagTracker(5.0, persistent=[C(0)])
    monkeypatch.undo()
    rebuilds = 0
    for step, newest in zip(problem.steps, problem.object_keys):
        before = compacting._smoother
        a, b = compacting.update(step), plain.update(step)
        rebuilds += compacting._smoother is not before
        sigma = np.sqrt(np.diag(b.covariance(newest)))
        assert np.all(np.abs(se3.local(b.pose(newest), a.pose(newest))) < 1e-6 * sigma)
        assert np.allclose(a.covariance(newest), b.covariance(newest), rtol=1e-6, atol=1e-15)
    assert rebuilds >= 2
