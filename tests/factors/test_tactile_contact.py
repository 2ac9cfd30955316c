"""Tactile contact factor: analytic Jacobians, χ² consistency, solving, and refusal of bad input."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import G, S, X

import manipgraph as mg
from manipgraph import se3
from manipgraph.chain import SensorChain, SensorPoints
from manipgraph.errors import FactorError, MeasurementError, ModelError
from manipgraph.factors.tactile_contact import tactile_contact
from manipgraph.records import ContactPoints, TactilePatch
from manipgraph.testing import SURFACE_STEP as STEP
from manipgraph.testing import (
    analytic_jacobians,
    check_jacobians_random,
    near_box_edges,
    numerical_jacobians,
    random_chain,
)

CUBE = mg.objects.get("rubiks_cube")
CAN = mg.objects.get("tomato_soup_can")
def contacts_on(model, rng, n: int, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """Contact points and outward normals on ``model``: random, near box edges, or nearly coplanar."""
    if mode == "edges":
        return near_box_edges(rng, model.extent[0] / 2, n)
    p, nrm = model.surface_samples(n, int(rng.integers(2**31)))
    if mode == "coplanar":  # one face of the cube, 1 µm out of plane
        p[:, 2], nrm[:] = model.extent[2] / 2 + rng.normal(0, 1e-6, n), [0.0, 0.0, 1.0]
    return p + rng.normal(0, 5e-4, p.shape), nrm


@pytest.mark.parametrize("mode", ["random", "edges", "coplanar"])
@pytest.mark.parametrize("normals", [False, True])
@pytest.mark.parametrize("mount_key", [False, True])
def test_jacobians_on_the_cube(mode, normals, mount_key):
    def build(rng):
        values, mount, S_T_O = random_chain(rng, mount_key)
        p_O, n_O = contacts_on(CUBE, rng, 6, mode)
        n_S = se3.rotate_vectors(S_T_O, n_O) if normals else None
        rec = ContactPoints(p_S=se3.transform_points(S_T_O, p_O), n_S=n_S, sigma=1e-3)
        f = tactile_contact(G(0), X(0), rec, CUBE, mount=mount, sigma_normal=0.05 if normals else None)
        return f.factor, values
    assert check_jacobians_random(build, n=20, seed=11, step=STEP) == 20


@pytest.mark.parametrize("mount_key", [False, True])
def test_jacobians_on_the_can_with_normals(mount_key):
    def build(rng):
        values, mount, S_T_O = random_chain(rng, mount_key)
        p_O, n_O = CAN.surface_samples(6, int(rng.integers(2**31)))
        rec = ContactPoints(p_S=se3.transform_points(S_T_O, p_O + rng.normal(0, 5e-4, p_O.shape)),
                            n_S=se3.rotate_vectors(S_T_O, n_O), sigma=1e-3)
        return tactile_contact(G(0), X(0), rec, CAN, mount=mount, sigma_normal=0.05).factor, values
    check_jacobians_random(build, n=20, seed=12, step=STEP)


def test_a_sign_error_would_be_caught():
    """The tolerance used above rejects the negated normal-residual Jacobian of the same factor."""
    rng = np.random.default_rng(3)
    values, mount, S_T_O = random_chain(rng)
    p_O, n_O = CAN.surface_samples(5, 1)
    rec = ContactPoints(p_S=se3.transform_points(S_T_O, p_O), n_S=se3.rotate_vectors(S_T_O, n_O), sigma=1e-3)
    f = tactile_contact(G(0), X(0), rec, CAN, mount=mount, sigma_normal=0.05).factor
    A, N = analytic_jacobians(f, values)[X(0)], numerical_jacobians(f, values, STEP)[X(0)]
    scale = max(np.abs(N).max(), 1.0)
    assert np.abs(A - N).max() <= 1e-5 * scale
    flipped = A.copy()
    flipped[5:] *= -1.0  # the normal rows
    assert np.abs(flipped - N).max() > 1e-2 * scale


def test_rows_equal_the_relative_points_chain():
    """SensorPoints.rows == ∇dᵀ · ∂p_O/∂ξ from se3.relative_points / transform_points, fixed and keyed mount."""
    rng = np.random.default_rng(5)
    values, G_T_S, _ = random_chain(rng)
    values.insert(S(0), G_T_S)
    p_S, g = rng.normal(0, 0.03, (7, 3)), rng.normal(size=(7, 3))
    W_T_G, W_T_O = values.atPose3(G(0)), values.atPose3(X(0))
    p_G, JP_S = se3.transform_points(G_T_S, p_S, jacobian=True)
    p_O, JP_G, JP_X = se3.relative_points(W_T_G, W_T_O, p_G, jacobian=True)
    JP_S = se3.rotation(W_T_O.between(W_T_G)) @ JP_S
    points = SensorPoints(p_S)
    for mount, expected in ((G_T_S, (JP_G, JP_X)), (S(0), (JP_G, JP_X, JP_S))):
        frames = SensorChain("probe", G(0), X(0), mount).frames(values)
        assert np.allclose(points.in_object(frames), p_O, atol=1e-12)
        for J, JP in zip(points.rows(frames, g), expected, strict=True):
            assert np.allclose(J, np.einsum("ni,nij->nj", g, JP), atol=1e-12)


def _chi2_trial(rng, normals: bool, sigma: float, sigma_n: float, n: int) -> float:
    """‖whitened r‖² at the true state with noise drawn from the factor's own model."""
    values, mount, S_T_O = random_chain(rng)
    p_O, n_O = CUBE.surface_samples(16 * n, int(rng.integers(2**31)))
    inner = np.sort(np.abs(p_O), axis=1)[:, 1] < CUBE.extent[0] / 2 - 10 * sigma  # ≥ 10σ from every edge
    p_O, n_O = p_O[inner][:n], n_O[inner][:n]
    p_O = p_O + rng.normal(0, sigma, (n, 1)) * n_O  # the signed distance is then exactly the noise
    n_S = None
    if normals:  # rotate each normal by a tangent angle θ ~ N(0, σ_n² I₂)
        t1 = np.cross(n_O, np.roll(n_O, 1, axis=1))
        t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
        theta = rng.normal(0, sigma_n, (n, 1)) * t1 + rng.normal(0, sigma_n, (n, 1)) * np.cross(n_O, t1)
        noisy = np.stack([gtsam.Rot3.Expmap(w).rotate(m) for w, m in zip(theta, n_O)])
        n_S = se3.rotate_vectors(S_T_O, noisy)
    rec = ContactPoints(p_S=se3.transform_points(S_T_O, p_O), n_S=n_S, sigma=sigma)
    f = tactile_contact(G(0), X(0), rec, CUBE, mount=mount, sigma_normal=sigma_n if normals else None)
    return 2.0 * f.factor.error(values)


@pytest.mark.parametrize("normals", [False, True])
def test_whitened_residual_is_chi2_at_the_truth(normals):
    rng = np.random.default_rng(21)
    n, trials = 8, 300
    dof = n + (2 * n if normals else 0)  # a normal's difference carries 2 degrees of freedom
    chi2 = np.array([_chi2_trial(rng, normals, 1e-3, 0.01, n) for _ in range(trials)])
    assert abs(chi2.mean() - dof) < 4.0 * np.sqrt(2.0 * dof / trials)
    assert abs(chi2.var() - 2 * dof) < 0.35 * 2 * dof


def test_solves_an_object_offset_from_contacts_with_normals():
    """Contacts on three faces of the cube, normals measured: LM recovers a 4 mm / 3° object error."""
    rng = np.random.default_rng(8)
    values, G_T_S, S_T_O = random_chain(rng)
    W_T_O = values.atPose3(X(0))
    p_O = np.array([[0.0285, 0.01, -0.005], [0.012, 0.0285, 0.004], [-0.01, 0.006, 0.0285], [0.0285, -0.015, 0.012]])
    n_O = np.zeros_like(p_O)
    n_O[np.arange(4), np.argmax(np.abs(p_O), axis=1)] = 1.0
    rec = ContactPoints(p_S=se3.transform_points(S_T_O, p_O), n_S=se3.rotate_vectors(S_T_O, n_O), sigma=1e-4)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(tactile_contact(G(0), X(0), rec, CUBE, mount=G_T_S, sigma_normal=0.01).factor)
    graph.add(gtsam.PriorFactorPose3(G(0), values.atPose3(G(0)), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    graph.add(gtsam.PriorFactorPose3(X(0), W_T_O, gtsam.noiseModel.Isotropic.Sigma(6, 1.0)))
    start = gtsam.Values(values)
    start.update(X(0), se3.retract(W_T_O, [0.03, -0.04, 0.05, 0.004, -0.003, 0.002]))
    est = gtsam.LevenbergMarquardtOptimizer(graph, start).optimize().atPose3(X(0))
    assert np.linalg.norm(se3.local(W_T_O, est)) < 1e-6


def test_record_errors_surface_through_the_factor_path():
    with pytest.raises(MeasurementError, match="p_S: contains NaN"):
        tactile_contact(G(0), X(0), ContactPoints(p_S=[[0.0, np.nan, 0.0]], sigma=1e-3), CUBE, mount=gtsam.Pose3())
    with pytest.raises(MeasurementError, match=r"p_S: expected shape \(N, 3\)"):
        ContactPoints(p_S=np.zeros((3, 2)), sigma=1e-3)
    with pytest.raises(MeasurementError, match="n_S: zero-length direction"):
        ContactPoints(p_S=np.zeros((2, 3)), n_S=[[0, 0, 1.0], [0, 0, 0]], sigma=1e-3)
    with pytest.raises(MeasurementError, match="p_S: needs at least 1"):
        ContactPoints(p_S=np.zeros((0, 3)), sigma=1e-3)


def _contact(**overrides):
    args = dict(G_key=G(0), X_key=X(0), contacts=ContactPoints(p_S=np.full((3, 3), 0.01), sigma=1e-3), model=CUBE,
                mount=gtsam.Pose3()) | overrides
    return tactile_contact(args.pop("G_key"), args.pop("X_key"), args.pop("contacts"), args.pop("model"), **args)


@pytest.mark.parametrize("overrides, error, match", [
    (dict(X_key=G(0)), FactorError, r"keys \['g0', 'g0'\].*must be distinct"),
    (dict(mount=G(0)), FactorError, r"keys \['g0', 'x0', 'g0'\].*must be distinct"),
    (dict(mount=np.eye(4)), FactorError, "mount must be the sensor pose on the gripper G_T_S as a gtsam.Pose3"),
    (dict(G_key="g0"), FactorError, "G_key must be a GTSAM key"),
    (dict(sigma_normal=0.05), FactorError, "sigma_normal given but contacts.n_S is None"),
    (dict(model=object()), ModelError, "model must be a manipgraph ObjectModel"),
    (dict(contacts=TactilePatch(p_S=np.eye(3) * 0.01, sigma=1e-3)), FactorError,
     "contacts must be a manipgraph.records.ContactPoints, got TactilePatch"),
    (dict(contacts=np.zeros((3, 3))), FactorError, "contacts must be a manipgraph.records.ContactPoints, got ndarray"),
    (dict(robust="hubr"), FactorError, "unknown robust kernel"),
])
def test_bad_arguments_are_refused(overrides, error, match):
    with pytest.raises(error, match=match):
        _contact(**overrides)


def test_normals_without_sigma_normal_are_refused(rng):
    rec = ContactPoints(p_S=np.zeros((1, 3)), n_S=[[0.0, 0.0, 1.0]], sigma=1e-3)
    with pytest.raises(FactorError, match="contacts.n_S is set, so give sigma_normal"):
        tactile_contact(G(0), X(0), rec, CUBE, mount=gtsam.Pose3())
    with pytest.raises(FactorError, match="sigma_normal must be a finite number > 0"):
        tactile_contact(G(0), X(0), rec, CUBE, mount=gtsam.Pose3(), sigma_normal=-1.0)


def test_robust_kernel_downweighs_the_whole_factor():
    """With a Huber kernel a 10σ contact error costs linearly, not quadratically."""
    rec = ContactPoints(p_S=[[0.0, 0.0, 0.0285 + 0.01]], sigma=1e-3)
    values = gtsam.Values()
    values.insert(G(0), gtsam.Pose3())
    values.insert(X(0), gtsam.Pose3())
    plain = tactile_contact(G(0), X(0), rec, CUBE, mount=gtsam.Pose3()).factor.error(values)
    huber = tactile_contact(G(0), X(0), rec, CUBE, mount=gtsam.Pose3(), robust="huber", robust_k=1.0).factor.error(values)
    assert plain == pytest.approx(0.5 * 10.0**2)
    assert huber == pytest.approx(10.0 - 0.5)


def test_near_edge_finds_an_edge_within_the_radius_inside_and_outside_but_not_on_a_face_or_a_can():
    """A box's face is flat until 1 mm of its edge; a 30 mm can's side turns by 1/30 rad per mm."""
    from manipgraph.factors.tactile_contact import near_edge
    from manipgraph.objects import Box, Cylinder

    box = Box([0.04, 0.03, 0.02])
    far = np.array([[0.0, 0.015, 0.0], [0.012, 0.0153, -0.004], [0.0, 0.0147, 0.007]])  # ≥ 3 mm from every edge
    near = np.array([[0.0203, 0.0152, 0.0], [0.0197, 0.0148, 0.0], [0.0, 0.0148, 0.0096]])  # outside, inside, inside
    assert not near_edge(box, far, 1e-3).any()
    assert near_edge(box, near, 1e-3).all()
    can = Cylinder(0.03, 0.1)
    assert not near_edge(can, np.array([[0.03, 0.0, 0.0], [0.0, -0.0302, 0.02]]), 1e-3).any()


def test_contacts_without_normals_resting_on_an_edge_are_reported_with_the_remedy():
    """A pad slid along its face until a contact rests just past the face's edge: the report of the solve says
    that the covariance overstates what the contacts observe and what to do (measured normals are not
    recommended where they are given); on the face it says nothing."""
    from manipgraph.objects import Box

    box = Box([0.04, 0.03, 0.02])
    sigma = 3e-4

    def report(shift_x: float, normals: bool):
        p_O = np.array([[x + shift_x, 0.01505, z] for x in (-0.006, 0.006) for z in (-0.005, 0.005)])  # 50 µm out
        n_S = np.tile([0.0, 1.0, 0.0], (4, 1)) if normals else None
        graph = mg.Graph(box)
        graph.add(tactile_contact(G(0), X(0), ContactPoints(p_S=p_O, sigma=sigma, n_S=n_S), box, mount=gtsam.Pose3(),
                                  sigma_normal=0.02 if normals else None))
        graph.add(gtsam.PriorFactorPose3(G(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
        graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
        graph.insert(G(0), gtsam.Pose3())
        graph.insert(X(0), gtsam.Pose3())
        return mg.estimators.BatchSmoother().solve(graph).report()

    assert report(0.0, normals=False).warnings == ()
    (warning,) = report(0.0143, normals=False).warnings  # the outer contacts 0.3 mm past the edge x = 20 mm
    assert "2 of its 4 contacts" in warning and "edge" in warning and "n_S with sigma_normal" in warning
    with_normals = [w for w in report(0.0143, normals=True).warnings if "edge" in w]
    assert len(with_normals) == 1 and "n_S" not in with_normals[0] and "planned grasp" in with_normals[0]
