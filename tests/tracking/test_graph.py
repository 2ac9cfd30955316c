"""The tracking graph: one camera variable over the sequence, one pad body per pad and step, the lateral fit
only for cylinders."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import C, G, X

from manipgraph import objects
from manipgraph.errors import ConfigError
from manipgraph.scenarios.can import export, methods
from manipgraph.scenarios.can.config import CanConfig
from manipgraph.tracking.graph import build, lateral_surface


def test_two_steps_share_the_camera_and_get_their_own_pads():
    config = CanConfig()
    steps = [methods.observation(config, export.simulate(config, s, 2)[1], 2, stamp=0.1 * i)
             for i, s in enumerate((21, 22))]
    model = objects.get("tomato_soup_can")
    graph = build(model, steps)
    pads = sum(len(s.touches) for s in steps)
    assert set(graph.keys()) == {C(0), X(0), X(1), *(G(i) for i in range(pads))}
    priors = [f for f in graph.factors if isinstance(f.factor, gtsam.PriorFactorPose3)]
    assert len(priors) == 1 + pads  # the camera prior once, one prior per pad
    assert np.allclose(graph.initial().atPose3(X(1)).matrix(),
                       steps[1].W_T_C.compose(steps[1].detection.C_T_O).matrix())


def test_lateral_fit_needs_a_cylinder():
    with pytest.raises(ConfigError, match="needs a cylinder"):
        lateral_surface(objects.get("rubiks_cube"))
    can = objects.get("tomato_soup_can")
    side = lateral_surface(can)
    assert side.radius == can.radius and float(side.sdf([[0.0, 0.0, 0.4]])[0]) < 0  # no cap within 0.5 m
