"""What the surface factors observe, read off marginal covariances (no special-case projection anywhere).

Graph: a tight prior on the gripper G, a weak isotropic prior (σ_w) on the object X, and the factors under
test, linearised at the true state.  A direction the factors do not observe keeps exactly the prior's
variance σ_w²; an observed one drops far below it.  Covariances are in X's body frame, [ω; v].
"""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import G, X

import manipgraph as mg
from manipgraph import se3
from manipgraph.factors.tactile_contact import tactile_contact
from manipgraph.factors.tactile_patch import tactile_patch
from manipgraph.records import ContactPoints, TactilePatch
from manipgraph.testing import grid_patch, random_chain

CUBE = mg.objects.get("rubiks_cube")
CAN = mg.objects.get("tomato_soup_can")
HALF = CUBE.extent[0] / 2
SIGMA_W = 1.0  # weak prior on X: rad and m alike, so unobserved directions are eigenvectors


def object_marginal(values: gtsam.Values, factors) -> np.ndarray:
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(G(0), values.atPose3(G(0)), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    graph.add(gtsam.PriorFactorPose3(X(0), values.atPose3(X(0)), gtsam.noiseModel.Isotropic.Sigma(6, SIGMA_W)))
    for f in factors:
        graph.add(f.factor)
    return gtsam.Marginals(graph, values).marginalCovariance(X(0))


def unobserved(cov: np.ndarray) -> int:
    """Number of directions left at the prior's variance; every other one must be far below it."""
    eig = np.linalg.eigvalsh(cov) / SIGMA_W**2
    at_prior = np.abs(eig - 1.0) < 1e-6
    assert np.all(eig[~at_prior] < 1e-3), f"partially observed directions: {eig}"
    return int(at_prior.sum())


def assert_prior_block(cov: np.ndarray, axes: list[int]) -> None:
    """The listed body-frame axes are unobserved: their block is σ_w² I and uncorrelated with the rest."""
    assert np.allclose(cov[np.ix_(axes, axes)], SIGMA_W**2 * np.eye(len(axes)), rtol=1e-6, atol=1e-12)
    rest = [i for i in range(6) if i not in axes]
    assert np.allclose(cov[np.ix_(axes, rest)], 0.0, atol=1e-9)


def patch_factor(values, mount, S_T_O, p_O, model, sigma=1e-4):
    rec = TactilePatch(p_S=se3.transform_points(S_T_O, p_O), sigma=sigma)
    return tactile_patch(G(0), X(0), rec, model, mount=mount)


def test_a_flat_patch_on_a_box_face_leaves_three_directions():
    """Top face (normal z of O): the in-plane translations x, y and the yaw about z stay at the prior."""
    values, mount, S_T_O = random_chain(np.random.default_rng(61))
    cov = object_marginal(values, [patch_factor(values, mount, S_T_O, grid_patch() + [0.004, -0.002, HALF], CUBE)])
    assert unobserved(cov) == 3
    assert_prior_block(cov, [2, 3, 4])  # ω_z, t_x, t_y


def test_a_patch_on_the_can_side_leaves_axis_translation_and_yaw():
    """A curved patch on the tomato-soup can (seed experiment of the Tiago GelSight thesis): z and yaw stay."""
    values, mount, S_T_O = random_chain(np.random.default_rng(62))
    phi, z = np.meshgrid(np.linspace(-0.2, 0.2, 10), np.linspace(-0.006, 0.006, 10))
    r = CAN.extent[0] / 2
    p_O = np.stack([r * np.cos(phi.ravel()), r * np.sin(phi.ravel()), z.ravel()], axis=1)
    cov = object_marginal(values, [patch_factor(values, mount, S_T_O, p_O, CAN)])
    assert unobserved(cov) == 2
    assert_prior_block(cov, [2, 5])  # ω_z, t_z


CORNER = np.array([[HALF, 0.012, 0.008], [0.010, HALF, 0.015], [0.014, 0.009, HALF]])


@pytest.mark.parametrize("normals, expected", [(True, 0), (False, 3)])
def test_three_contacts_at_a_box_corner(normals, expected):
    """Three non-collinear contacts on the three faces of a corner: with normals they fix the full pose;
    points alone give three distances — three directions stay."""
    values, mount, S_T_O = random_chain(np.random.default_rng(63))
    n_S = se3.rotate_vectors(S_T_O, np.eye(3)) if normals else None
    rec = ContactPoints(p_S=se3.transform_points(S_T_O, CORNER), n_S=n_S, sigma=1e-4)
    f = tactile_contact(G(0), X(0), rec, CUBE, mount=mount, sigma_normal=0.01 if normals else None)
    assert unobserved(object_marginal(values, [f])) == expected


def test_three_patches_on_three_faces_fix_the_pose():
    values, mount, S_T_O = random_chain(np.random.default_rng(64))
    grid = grid_patch(0.005, 6)
    faces = [grid[:, [2, 0, 1]] + [HALF, 0.01, 0.0], grid[:, [0, 2, 1]] + [0.0, HALF, -0.01], grid + [0.01, 0.0, HALF]]
    cov = object_marginal(values, [patch_factor(values, mount, S_T_O, p, CUBE) for p in faces])
    assert unobserved(cov) == 0


def test_a_parallel_grasp_constrains_exactly_what_it_observes():
    """Two fingers on opposite faces (x = ±h), four contacts each, each finger its own sensor: the grasp axis
    translation and the rotations about y and z are observed; t_y, t_z and the roll about x stay at the prior
    (SilRef eq. 3 handles this case by projection; here it falls out of the Jacobian)."""
    rng = np.random.default_rng(65)
    values, _, _ = random_chain(rng)
    W_T_G, W_T_O = values.atPose3(G(0)), values.atPose3(X(0))
    yz = np.array([[0.005, 0.004], [-0.006, 0.003], [0.002, -0.007], [-0.004, -0.005]])
    factors = []
    for side in (1.0, -1.0):
        G_T_S = se3.random_pose(rng, 0.5, 0.03)
        S_T_O = G_T_S.inverse().compose(W_T_G.inverse()).compose(W_T_O)
        p_O = np.column_stack([np.full(4, side * HALF), yz])
        rec = ContactPoints(p_S=se3.transform_points(S_T_O, p_O), sigma=1e-4)
        factors.append(tactile_contact(G(0), X(0), rec, CUBE, mount=G_T_S))
    cov = object_marginal(values, factors)
    assert unobserved(cov) == 3
    assert_prior_block(cov, [0, 4, 5])  # ω_x, t_y, t_z
