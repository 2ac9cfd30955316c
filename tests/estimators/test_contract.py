"""The estimator contract: every estimator treats a bad factor the same way, and checks its arguments."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from manipgraph.errors import ConfigError, EstimationError, MeasurementError
from manipgraph.estimators import BatchSmoother, FilterBaseline, FixedLagTracker, IncrementalTracker, Step
from manipgraph.estimators.contract import Estimator
from manipgraph.factors.base import custom_factor, noise_model

NOISE = gtsam.noiseModel.Isotropic.Sigma(6, 0.01)
ESTIMATORS = {
    "batch": lambda **kw: BatchSmoother(check_observability=False, **kw),
    "isam2": lambda **kw: IncrementalTracker(**kw),
    "fixed_lag": lambda **kw: FixedLagTracker(10.0, **kw),
    "ekf": lambda **kw: FilterBaseline("ekf", **kw),
}


def _user_factor_raising(exc: Exception):
    def evaluate(values, want_H):
        raise exc

    return custom_factor([X(1)], [6], noise_model(sigmas=[0.01]), evaluate, "user")


def _bad_factors():
    """(factor, the reason every estimator gives for it)."""
    return [
        (gtsam.BetweenFactorPose3(X(1), X(99), gtsam.Pose3(), NOISE),
         "x99 is neither a variable of this estimator nor inserted by this step"),
        (gtsam.PriorFactorPose3(X(1), gtsam.Pose3(gtsam.Rot3(), np.array([np.nan, 0.0, 0.0])), NOISE),
         "non-finite error at the linearisation point (a measurement holds NaN or inf)"),
        (gtsam.PriorFactorPose2(X(1), gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 0.01)),
         "x1 holds a Pose3 but this PriorFactorPose2 expects a Pose2; use the factor of the value's type"),
        (_user_factor_raising(KeyError("pad 3")), "evaluation failed: KeyError: 'pad 3'"),
    ]


def _steps(extra):
    prior = gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), NOISE)
    between = gtsam.BetweenFactorPose3(X(0), X(1), gtsam.Pose3(gtsam.Rot3(), np.array([0.1, 0.0, 0.0])), NOISE)
    return [Step([prior], {X(0): gtsam.Pose3()}, stamp=0.0),
            Step([between, *extra], {X(1): gtsam.Pose3(gtsam.Rot3(), np.array([0.12, 0.0, 0.0]))}, stamp=1.0)]


@pytest.mark.parametrize("name", ESTIMATORS)
def test_every_estimator_rejects_and_reports_the_same_bad_factors(name):
    bad = _bad_factors()
    est = ESTIMATORS[name]()
    assert isinstance(est, Estimator)
    for step in _steps([f for f, _ in bad]):
        result = est.update(step)
    assert [r.reason for r in result.report().rejected] == [reason for _, reason in bad]
    assert [r.step for r in est.rejected] == [1] * len(bad)
    assert np.allclose(result.pose(X(1)).translation(), [0.1, 0.0, 0.0], atol=1e-4)  # the good factors count


@pytest.mark.parametrize("name", ESTIMATORS)
@pytest.mark.parametrize("case", range(4))
def test_every_estimator_raises_for_a_bad_factor_when_asked(name, case):
    factor, reason = _bad_factors()[case]
    est = ESTIMATORS[name](on_bad_factor="raise")
    first, second = _steps([factor])
    est.update(first)
    with pytest.raises(EstimationError, match=r"step 1: \w+ factor on .* rejected: ") as info:
        est.update(second)
    assert reason in str(info.value)


@pytest.mark.parametrize("name", ESTIMATORS)
def test_entry_points_check_their_arguments(name):
    est = ESTIMATORS[name]()
    with pytest.raises(EstimationError, match=r"\.update: expected a manipgraph.estimators.Step"):
        est.update([gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), NOISE)])
    first = _steps([])[0]
    est.update(first)
    with pytest.raises(EstimationError, match="x0 was inserted before; a step inserts only new variables"):
        est.update(Step(first.factors, first.values, stamp=2.0))
    with pytest.raises(ConfigError, match="on_bad_factor"):
        ESTIMATORS[name](on_bad_factor="ignore")


def test_keys_are_checked_where_they_enter():
    with pytest.raises(EstimationError, match=r"Step.values: a key must be an int such as X\(3\), got str"):
        Step([], {"x0": gtsam.Pose3()})
    with pytest.raises(EstimationError, match=r"key 18446744073709551616 is outside \[0, 2\*\*64\)"):
        Step([], {2 ** 64: gtsam.Pose3()})
    with pytest.raises(EstimationError, match="BatchSmoother.solve: expected a manipgraph.Graph, got list"):
        BatchSmoother().solve([])


def test_fixed_lag_refuses_a_step_older_than_the_last():
    tracker = FixedLagTracker(1.0)
    first, second = _steps([])
    tracker.update(Step(first.factors, first.values, stamp=5.0))
    with pytest.raises(MeasurementError, match=r"stamp: 1.0 s is older than the previous step's 5.0 s"):
        tracker.update(second)
    assert X(1) not in tracker.estimate()  # nothing of the refused step was added


def test_a_user_factor_raising_later_inside_isam2_does_not_escape_update():
    """Any exception type of a user factor — here on its second evaluation, inside ISAM2.update — is caught:
    the step is retried without it and the factor is reported."""
    calls = []

    def evaluate(values, want_H):
        calls.append(1)
        if len(calls) > 1:
            raise IndexError("buffer underrun")
        return np.zeros(1), [np.zeros((1, 6))] if want_H else None

    flaky = custom_factor([X(1)], [6], noise_model(sigmas=[0.01]), evaluate, "user")
    tracker = IncrementalTracker(linearize_python="gtsam")
    for step in _steps([flaky]):
        est = tracker.update(step)
    assert [r.reason for r in tracker.rejected] == ["GTSAM raised inside update: buffer underrun"]
    assert X(1) in est
