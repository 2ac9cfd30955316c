"""Shared fixtures of the front-end tests: models and their ray casters, built once per session."""

import pytest

import manipgraph.objects as objects
from manipgraph.sim.raycast import Raycaster


@pytest.fixture(scope="session")
def can():
    return objects.get("tomato_soup_can")


@pytest.fixture(scope="session")
def can_raycaster(can):
    return Raycaster(can)


@pytest.fixture(scope="session")
def cube():
    return objects.get("rubiks_cube")


@pytest.fixture(scope="session")
def cube_raycaster(cube):
    return Raycaster(cube)
