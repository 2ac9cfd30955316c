"""Shared pytest fixtures."""

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator: every test is reproducible."""
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def arm():
    """The Franka Panda model (loaded once: URDF parsing and pytorch-kinematics set-up take ~1 s)."""
    from manipgraph.robots.assets import panda

    return panda()


@pytest.fixture(scope="session")
def inhand_rig():
    """The Robotiq 2F-85 with two palm cameras and two GelSight pads (templates' resolution), built once."""
    from manipgraph.sim.templates import robotiq_rig

    return robotiq_rig()
