"""The estimator factory: every kind built from one configuration, with the estimator classes' own defaults."""

from __future__ import annotations

import inspect

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import C, X
from pydantic import BaseModel, ConfigDict

from manipgraph.errors import ConfigError
from manipgraph.estimator_config import (
    BatchSettings,
    EstimatorConfig,
    FilterSettings,
    FixedLagSettings,
    Isam2Settings,
    estimator_field,
)
from manipgraph.estimators import BatchSmoother, FilterBaseline, FixedLagTracker, IncrementalTracker
from manipgraph.estimators.config import KINDS, batch_smoother, get_estimator, solve
from manipgraph.graph import Graph, Step

SECTIONS = [(BatchSettings, BatchSmoother.__init__, {}), (Isam2Settings, IncrementalTracker.__init__, {}),
            (FixedLagSettings, FixedLagTracker.__init__, {"lag"}), (FilterSettings, FilterBaseline.__init__, {})]


@pytest.mark.parametrize(("section", "init", "own"), SECTIONS, ids=lambda x: getattr(x, "__name__", ""))
def test_section_defaults_are_the_classes_own(section, init, own):
    """A user who changes nothing gets what the estimator class itself would have chosen."""
    params = inspect.signature(init).parameters
    for name, field in section.model_fields.items():
        if name in own:
            continue
        default = params[name].default
        assert field.default == default, f"{section.__name__}.{name}: {field.default!r} != {default!r}"
    for name in ("linearize_python", "on_bad_factor"):
        assert EstimatorConfig.model_fields[name].default == inspect.signature(
            IncrementalTracker.__init__).parameters[name].default


@pytest.mark.parametrize("kind", KINDS)
def test_every_kind_is_built(kind):
    est = get_estimator(EstimatorConfig(kind=kind), persistent=[C(0)])
    expected = {"isam2": IncrementalTracker, "fixed_lag": FixedLagTracker, "ekf": FilterBaseline,
                "ukf": FilterBaseline}.get(kind, BatchSmoother)
    assert type(est) is expected
    if expected is BatchSmoother:
        assert est.method == kind
    if expected is FilterBaseline:
        assert est.kind == kind and est.persistent == {C(0)}
    if expected is FixedLagTracker:
        assert est.lag == 5.0 and est.persistent == {C(0)}


def test_settings_reach_the_estimator():
    config = EstimatorConfig(kind="isam2", isam2=Isam2Settings(relinearize_skip=1, step_iterations=0,
                                                                  partial_relinearization_check=False))
    tracker = get_estimator(config)
    assert tracker._params.relinearizeSkip == 1 and not tracker._params.enablePartialRelinearizationCheck
    assert tracker._step_iterations == 0
    smoother = batch_smoother(EstimatorConfig(kind="fixed_lag", smoother="dogleg",
                                              batch=BatchSettings(max_iterations=7, check_observability=False)))
    assert (smoother.method, smoother.max_iterations, smoother.check_observability) == ("dogleg", 7, False)
    lag = get_estimator(EstimatorConfig(kind="fixed_lag", fixed_lag=FixedLagSettings(lag=2.5, backend="batch")))
    assert (lag.lag, lag.backend) == (2.5, "batch")


def _linear_graph():
    """Three 2-D positions: a prior on the first, two odometry steps, an absolute fix on the last (linear)."""
    g = Graph()
    rng = np.random.default_rng(3)
    for i in range(3):
        g.insert(X(i), rng.normal(size=2))
    unit = gtsam.noiseModel.Isotropic.Sigma
    g.add(gtsam.PriorFactorVector(X(0), np.array([0.0, 0.0]), unit(2, 0.1)))
    g.add(gtsam.BetweenFactorVector(X(0), X(1), np.array([1.0, 0.0]), unit(2, 0.2)))
    g.add(gtsam.BetweenFactorVector(X(1), X(2), np.array([1.0, 1.0]), unit(2, 0.2)))
    g.add(gtsam.PriorFactorVector(X(2), np.array([2.2, 0.9]), unit(2, 0.1)))
    # The weighted least-squares solution, written out: rows [x0 x1 x2] per axis, weights 1/σ.
    A = np.array([[1, 0, 0], [-1, 1, 0], [0, -1, 1], [0, 0, 1]], dtype=float) / np.array([[0.1], [0.2], [0.2], [0.1]])
    b = np.array([[0, 0], [1, 0], [1, 1], [2.2, 0.9]]) / np.array([[0.1], [0.2], [0.2], [0.1]])
    return g, np.linalg.lstsq(A, b, rcond=None)[0], np.linalg.inv(A.T @ A)


@pytest.mark.parametrize("kind", KINDS)
def test_solve_by_every_kind_gives_the_least_squares_answer(kind):
    """On a linear Gaussian problem one update of any estimator is the least-squares solution; its covariance
    is the inverse information (the filter's weak prior on new variables made negligible)."""
    graph, expected, cov = _linear_graph()
    est = solve(EstimatorConfig(kind=kind, filter=FilterSettings(new_sigma_scale=1e2)), graph)
    for i in range(3):
        assert np.allclose(est.value(X(i)), expected[i], atol=1e-5), kind
    assert np.allclose(est.covariance(X(2)), cov[2, 2] * np.eye(2), rtol=1e-4), kind


def test_a_field_applies_given_keys_on_top_of_its_default():
    default = EstimatorConfig(kind="dogleg", batch=BatchSettings(max_iterations=50, check_observability=False))

    class Config(BaseModel):
        model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)
        estimator: estimator_field(default)

    assert Config().estimator == default
    switched = Config.model_validate({"estimator": {"kind": "fixed_lag"}}).estimator
    assert switched.kind == "fixed_lag" and switched.batch == default.batch
    assert Config.model_validate({"estimator": "ekf"}).estimator.kind == "ekf"
    tuned = Config.model_validate({"estimator": {"batch": {"relative_tol": 1e-3}}}).estimator
    assert tuned.kind == "dogleg" and tuned.batch.max_iterations == 50 and tuned.batch.relative_tol == 1e-3
    assert Config.model_validate(Config(estimator=switched).model_dump(mode="json")).estimator == switched


def test_get_estimator_refuses_what_is_not_a_config():
    with pytest.raises(ConfigError, match="expected an EstimatorConfig"):
        get_estimator({"kind": "lm"})



@pytest.mark.parametrize("kind", KINDS)
def test_smooth_is_the_least_squares_answer_of_the_whole_history(kind):
    """The one smoothing call: fed the problem one variable per step, every estimator's ``smooth()`` is the
    least-squares solution of all of it, while a filter's own estimate of the first variable is not (it never
    sees the later fix)."""
    graph, expected, _ = _linear_graph()
    factors, start = graph.factors, graph.initial()
    est = get_estimator(EstimatorConfig(kind=kind))
    for t, group in enumerate(([factors[0]], [factors[1]], factors[2:])):
        online = est.update(Step(group, {X(t): start.atVector(X(t))}, stamp=float(t)))
    smoothed = est.smooth(BatchSmoother(relative_tol=1e-12, absolute_tol=1e-14))
    for i in range(3):
        assert np.allclose(smoothed.value(X(i)), expected[i], atol=1e-8), kind
    if kind in ("ekf", "ukf"):
        assert not np.allclose(online.value(X(0)), expected[0], atol=1e-3)
