"""Multi-hypothesis initialisation: the step's whole evidence chooses among prediction, matcher and flips."""

from pathlib import Path

import gtsam
import numpy as np
import pybullet_data
import pytest
from gtsam.symbol_shorthand import C, X

from manipgraph import objects, se3
from manipgraph.errors import EstimationError, MeasurementError
from manipgraph.factors import noise_model, tactile_patch
from manipgraph.frontends.camera import depth_to_points
from manipgraph.frontends.hypotheses import alternatives, candidates, choose
from manipgraph.frontends.icp import IcpRegistration
from manipgraph.objects import Symmetry, axis_angle
from manipgraph.records import TactilePatch
from manipgraph.sim.camera import render_depth
from manipgraph.sim.raycast import Raycaster

K = np.array([[580.0, 0.0, 160.0], [0.0, 580.0, 120.0], [0.0, 0.0, 1.0]])
SIGMA = 1.5e-3


@pytest.fixture(scope="module")
def flipped_view():
    """A random pybullet shape whose camera cloud ICP also fits at its 180° flip (fitness 1.000)."""
    shape = objects.from_urdf(Path(pybullet_data.getDataPath()) / "random_urdfs" / "017" / "017.urdf")
    C_T_O = se3.pose(gtsam.Rot3.Ypr(0.3, -0.5, 2.0).matrix(), [0.0, 0.0, 0.4])
    p_C = depth_to_points(render_depth(Raycaster(shape), C_T_O, K, (240, 320), sigma=SIGMA,
                                       rng=np.random.default_rng(0)), K)
    flip = IcpRegistration(shape).register(p_C, C_T_O.compose(se3.pose(axis_angle([0, 1, 0], np.pi))), SIGMA)
    return shape, C_T_O, p_C[::3], flip


def test_alternatives_are_the_discrete_symmetries_and_the_three_flips():
    T = se3.pose(axis_angle([0.1, 0.2, 0.9], 0.7), [0.1, 0.2, 0.3])
    alts = alternatives(T, Symmetry.cube())
    assert len(alts) == 23 + 3
    assert all(np.allclose(se3.translation(A), se3.translation(T)) for _, A in alts)
    assert len(alternatives(T, Symmetry.cylinder(), flips=False)) == 1  # the discrete flip; the axis is left out
    with pytest.raises(MeasurementError, match="prediction or at least one"):
        candidates(None)


def test_the_step_evidence_rejects_the_matchers_flip_and_a_slipped_prediction(flipped_view):
    shape, C_T_O, p_C, flip = flipped_view
    assert flip.fitness == 1.0 and se3.rotation_angle(se3.rotation(C_T_O).T @ se3.rotation(flip.M_T_O)) > 3.0
    W_T_C = se3.pose(np.eye(3), [0.5, 0.0, 0.2])
    W_T_O = W_T_C.compose(C_T_O)
    slipped = se3.retract(W_T_O, np.array([0.04, -0.03, 0.05, 0.003, -0.002, 0.003]))  # ~4° and 4 mm off
    factors = [tactile_patch(C(0), X(1), TactilePatch(p_S=p_C, sigma=SIGMA, sensor="kinect"), shape,
                             mount=gtsam.Pose3()),
               gtsam.PriorFactorPose3(X(1), slipped, noise_model(sigmas=[0.07] * 3 + [0.005] * 3))]
    context = gtsam.Values()
    context.insert(C(0), W_T_C)
    starts = candidates(slipped, [flip.M_T_O], W_T_M=W_T_C, symmetry=shape.symmetry)
    assert [c.source for c in starts[:2]] == ["prediction", "matcher 0"]
    chosen = choose(factors, X(1), starts, context)
    costs = dict(chosen.costs)
    assert costs["matcher 0"] > chosen.cost + 100.0  # the flip the matcher's fitness could not reject
    err = se3.local(W_T_O, chosen.W_T_O)
    assert np.degrees(np.linalg.norm(err[:3])) < 1.0 and np.linalg.norm(err[3:]) < 1e-3


def test_a_held_variable_without_value_is_named():
    f = gtsam.BetweenFactorPose3(X(0), X(1), gtsam.Pose3(), noise_model(sigmas=np.ones(6)))
    with pytest.raises(EstimationError, match="x0"):
        choose([f], X(1), candidates(gtsam.Pose3()), gtsam.Values())
