"""Every case of the fault catalogue is refused with its exact error class and a message naming the field and
the remedy (see :mod:`tests.faults.catalogue` for the cases and the outcome classes)."""

import tempfile
from pathlib import Path

import pytest

from tests.faults.catalogue import all_faults, classify

FAULTS = all_faults(Path(tempfile.mkdtemp(prefix="manipgraph-faults-")))


def test_the_catalogue_is_large_and_its_ids_are_unique():
    assert len(FAULTS) >= 200
    assert len({f.id for f in FAULTS}) == len(FAULTS)


@pytest.mark.parametrize("fault", FAULTS, ids=[f.id for f in FAULTS])
def test_fault_is_a_clear_error(fault):
    outcome = classify(fault)
    assert outcome.kind == "clear", f"{outcome.kind}: {outcome.detail}"


def test_a_raw_factor_between_a_variable_and_itself_is_refused():
    import gtsam
    from gtsam.symbol_shorthand import X

    import manipgraph as mg

    graph = mg.Graph()
    with pytest.raises(mg.FactorError, match=r"variable x0 appears more than once"):
        graph.add(gtsam.BetweenFactorPose3(X(0), X(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 0.1)))
