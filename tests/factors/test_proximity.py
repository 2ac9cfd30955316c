"""Proximity range factor: hit + free-space + no-return rows, Jacobians, χ² consistency, solving, bad input."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import G, X

import manipgraph as mg
from manipgraph import se3
from manipgraph.errors import FactorError, MeasurementError
from manipgraph.factors.proximity import free_space_samples, proximity_range
from manipgraph.records import ContactPoints, ProximityBeams
from manipgraph.testing import SURFACE_STEP as STEP
from manipgraph.testing import check_jacobians_random, near_box_edges, random_chain

CUBE = mg.objects.get("rubiks_cube")
CAN = mg.objects.get("tomato_soup_can")
HALF = CUBE.extent[0] / 2


def beams_at(model, rng, n: int, mode: str):
    """Object-frame beams (origins, unit directions, true ranges) onto surface points.

    ``random``: 2–8 cm away, up to ~45° off the normal; ``grazing``: near box edges at 70–85° incidence.
    """
    if mode == "grazing":
        p, nrm = near_box_edges(rng, HALF, n)
    else:
        p, nrm = model.surface_samples(n, int(rng.integers(2**31)))
    tangent = np.cross(nrm, rng.normal(size=(n, 3)))
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    angle = rng.uniform(1.2, 1.5, (n, 1)) if mode == "grazing" else rng.uniform(0.0, 0.8, (n, 1))
    d = -np.cos(angle) * nrm + np.sin(angle) * tangent
    r = rng.uniform(0.02, 0.08, n)
    return p - r[:, None] * d, d, r


def _beam_factor(rng, model, mode, mount_key):
    values, mount, S_T_O = random_chain(rng, mount_key)
    o_O, d_O, r = beams_at(model, rng, 8, mode)
    r = r + rng.normal(0, 0.01, r.shape)  # some hits behind the surface, some free samples inside
    returned = rng.uniform(size=8) < 0.75
    rec = ProximityBeams(origin_S=se3.transform_points(S_T_O, o_O), direction_S=se3.rotate_vectors(S_T_O, d_O),
                         range=np.abs(r), returned=returned, sigma=1e-3, max_range=0.15)
    f = proximity_range(G(0), X(0), rec, model, mount=mount, free_samples=5, free_gap=0.0, free_margin=1e-3)
    return f, values, int(returned.sum())


@pytest.mark.parametrize("model, mode", [(CUBE, "random"), (CUBE, "grazing"), (CAN, "random")],
                         ids=["cube", "cube-grazing", "can"])
@pytest.mark.parametrize("mount_key", [False, True])
def test_jacobians(model, mode, mount_key):
    active = []

    def build(rng):
        f, values, n_hit = _beam_factor(rng, model, mode, mount_key)
        active.append(int(np.count_nonzero(np.asarray(f.factor.unwhitenedError(values))[n_hit:])))
        return f.factor, values
    assert check_jacobians_random(build, n=20, seed=41, step=STEP) == 20
    assert sum(active) >= 20  # the hinges were exercised, not only the hit rows


def test_rows_free_space_and_no_return_layout():
    """Dimension fixed at construction: one row per returned beam, then free_samples hinges per beam."""
    origin = np.array([[0.0, 0.0, 0.1], [0.01, 0.0, 0.1], [0.05, 0.0, 0.1]])
    down = np.tile([0.0, 0.0, -1.0], (3, 1))
    rec = ProximityBeams(origin_S=origin, direction_S=down, range=[0.1 - HALF, 0.1 - HALF, 0.0],
                         returned=[True, True, False], sigma=1e-3, max_range=0.2)
    f = proximity_range(G(0), X(0), rec, CUBE, mount=gtsam.Pose3(), free_samples=4)
    assert f.family == "proximity_range" and f.factor.dim() == 2 + 3 * 4
    samples = free_space_samples(rec, 4, 3e-3)
    assert np.allclose(samples[:4, 2], 0.1 - np.arange(1, 5) / 4 * (0.1 - HALF - 3e-3))
    assert np.allclose(samples[8:, 2], 0.1 - np.arange(1, 5) / 4 * 0.2)  # no return: the whole beam

    def residual(t):
        values = gtsam.Values()
        values.insert(G(0), gtsam.Pose3())
        values.insert(X(0), gtsam.Pose3(gtsam.Rot3(), t))
        return np.asarray(f.factor.unwhitenedError(values))
    at_truth = residual([0.0, 0.0, 0.0])
    assert at_truth.shape == (14,) and np.allclose(at_truth[:2], 0.0) and np.all(at_truth[2:10] == 0.0)
    assert np.all(at_truth[10:] == 0.0)  # the no-return beam passes beside the cube
    moved = residual([0.04, 0.0, 0.0])  # the cube now sits under the no-return beam
    assert moved.shape == (14,) and np.count_nonzero(moved[10:]) >= 1 and np.all(moved[10:] >= 0.0)
    closer = residual([0.0, 0.0, 0.01])  # the cube 1 cm closer than both hits say: free space violated
    assert np.allclose(closer[:2], -0.01) and np.all(closer[2:10].reshape(2, 4)[:, -1] > 0.0)


def _chi2_trial(rng, n: int, sigma: float) -> tuple[float, int]:
    """Beams at ≤ 25° incidence onto the cube's faces, ≥ 5 mm from edges, range noise e/cos θ (e ~ N(0, σ²)),
    plus no-return beams that pass beside the cube."""
    values, mount, S_T_O = random_chain(rng)
    p, nrm = CUBE.surface_samples(16 * n, int(rng.integers(2**31)))
    inner = np.sort(np.abs(p), axis=1)[:, 1] < HALF - 5e-3
    p, nrm = p[inner][:n], nrm[inner][:n]
    tangent = np.cross(nrm, rng.normal(size=(n, 3)))
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    theta = rng.uniform(0.0, 0.45, (n, 1))
    d = -np.cos(theta) * nrm + np.sin(theta) * tangent
    r = rng.uniform(0.02, 0.08, n)
    origin = p - r[:, None] * d
    r_meas = r + rng.normal(0, sigma, n) / np.cos(theta[:, 0])
    miss_o = np.array([[0.1, 0.1, 0.0], [-0.1, 0.08, 0.02]])
    miss_d = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    rec = ProximityBeams(origin_S=se3.transform_points(S_T_O, np.vstack([origin, miss_o])),
                         direction_S=se3.rotate_vectors(S_T_O, np.vstack([d, miss_d])),
                         range=np.concatenate([r_meas, [0.2, 0.2]]), returned=[True] * n + [False] * 2,
                         sigma=sigma, max_range=0.2)
    return 2.0 * proximity_range(G(0), X(0), rec, CUBE, mount=mount).factor.error(values), n


def test_whitened_residual_is_chi2_at_the_truth():
    rng = np.random.default_rng(42)
    trials = 300
    chi2, dof = np.array([_chi2_trial(rng, 10, 1e-3) for _ in range(trials)]).T
    assert abs(chi2.mean() - dof[0]) < 4.0 * np.sqrt(2.0 * dof[0] / trials)


def test_solving_pushes_the_object_out_of_free_space():
    """A ToF scan across the cube's top edge (pre-touch Rubik's cube thesis): hits on the top face and no-return
    beams beside it.  From a start 4 mm off in x and z, LM restores the height and clears every no-return beam."""
    x = np.linspace(-0.02, 0.045, 14)
    origin = np.stack([x, np.zeros_like(x), np.full_like(x, 0.1)], axis=1)
    hit = x < HALF
    rec = ProximityBeams(origin_S=origin, direction_S=np.tile([0.0, 0.0, -1.0], (14, 1)),
                         range=np.where(hit, 0.1 - HALF, 0.15), returned=hit, sigma=5e-4, max_range=0.15)
    f = proximity_range(G(0), X(0), rec, CUBE, mount=gtsam.Pose3())
    graph = gtsam.NonlinearFactorGraph()
    graph.add(f.factor)
    graph.add(gtsam.PriorFactorPose3(G(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas([1e-4] * 3 + [0.01] * 3)))
    start = gtsam.Values()
    start.insert(G(0), gtsam.Pose3())
    start.insert(X(0), gtsam.Pose3(gtsam.Rot3(), [0.004, 0.0, 0.004]))
    before = np.asarray(f.factor.unwhitenedError(start))[hit.sum():]
    est = gtsam.LevenbergMarquardtOptimizer(graph, start).optimize()
    after = np.asarray(f.factor.unwhitenedError(est))
    assert before.max() > 1e-3
    assert abs(est.atPose3(X(0)).translation()[2]) < 1e-5
    assert after[hit.sum():].max() < 1e-4


def _beams(**overrides):
    args = dict(origin_S=np.zeros((2, 3)), direction_S=[[0, 0, 1.0], [0, 1.0, 0]], range=[0.05, 0.06],
                sigma=1e-3, max_range=0.1) | overrides
    return ProximityBeams(**args)


@pytest.mark.parametrize("overrides, match", [
    (dict(range=[-0.01, 0.05]), "range: negative range at index 0"),
    (dict(direction_S=[[0, 0, 0.0], [0, 1.0, 0]]), "direction_S: zero-length direction at index 0"),
    (dict(direction_S=[[0, 0, 2.0], [0, 1.0, 0]]), "direction_S: directions must be unit vectors"),
    (dict(origin_S=[[0.0, np.nan, 0.0], [0, 0, 0]]), "origin_S: contains NaN"),
    (dict(direction_S=np.zeros((3, 3))), r"direction_S: expected shape \(2, 3\)"),
    (dict(range=[0.05, 0.2], returned=[True, True]), "a returned reading exceeds max_range"),
    (dict(origin_S=np.zeros((0, 3)), direction_S=np.zeros((0, 3)), range=[]), "origin_S: needs at least 1"),
])
def test_invalid_beams_are_refused_by_the_record(overrides, match):
    with pytest.raises(MeasurementError, match=match):
        proximity_range(G(0), X(0), _beams(**overrides), CUBE, mount=gtsam.Pose3())


@pytest.mark.parametrize("kwargs, match", [
    (dict(free_samples=-1), "free_samples must be an int ≥ 0"),
    (dict(free_samples=2.5), "free_samples must be an int ≥ 0"),
    (dict(free_gap=-1e-3), "free_gap must be a finite distance ≥ 0"),
    (dict(free_margin=np.nan), "free_margin must be a finite distance ≥ 0"),
    (dict(sigma_free=0.0), "sigma_free must be a finite number > 0"),
    (dict(mount="tof_tip"), "mount must be the sensor pose on the gripper"),
    (dict(mount=X(0)), "must be distinct"),
])
def test_bad_arguments_are_refused(kwargs, match):
    args = dict(mount=gtsam.Pose3()) | kwargs
    with pytest.raises(FactorError, match=match):
        proximity_range(G(0), X(0), _beams(), CUBE, **args)


def test_a_factor_without_rows_and_a_wrong_record_are_refused():
    with pytest.raises(FactorError, match="no beam returned and free_samples is 0"):
        proximity_range(G(0), X(0), _beams(returned=[False, False]), CUBE, mount=gtsam.Pose3(), free_samples=0)
    with pytest.raises(FactorError, match="beams must be a manipgraph.records.ProximityBeams, got ContactPoints"):
        proximity_range(G(0), X(0), ContactPoints(p_S=np.zeros((1, 3)), sigma=1e-3), CUBE, mount=gtsam.Pose3())
