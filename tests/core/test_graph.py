"""mg.Graph: factors + initial values + keys' meaning, validated before GTSAM."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import C, G, X

import manipgraph as mg
from manipgraph.errors import EstimationError, FactorError, MeasurementError
from manipgraph.factors.base import Factor
from manipgraph.graph import Step

NOISE = gtsam.noiseModel.Isotropic.Sigma(6, 0.01)


def test_raw_gtsam_factors_get_the_gtsam_family_and_tagged_ones_keep_theirs():
    graph = mg.Graph()
    assert graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), NOISE)) == 0
    graph.add(Factor("kinematic", gtsam.PriorFactorPose3(G(0), gtsam.Pose3(), NOISE)))
    assert [f.family for f in graph.factors] == ["gtsam", "kinematic"]
    with pytest.raises(FactorError, match="gtsam.NonlinearFactor"):
        graph.add("prior")


def test_unknown_key_is_named():
    graph = mg.Graph()
    graph.insert(X(0), gtsam.Pose3())
    graph.add(gtsam.BetweenFactorPose3(X(0), X(3), gtsam.Pose3(), NOISE))
    with pytest.raises(EstimationError, match=r"factor 0 \(gtsam\) on \['x0', 'x3'\]: uses x3, which has no initial value"):
        graph.factor_graph()


def test_duplicate_and_non_finite_values_are_refused():
    graph = mg.Graph()
    graph.insert(X(0), gtsam.Pose3())
    with pytest.raises(EstimationError, match="x0 already has an initial value"):
        graph.insert(X(0), gtsam.Pose3())
    with pytest.raises(MeasurementError, match="x1: initial Pose3 contains NaN"):
        graph.insert(X(1), gtsam.Pose3(gtsam.Rot3(), np.array([np.nan, 0.0, 0.0])))
    with pytest.raises(MeasurementError, match="b0: initial vector contains NaN or inf at index 1"):
        graph.insert(gtsam.symbol("b", 0), [0.0, np.inf])
    with pytest.raises(MeasurementError, match="x0 holds a Pose3"):
        graph.update(X(0), np.zeros(6))
    assert graph.keys() == [X(0)]


def test_nan_measurement_in_a_builtin_factor_is_refused_when_added():
    graph = mg.Graph()
    graph.insert(X(0), gtsam.Pose3())
    with pytest.raises(FactorError, match=r"factor 0 \(gtsam\) on \['x0'\]: its prior\(\) measurement holds NaN"):
        graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(gtsam.Rot3(), np.array([0.0, np.nan, 0.0])), NOISE))
    assert len(graph) == 0


def test_a_factor_added_by_hand_is_judged_when_its_last_value_arrives():
    """In either order (factor first or value first), a factor that cannot be evaluated at the initial values is
    refused before any estimator sees it, and a value that would complete such a factor is not inserted."""
    def nan_user_factor():
        return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [X(0), X(1)], lambda this, v, H: np.array([np.nan]))

    graph = mg.Graph()
    graph.add(nan_user_factor())  # waits for x0 and x1
    graph.insert(X(0), gtsam.Pose3())  # still waiting for x1
    with pytest.raises(FactorError, match=r"factor 0 .*non-finite.*graph\.insert\(x1, …\); nothing was inserted"):
        graph.insert(X(1), gtsam.Pose3())
    assert graph.keys() == [X(0)] and graph.without_values() == [(0, X(1))]
    ready = mg.Graph()
    ready.insert(X(0), gtsam.Pose3())
    ready.insert(X(1), gtsam.Pose3())
    with pytest.raises(FactorError, match=r"factor 0 .*non-finite error at the linearisation point.*initial values"):
        ready.add(nan_user_factor())
    with pytest.raises(FactorError, match=r"x0 holds a Pose3 but this PriorFactorPoint3 expects a Point3"):
        ready.add(gtsam.PriorFactorPoint3(X(0), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 0.1)))
    with pytest.raises(MeasurementError, match=r"x2: initial Pose3: rotation is not orthonormal"):
        ready.insert(X(2), gtsam.Pose3(np.diag([1.01, 1.01, 1.01, 1.0])))
    exact = gtsam.Pose3(gtsam.Rot3.Rodrigues(0.3, -0.2, 0.1), np.zeros(3))
    ready.insert(X(2), gtsam.Pose3(exact.matrix() + 1e-12))  # rounding is not a skewed rotation


def test_keys_have_a_meaning_and_steps_fill_a_graph():
    graph = mg.Graph(model="cube")
    graph.add_step(Step([gtsam.PriorFactorPose3(C(0), gtsam.Pose3(), NOISE)], {C(0): gtsam.Pose3()}))
    graph.insert(X(4), gtsam.Pose3(), meaning="the cube after the fourth turn")
    assert graph.meaning(C(0)) == "camera extrinsic 0 (W_T_C)"
    assert graph.meaning(G(2)) == "holding-gripper pose at step 2 (W_T_G)"
    assert graph.meaning(X(4)) == "the cube after the fourth turn"
    assert graph.kinds() == {C(0): "Pose3", X(4): "Pose3"}
    assert len(graph) == 1 and graph.model == "cube"


def test_linearize_gives_the_information_matrix():
    graph = mg.Graph()
    graph.insert(X(0), gtsam.Pose3())
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), NOISE))
    info, _ = graph.linearize().hessian()
    assert np.allclose(info, np.eye(6) / 0.01 ** 2)


def test_add_step_is_all_or_nothing():
    g = mg.Graph()
    g.insert(X(1), gtsam.Pose3())
    prior = gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 0.1))
    with pytest.raises(EstimationError, match="step inserts x1, which already have initial values"):
        g.add_step(Step([prior], {X(0): gtsam.Pose3(), X(1): gtsam.Pose3()}))
    assert g.keys() == [X(1)] and len(g.factors) == 0
