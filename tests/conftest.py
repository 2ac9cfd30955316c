"""Shared pytest fixtures."""

import numpy as np
import pytest


@pytest.fixture(scope="session", autouse=True)
def sdf_cache(tmp_path_factory):
    """SDF grids cached in a fresh directory per test session: tests never read or fill the user's cache."""
    mp = pytest.MonkeyPatch()
    path = tmp_path_factory.mktemp("sdf_cache")
    mp.setenv("MANIPGRAPH_SDF_CACHE", str(path))
    yield path
    mp.undo()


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
