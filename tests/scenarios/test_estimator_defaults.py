"""Each scenario's default estimator is the one its results were measured with (docs/scenarios/*.md).

The expected settings are written out here, from the papers' reproductions as documented, not read from the
configurations under test; the trials of every scenario on these defaults were compared with the code before the
estimator became a setting (identical, docs/estimators.md).
"""

import pytest
from gtsam.symbol_shorthand import C

from manipgraph.estimators import BatchSmoother, FixedLagTracker, IncrementalTracker
from manipgraph.estimators.config import batch_smoother, get_estimator
from manipgraph.io.rig import DETECTION_ESTIMATOR, GRASP_ESTIMATOR
from manipgraph.scenarios import registry


def _batch(est: BatchSmoother) -> tuple:
    return est.method, est.max_iterations, est.relative_tol, est.absolute_tol, est.check_observability


@pytest.mark.parametrize(("scenario", "expected"), [
    ("can", ("dogleg", 50, 1e-5, 1e-5, True)),
    ("calibration", ("dogleg", 100, 1e-5, 1e-5, False)),
    ("transparent", ("lm", 30, 1e-4, 1e-5, True)),
    ("inhand", ("lm", 60, 1e-5, 1e-5, True)),
    ("pretouch", ("lm", 20, 1e-5, 1e-5, False)),
])
def test_a_one_problem_scenario_defaults_to_its_batch_solver(scenario, expected):
    est = get_estimator(registry.get(scenario).config_cls().estimator)
    assert type(est) is BatchSmoother and _batch(est) == expected


def test_rubiks_tracks_with_its_isam2_and_smooths_with_lm():
    config = registry.get("rubiks").config_cls().estimator
    assert config == GRASP_ESTIMATOR
    tracker = get_estimator(config)
    assert type(tracker) is IncrementalTracker
    p = tracker._params
    assert (p.relinearizeSkip, p.enablePartialRelinearizationCheck, tracker._step_iterations) == (1, False, 0)
    assert config.isam2.relinearize_threshold == 0.01  # GTSAM's params do not read it back
    assert _batch(batch_smoother(config)) == ("lm", 100, 1e-5, 1e-5, False)


def test_a_detection_rig_tracks_with_a_fixed_lag_window_and_smooths_with_dogleg():
    """A detection recording's online estimate is the fixed-lag window with the tracker's own settings (flat cost
    per step over a long recording, the rig's camera extrinsics kept in the window); the smoothed one Dogleg."""
    tracker = get_estimator(DETECTION_ESTIMATOR, persistent=[C(0)])
    default = FixedLagTracker(DETECTION_ESTIMATOR.fixed_lag.lag)
    assert type(tracker) is FixedLagTracker and tracker.lag == default.lag == 5.0
    assert _batch(batch_smoother(DETECTION_ESTIMATOR)) == ("dogleg", 50, 1e-5, 1e-5, True)
