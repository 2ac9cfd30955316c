"""The shared Jacobian checker must accept correct factors and catch wrong ones."""

import gtsam
import numpy as np
import pytest

from manipgraph import se3
from manipgraph.factors.base import custom_factor, noise_model
from manipgraph.testing import check_jacobians, check_jacobians_random


def _point_factor(p_O, target_W, sign=1.0, left=False):
    """r = W_T_O * p_O − target; optionally with a deliberately wrong Jacobian."""
    def evaluate(values, want_H):
        T = values.atPose3(1)
        q, J = se3.transform_points(T, p_O[None], jacobian=True)
        r = q[0] - target_W
        if not want_H:
            return r, None
        J = J[0] * sign
        if left:  # a world-frame (left) Jacobian: the classic convention bug
            J = np.hstack([-se3.skew(q[0]), np.eye(3)])
        return r, [J]
    return custom_factor([1], [6], noise_model(sigmas=[0.01], dim=3), evaluate, family="test").factor


def _values(rng):
    v = gtsam.Values()
    v.insert(1, se3.random_pose(rng, sigma_t=0.5))
    return v


def test_correct_jacobian_passes_at_random_configurations():
    def build(rng):
        return _point_factor(rng.normal(size=3) * 0.1, rng.normal(size=3)), _values(rng)
    assert check_jacobians_random(build, n=20, seed=1) == 20


def test_builtin_factors_pass():
    def build(rng):
        f = gtsam.BetweenFactorPose3(1, 2, se3.random_pose(rng), gtsam.noiseModel.Isotropic.Sigma(6, 0.1))
        v = _values(rng)
        v.insert(2, se3.random_pose(rng))
        return f, v
    check_jacobians_random(build, n=20, seed=2)


@pytest.mark.parametrize("kw", [dict(sign=-1.0), dict(left=True)])
def test_wrong_jacobians_are_caught(kw, rng):
    f = _point_factor(np.array([0.05, 0.02, -0.03]), np.zeros(3), **kw)
    with pytest.raises(AssertionError, match="Jacobian mismatch"):
        check_jacobians(f, _values(rng))
