"""The CustomFactor wrapper refuses shapes that would corrupt GTSAM's memory."""

import gtsam
import numpy as np
import pytest

from manipgraph.errors import FactorError
from manipgraph.factors.base import custom_factor, noise_model


def _values():
    v = gtsam.Values()
    v.insert(1, gtsam.Pose3())
    return v


def _factor(r, J):
    return custom_factor([1], [6], noise_model(sigmas=[0.1], dim=3), lambda values, want: (r, [J] if want else None), "probe").factor


def test_wrong_row_count_is_refused_before_gtsam():
    f = _factor(np.zeros(3), np.zeros((4, 6)))
    with pytest.raises(FactorError, match=r"probe: Jacobian 0 \(.*\) has shape \(4, 6\), expected \(3, 6\)"):
        f.linearize(_values())


def test_wrong_column_count_is_refused():
    f = _factor(np.zeros(3), np.zeros((3, 5)))
    with pytest.raises(FactorError, match=r"expected \(3, 6\)"):
        f.linearize(_values())


def test_residual_shape_and_nan_are_refused():
    with pytest.raises(FactorError, match=r"residual has shape \(2,\)"):
        _factor(np.zeros(2), np.zeros((3, 6))).error(_values())
    with pytest.raises(FactorError, match="non-finite residual"):
        _factor(np.array([0.0, np.nan, 0.0]), np.zeros((3, 6))).error(_values())


def test_valid_factor_linearizes_to_whitened_blocks():
    J = np.arange(18.0).reshape(3, 6)
    A, b = _factor(np.ones(3), J).linearize(_values()).jacobian()
    assert np.allclose(A, J / 0.1) and np.allclose(b, -np.ones(3) / 0.1)


@pytest.mark.parametrize("kw, msg", [
    (dict(sigmas=[0.1, -1.0]), "sigmas must be finite and > 0"),
    (dict(sigmas=[0.1, 0.1], dim=3), "expected 3 sigmas"),
    (dict(covariance=np.zeros((3, 3))), "positive definite"),
    (dict(covariance=np.array([[1.0, 0.5], [0.0, 1.0]])), "symmetric; it is not made symmetric"),
    (dict(sigmas=[0.1], dim=3, robust="hubr"), "unknown robust kernel 'hubr'"),
    (dict(), "exactly one of"),
])
def test_noise_model_errors(kw, msg):
    with pytest.raises(FactorError, match=msg):
        noise_model(**kw)


def test_robust_noise_model_wraps_base():
    n = noise_model(sigmas=[0.1], dim=3, robust="cauchy", robust_k=2.0)
    assert isinstance(n, gtsam.noiseModel.Robust) and n.dim() == 3


def test_duplicate_keys_are_refused():
    with pytest.raises(FactorError, match="must be distinct"):
        custom_factor([1, 1], [6, 6], noise_model(sigmas=[0.1], dim=3), lambda v, w: (None, None), "dup")
