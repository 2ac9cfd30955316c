"""The compiled loops of manipgraph.kernels against their numpy definitions.

The primitive SDF kernels are checked against closed forms and central
differences in test_objects.py, and the surface rows against the
se3.relative_points chain in tests/factors/test_tactile_contact.py; here the
parts those tests leave out: the IRLS weights and the row scaling.
"""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import G, X

from manipgraph import kernels, se3
from manipgraph.chain import SensorChain, SensorPoints
from manipgraph.factors.tactile_patch import point_weights


@pytest.mark.parametrize("kernel", ["huber", "cauchy"])
def test_irls_reweight_equals_the_square_root_of_point_weights(kernel, rng):
    sigma, k = 2e-4, 1.345
    d = rng.normal(0.0, 5 * sigma, 500)
    d[:3] = [0.0, k * sigma, -k * sigma]  # zero residual and the Huber corner
    scaled, scale = d.copy(), np.empty(len(d))
    kernels.irls_reweight(scaled, sigma, kernel == "cauchy", k, scale)
    expected = np.sqrt(point_weights(d / sigma, kernel, k))
    assert np.allclose(scale, expected, rtol=1e-14, atol=0.0)
    assert np.allclose(scaled, expected * d, rtol=1e-14, atol=0.0)


def test_rows_scale_each_point_row(rng):
    values = gtsam.Values()
    values.insert(G(0), se3.expmap(rng.normal(0, 0.3, 6)))
    values.insert(X(0), se3.expmap(rng.normal(0, 0.3, 6)))
    frames = SensorChain("probe", G(0), X(0), se3.expmap(rng.normal(0, 0.1, 6))).frames(values)
    points = SensorPoints(rng.normal(0, 0.03, (50, 3)))
    g, scale = rng.normal(size=(50, 3)), rng.uniform(0.1, 1.0, 50)
    for J, J_scaled in zip(points.rows(frames, g), points.rows(frames, g, scale), strict=True):
        assert np.allclose(J_scaled, scale[:, None] * J, rtol=1e-13, atol=1e-15)
