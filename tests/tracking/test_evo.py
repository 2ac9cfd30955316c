"""The project's ATE / RPE of a tracked trajectory equal evo's on the TUM files it wrote (evo only here: GPL-3)."""

import pytest

from manipgraph.io import tum
from manipgraph.metrics import ate, rpe

evo = pytest.importorskip("evo")


def _evo(out, name):
    from evo.core import metrics
    from evo.core.units import Unit
    from evo.tools import file_interface

    ref = file_interface.read_tum_trajectory_file(str(out / "ground_truth.tum"))
    est = file_interface.read_tum_trajectory_file(str(out / f"{name}.tum"))
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    rpe_ = metrics.RPE(metrics.PoseRelation.translation_part, delta=1, delta_unit=Unit.frames, all_pairs=False)
    rpe_.process_data((ref, est))
    return ape.get_statistic(metrics.StatisticsType.rmse), rpe_.get_statistic(metrics.StatisticsType.rmse)


@pytest.mark.parametrize("name", ["online", "smoothed"])
def test_ate_and_rpe_equal_evo(can_tracked, name):
    _, truth = tum.read_trajectory(can_tracked.out / "ground_truth.tum")
    _, poses = tum.read_trajectory(can_tracked.out / f"{name}.tum")
    evo_ate, evo_rpe = _evo(can_tracked.out, name)
    assert ate(truth, poses) == pytest.approx(evo_ate, abs=1e-6, rel=0)
    assert rpe(truth, poses) == pytest.approx(evo_rpe, abs=1e-6, rel=0)
    assert can_tracked.errors[name]["ate_m"] == pytest.approx(evo_ate, abs=1e-6, rel=0)
    assert evo_ate > 1e-4  # a real error, not two copies of one trajectory
