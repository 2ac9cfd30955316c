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


def test_the_online_camera_after_marginalisation_is_the_batch_one():
    """The TF extrinsic 1 cm / 0.02 rad off, loosely held (σ 5 cm / rad): the pads pull the camera, and the online
    tracker's camera after eight steps, six of them marginalised from its 0.25 s window, is the whole
    recording's batch camera within the batch σ — and where a window that keeps every step puts it (what is
    left is the online estimate's own lag behind the batch optimum, not marginalisation)."""
    from dataclasses import replace

    from manipgraph import se3
    from manipgraph.estimator_config import EstimatorConfig, on_top_of
    from manipgraph.io.rig import DETECTION_ESTIMATOR
    from manipgraph.tracking.graph import OnlineTracker, smooth

    config = CanConfig()
    off = gtsam.Pose3(gtsam.Rot3.Rz(0.02), np.array([0.01, 0.0, 0.0]))
    steps = [replace(methods.observation(config, export.simulate(config, s, 2)[1], 2, stamp=0.1 * i),
                     camera_sigma=0.05) for i, s in enumerate(range(31, 39))]
    steps = [replace(s, W_T_C=s.W_T_C.compose(off)) for s in steps]
    model = objects.get("tomato_soup_can")
    assert DETECTION_ESTIMATOR.kind == "fixed_lag"  # the default online estimator of a detection recording
    online, whole = (OnlineTracker(model, initial_fit="lateral_surface", estimator=EstimatorConfig(
        **on_top_of(DETECTION_ESTIMATOR, {"fixed_lag": {"lag": lag}}))) for lag in (0.25, 10.0))
    for obs in steps:
        (est, _), (kept, _) = online.update(obs), whole.update(obs)
    assert X(0) not in est and C(0) in est and X(0) in kept
    batch = smooth(model, steps, initial_fit="lateral_surface")
    sigma = np.sqrt(np.diag(batch.covariance(C(0))))
    moved = np.abs(se3.local(steps[0].W_T_C, batch.pose(C(0)))) / sigma
    assert moved.max() > 1.0  # the touches do move the camera off its prior
    assert np.all(np.abs(se3.local(batch.pose(C(0)), est.pose(C(0)))) < sigma)
    assert np.all(np.abs(se3.local(kept.pose(C(0)), est.pose(C(0)))) < 0.05 * sigma)
