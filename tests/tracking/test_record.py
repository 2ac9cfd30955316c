"""``track --record``: the 3-D recording of a tracked bag holds, per step, what the tracker estimated."""

from __future__ import annotations

import json

import numpy as np
import pytest

from manipgraph.metrics import position_error
from manipgraph.tracking.pipeline import track
from tests.rrd import read_rrd


@pytest.fixture(scope="module")
def recorded(can_bag, can_rig, tmp_path_factory):
    out = tmp_path_factory.mktemp("tracked_rec")
    result = track(can_bag, can_rig, out, record=True)
    return result, read_rrd(out / "track.rrd")


def test_one_step_per_tracked_step_on_the_stamp_timeline(recorded):
    result, data = recorded
    online = data["/world/online/object"]
    assert online["step"] == list(range(len(result.stamps)))
    assert [t.total_seconds() for t in online["stamp"]] == pytest.approx(result.stamps, abs=1e-9)
    assert {"/world/online/object/sigma3", "/world/truth/object", "/world/camera_0", "/world/pad_0_patch"} <= set(data)


def test_the_logged_estimate_and_error_are_the_trackers(recorded):
    result, data = recorded
    k = 2
    logged = np.asarray(data["/world/online/object"]["Transform3D:translation"][k][0])
    np.testing.assert_allclose(logged, result.online[k].translation(), atol=1e-6)  # poses are float32
    error = data["/plots/error/position"]["Scalars:scalars"][k][0]
    assert error == pytest.approx(position_error(result.truth[k], result.online[k]), rel=1e-12)


def test_chi2_per_family_per_step_is_the_trackers(recorded):
    result, data = recorded
    final = json.loads((result.out / "report.json").read_text())
    for m in ("online", "smoothed"):
        for family, r in final[m]["residuals"].items():
            # the last logged value is the χ² of the final estimate (online: after the last step's update)
            assert data[f"/plots/chi2/{m}/{family}"]["Scalars:scalars"][-1][0] == r["chi2"]
            assert data[f"/plots/dof/{m}/{family}"]["Scalars:scalars"][-1][0] == r["dof"]
    steps = len(result.stamps)
    assert data["/plots/chi2/online/tactile_patch"]["step"] == list(range(steps))
    assert data["/plots/chi2/smoothed/tactile_patch"]["step"] == [steps - 1]


def test_the_smoothed_estimate_is_logged_beside_the_online_one(recorded):
    result, data = recorded
    smoothed = data["/world/smoothed/object"]
    assert smoothed["step"] == list(range(len(result.stamps)))
    k = 1
    np.testing.assert_allclose(smoothed["Transform3D:translation"][k][0], result.smoothed[k].translation(), atol=1e-6)
    error = data["/plots/error/smoothed/position"]["Scalars:scalars"][k][0]
    assert error == pytest.approx(position_error(result.truth[k], result.smoothed[k]), rel=1e-12)
    assert "/world/smoothed/object/sigma3" in data


def test_no_recording_unless_asked(can_tracked):
    assert not (can_tracked.out / "track.rrd").exists()
