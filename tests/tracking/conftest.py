"""A small can recording (exported once per session) and its tracked result."""

from pathlib import Path

import pytest

from manipgraph.io import rig as rig_file
from manipgraph.scenarios.can.config import CanConfig

ROOT = Path(__file__).resolve().parents[2]
CAN_RIG = ROOT / "examples" / "rigs" / "can.yaml"
SEEDS = (11, 12, 13, 14)


@pytest.fixture(scope="session")
def can_rig():
    return rig_file.load(CAN_RIG)


@pytest.fixture(scope="session")
def can_bag(tmp_path_factory):
    """Four can trials as a ROS 2 bag (one step each)."""
    from manipgraph.scenarios.can.export import export

    return export(CanConfig(), SEEDS, tmp_path_factory.mktemp("bags") / "can4")


@pytest.fixture(scope="session")
def can_tracked(can_bag, can_rig, tmp_path_factory):
    from manipgraph.tracking.pipeline import track

    return track(can_bag, can_rig, tmp_path_factory.mktemp("tracked"))
