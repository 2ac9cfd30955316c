"""``manipgraph track`` with each kind of online estimator (the rig's ``estimator.kind``, or ``--set``)."""

import json

import numpy as np
import pytest

from manipgraph import se3
from manipgraph.io import rig as rig_file
from manipgraph.tracking.pipeline import track

from .conftest import CAN_RIG


@pytest.mark.parametrize(("kind", "method"), [("ekf", "ekf"),
                                              pytest.param("fixed_lag", "fixed_lag_incremental", marks=pytest.mark.slow),
                                              pytest.param("lm", "lm", marks=pytest.mark.slow)])
def test_the_online_kind_changes_the_online_estimate_only(kind, method, can_bag, can_tracked, tmp_path):
    """The smoothed trajectory is the rig's smoother's whatever runs online; the online estimator is the one the
    rig names and its per-step estimate stays within the steps' own uncertainty of the smoothed one (each step
    of the can recording is an independent trial: nothing later in the recording informs it)."""
    result = track(can_bag, rig_file.load(CAN_RIG, [f"estimator.kind={kind}"]), tmp_path)
    assert len(result.smoothed) == len(can_tracked.smoothed) == 4
    for a, b in zip(result.smoothed, can_tracked.smoothed):
        assert np.abs(se3.local(a, b)).max() < 1e-9
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["online"]["solver"]["method"] == method
    cov = np.load(tmp_path / "online_cov.npz")["covariance"]
    for online, smoothed, P in zip(result.online, result.smoothed, cov):
        d = se3.local(smoothed, online)
        assert float(d @ np.linalg.solve(P, d)) < 3.0 ** 2 * 6
