"""Supporting-surface factor (SilRef eq. 4): lowest point, asymmetric Huber, Jacobians, solving, bad input."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

import manipgraph as mg
from manipgraph.errors import FactorError, MeasurementError, ModelError
from manipgraph.factors.support import asymmetric_huber, supporting_surface
from manipgraph.records import Plane
from manipgraph.testing import SURFACE_STEP as STEP
from manipgraph.testing import check_jacobians_random

CUBE = mg.objects.get("rubiks_cube")
CAN = mg.objects.get("tomato_soup_can")
HALF = CUBE.extent[0] / 2
TABLE = Plane(n_W=np.array([0.0, 0.0, 1.0]), offset=0.7)


def _values(W_T_O: gtsam.Pose3) -> gtsam.Values:
    v = gtsam.Values()
    v.insert(X(0), W_T_O)
    return v


def _tilted(rng, model, tilt: float, height: float) -> gtsam.Pose3:
    """The model tilted by ``tilt`` rad about a random horizontal axis, its lowest point ``height`` above a
    random plane's offset along its normal (before the tilt is accounted for)."""
    axis = np.append(rng.normal(size=2), 0.0)
    R = gtsam.Rot3.Expmap(tilt * axis / np.linalg.norm(axis)).compose(gtsam.Rot3.Ypr(rng.uniform(-np.pi, np.pi), 0, 0))
    return gtsam.Pose3(R, [rng.normal(0, 0.1), rng.normal(0, 0.1), 0.7 + height + model.extent[2] / 2])


@pytest.mark.parametrize("model", [CUBE, CAN], ids=["cube", "can"])
@pytest.mark.parametrize("tilt", [1.0, 1e-3], ids=["tilted", "almost-flat"])
def test_jacobians(model, tilt):
    """Heights within ±5σ (both branches, Huber core and tails); almost flat: four vertices within 0.06 mm."""
    def build(rng):
        W_T_O = _tilted(rng, model, tilt * rng.uniform(0.5, 1.0), rng.uniform(-0.05, 0.05))
        return supporting_surface(X(0), TABLE, model, sigma=0.01, beta=10.0).factor, _values(W_T_O)
    assert check_jacobians_random(build, n=20, seed=51, step=STEP) == 20


def test_critical_point_is_the_lowest_vertex():
    """A cube tilted by θ about x stands on its edge: lowest point at z − h(cos θ + sin θ)."""
    theta, z = 0.3, 0.75
    f = supporting_surface(X(0), TABLE, CUBE, sigma=1.0, huber_k=1e3).factor
    W_T_O = gtsam.Pose3(gtsam.Rot3.Rx(theta), [0.02, -0.01, z])
    h = z - HALF * (np.cos(theta) + np.sin(theta)) - 0.7
    assert np.asarray(f.unwhitenedError(_values(W_T_O)))[0] == pytest.approx(np.sqrt(1 / 10) * h, rel=1e-12)


@pytest.mark.parametrize("u", [-7.0, -1.0, -0.2, 0.3, 1.2, 4.0])
def test_asymmetric_huber_loss(u):
    k, beta = 1.345, 10.0
    r, dr = asymmetric_huber(u, k, beta)
    huber = 0.5 * u * u if abs(u) <= k else k * abs(u) - 0.5 * k * k
    assert 0.5 * r * r == pytest.approx(huber if u < 0 else huber / beta)
    assert np.sign(r) == np.sign(u)
    h = 1e-6
    assert dr == pytest.approx((asymmetric_huber(u + h, k, beta)[0] - asymmetric_huber(u - h, k, beta)[0]) / (2 * h))


def test_penetration_costs_beta_times_more_than_hovering():
    f = supporting_surface(X(0), TABLE, CUBE, sigma=1e-3, beta=8.0).factor
    for depth in (5e-4, 5e-3):  # Huber core and tail
        up = f.error(_values(gtsam.Pose3(gtsam.Rot3(), [0, 0, 0.7 + HALF + depth])))
        down = f.error(_values(gtsam.Pose3(gtsam.Rot3(), [0, 0, 0.7 + HALF - depth])))
        assert down == pytest.approx(8.0 * up)


def _settle(prior_height: float) -> float:
    """Height of the cube's bottom above the table after LM with a 2 cm prior at ``prior_height``."""
    W_T_O = gtsam.Pose3(gtsam.Rot3(), [0.0, 0.0, 0.7 + HALF + prior_height])
    graph = gtsam.NonlinearFactorGraph()
    graph.add(supporting_surface(X(0), TABLE, CUBE, sigma=1e-3, beta=10.0).factor)
    graph.add(gtsam.PriorFactorPose3(X(0), W_T_O, gtsam.noiseModel.Isotropic.Sigma(6, 0.02)))
    est = gtsam.LevenbergMarquardtOptimizer(graph, _values(W_T_O)).optimize().atPose3(X(0))
    return float(est.translation()[2] - HALF - 0.7)


def test_solving_lifts_a_penetrating_object_and_lets_a_hovering_one_be():
    """SilRef: no strict contact is enforced — penetration is undone far more than hovering is."""
    lifted, hovering = _settle(-0.004), _settle(+0.004)
    assert -1e-4 < lifted < 0.0
    assert 0.0 < hovering < 0.004 and hovering > 5 * abs(lifted)


@pytest.mark.parametrize("kwargs, match", [
    (dict(beta=0.5), "beta must be ≥ 1"),
    (dict(beta=np.inf), "beta must be a finite number > 0"),
    (dict(sigma=0.0), "sigma must be a finite number > 0"),
    (dict(huber_k=-1.0), "huber_k must be a finite number > 0"),
    (dict(plane=(np.array([0, 0, 1.0]), 0.7)), "plane must be a manipgraph.records.Plane, got tuple"),
    (dict(X_key=-3), "X_key must be a GTSAM key"),
])
def test_bad_arguments_are_refused(kwargs, match):
    args = dict(X_key=X(0), plane=TABLE, model=CUBE, sigma=1e-3) | kwargs
    with pytest.raises(FactorError, match=match):
        supporting_surface(args.pop("X_key"), args.pop("plane"), args.pop("model"), **args)


def test_a_model_without_mesh_is_refused():
    with pytest.raises(ModelError, match="model must be a manipgraph ObjectModel with a trimesh .mesh, got object"):
        supporting_surface(X(0), TABLE, object(), sigma=1e-3)


@pytest.mark.parametrize("n_W, offset, match", [
    ([0.0, 0.0, 0.0], 0.0, "n_W: zero-length direction"),
    ([0.0, np.nan, 1.0], 0.0, "n_W: contains NaN"),
    ([0.0, 0.0, 1.0], np.inf, "offset: must be finite"),
    ([0.0, 1.0], 0.0, r"n_W: expected shape \(3,\)"),
])
def test_invalid_planes_are_refused_by_the_record(n_W, offset, match):
    with pytest.raises(MeasurementError, match=match):
        supporting_surface(X(0), Plane(n_W=np.array(n_W), offset=offset), CUBE, sigma=1e-3)
