"""False loop closures for the robust pose-graph benchmarks."""

import gtsam
import numpy as np
import pytest

from manipgraph.errors import ConfigError
from manipgraph.io import g2o
from manipgraph.sim.pose_graph import with_random_loop_closures


@pytest.fixture(scope="module")
def sphere():
    return g2o.load(f"{gtsam.__path__[0]}/Data/sphere2500.txt")


def test_injected_closures_keep_the_graph_and_stay_in_their_translation_range(sphere):
    dirty, injected = with_random_loop_closures(sphere, 0.05, seed=3, translation_range=10.0)
    loops = sum(f.family == "loop_closure" for f in sphere.factors)
    assert len(injected) == round(0.05 * loops)
    assert dirty.factors[:len(sphere.factors)] == sphere.factors
    assert injected == list(range(len(sphere.factors), len(dirty.factors)))
    t = np.array([dirty.factors[i].factor.measured().translation() for i in injected])
    assert np.abs(t).max() <= 10.0 and np.abs(t).max() > 8.0  # uniform in ±10 m: the extremes are reached
    for i in injected:
        a, b = dirty.factors[i].keys
        assert abs(a - b) > 1  # never between consecutive poses


def test_default_translations_span_the_trajectory(sphere):
    dirty, injected = with_random_loop_closures(sphere, 0.05, seed=3)
    t = np.array([dirty.factors[i].factor.measured().translation() for i in injected])
    assert np.abs(t).max() > 20.0  # differences of points in sphere2500's bounding box (±~50 m)


def test_translation_range_is_checked(sphere):
    with pytest.raises(ConfigError, match="translation_range must be a positive number of metres"):
        with_random_loop_closures(sphere, 0.05, seed=0, translation_range=-1.0)
