"""Pose-error metrics: ADD, ADD-S, Δp/Δω (the in-hand RGB+GelSight paper, eq. 1), symmetry-aware and per-axis errors."""

import gtsam
import numpy as np
import pytest

from manipgraph import metrics, objects, se3
from manipgraph.errors import MeasurementError
from manipgraph.objects import Symmetry, axis_angle, get
from manipgraph.units import deg, mm


def rot(axis, angle) -> gtsam.Pose3:
    return se3.pose(axis_angle(axis, angle))


@pytest.fixture
def T_true(rng) -> gtsam.Pose3:
    return se3.random_pose(rng, sigma_rot=1.0, sigma_t=0.3)


def symmetric_point_set(model):
    """The model's samples closed under its discrete symmetry group (so ADD-S can be exactly 0)."""
    p, _ = model.surface_samples(500, seed=0)
    return np.concatenate([p @ S.T for S in model.symmetry.rotations])


def test_add_s_of_cube_turned_90_deg_about_z_is_zero_but_add_is_not(T_true):
    cube = get("rubiks_cube")
    points = symmetric_point_set(cube)
    T_est = T_true.compose(rot([0, 0, 1], np.pi / 2))
    assert metrics.add_s(points, T_true, T_est) < 1e-12
    assert metrics.add(points, T_true, T_est) > mm(20.0)
    assert metrics.add_symmetric(points, T_true, T_est, cube.symmetry) < 1e-12
    assert metrics.rotation_error(T_true, T_est) == pytest.approx(np.pi / 2)
    assert metrics.rotation_error(T_true, T_est, cube.symmetry) == pytest.approx(0.0, abs=1e-7)


def test_add_of_pure_translation_is_its_length_and_add_s_never_exceeds_add(T_true, rng):
    can = get("tomato_soup_can")
    offset = np.array([0.003, -0.004, 0.0])
    T_est = se3.pose(se3.rotation(T_true), se3.translation(T_true) + offset)
    assert metrics.add(can, T_true, T_est) == pytest.approx(mm(5.0))
    assert metrics.position_error(T_true, T_est) == pytest.approx(mm(5.0))
    for _ in range(10):
        T_est = se3.perturb(T_true, np.diag([0.1] * 3 + [0.01] * 3), rng)
        assert metrics.add_s(can, T_true, T_est) <= metrics.add(can, T_true, T_est) + 1e-12


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [1, 2, 3]])
def test_rotation_error_of_30_deg_turn_is_30_deg(axis, T_true):
    T_est = T_true.compose(rot(axis, deg(30.0)))
    assert metrics.rotation_error(T_true, T_est) == pytest.approx(deg(30.0), abs=1e-9)
    assert metrics.position_error(T_true, T_est) == pytest.approx(0.0, abs=1e-12)
    # eq. (1) is symmetric in its arguments and ignores the order of the composition
    assert metrics.rotation_error(T_est, T_true) == pytest.approx(deg(30.0), abs=1e-9)
    T_left = se3.pose(axis_angle(axis, deg(30.0)) @ se3.rotation(T_true), se3.translation(T_true))
    assert metrics.rotation_error(T_true, T_left) == pytest.approx(deg(30.0), abs=1e-9)


@pytest.mark.parametrize("yaw", [0.3, 1.7, -2.9])
def test_symmetry_aware_rotation_error_ignores_can_yaw_and_flip(yaw, T_true):
    can = get("tomato_soup_can")
    T_yaw = T_true.compose(rot([0, 0, 1], yaw))
    assert metrics.rotation_error(T_true, T_yaw) == pytest.approx(abs(yaw))
    assert metrics.rotation_error(T_true, T_yaw, can.symmetry) == pytest.approx(0.0, abs=1e-7)
    np.testing.assert_allclose(metrics.per_axis_error(T_true, T_yaw, can.symmetry), 0.0, atol=1e-7)
    T_flip = T_yaw.compose(rot([1, 0, 0], np.pi))
    assert metrics.rotation_error(T_true, T_flip, can.symmetry) == pytest.approx(0.0, abs=1e-7)
    # a tilt is never hidden by the symmetry
    T_tilt = T_yaw.compose(rot([0, 1, 0], 0.2))
    assert metrics.rotation_error(T_true, T_tilt, can.symmetry) == pytest.approx(0.2, abs=1e-9)


def test_test_tube_has_no_flip_and_two_cubes_object_is_ambiguous_end_to_end(T_true):
    tube = get("test_tube")
    flipped = T_true.compose(rot([1, 0, 0], np.pi))
    assert metrics.rotation_error(T_true, flipped, tube.symmetry) == pytest.approx(np.pi, abs=1e-7)
    two = get("two_cubes_handle")
    swapped = T_true.compose(rot([0, 0, 1], np.pi))
    assert metrics.rotation_error(T_true, swapped, two.symmetry) == pytest.approx(0.0, abs=1e-7)
    assert metrics.rotation_error(T_true, T_true.compose(rot([0, 0, 1], np.pi / 2)), two.symmetry) == pytest.approx(np.pi / 2)


def test_continuous_symmetry_minimum_matches_brute_force(rng):
    for sym in (Symmetry.cylinder(flip=True), Symmetry.cylinder((1.0, 1.0, 0.0), flip=False)):
        for _ in range(20):
            T_a, T_b = se3.random_pose(rng), se3.random_pose(rng)
            exact = metrics.rotation_error(T_a, T_b, sym)
            R_sym = se3.rotation(T_a) @ sym.representatives(3600)
            brute = np.min(se3.rotation_angle(se3.rotation(T_b) @ np.transpose(R_sym, (0, 2, 1))))
            assert exact <= brute + 1e-9
            assert exact == pytest.approx(brute, abs=deg(0.06))


def test_per_axis_error_of_known_offset_and_rmsd(T_true):
    offset = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.01, -0.02, 0.03), np.array([0.001, -0.002, 0.003]))
    e = metrics.per_axis_error(T_true, T_true.compose(offset))
    np.testing.assert_allclose(e, [0.001, -0.002, 0.003, 0.01, -0.02, 0.03], atol=1e-12)
    assert metrics.rmsd(e, axes=("x", "z")) == pytest.approx(np.sqrt((0.001**2 + 0.003**2) / 2))
    assert metrics.rmsd(np.stack([e, 2 * e]), axes=("y",)) == pytest.approx(np.sqrt((0.002**2 + 0.004**2) / 2))


def test_bad_metric_inputs_name_the_argument(T_true):
    with pytest.raises(MeasurementError, match="T_est must be a gtsam.Pose3"):
        metrics.position_error(T_true, np.eye(4))
    with pytest.raises(MeasurementError, match="axes must be"):
        metrics.rmsd(np.zeros(6), axes=("w",))
    with pytest.raises(MeasurementError, match=r"errors must have shape \(6,\)"):
        metrics.rmsd(np.zeros(3))
    with pytest.raises(MeasurementError, match="points_O"):
        metrics.add(np.zeros((4, 2)), T_true, T_true)


def test_a_declared_mesh_symmetry_is_honoured_as_for_the_primitive():
    import trimesh

    mesh = objects.from_mesh(trimesh.creation.cylinder(radius=30.0, height=100.0), units="mm",
                             symmetry=Symmetry.cylinder())
    T = se3.pose(axis_angle([0.2, 0.4, -0.6], 1.1), [0.3, 0.1, 0.7])
    spun = se3.pose(se3.rotation(T) @ axis_angle([0, 0, 1], 1.3), se3.translation(T))
    for model in (mesh, objects.get("tomato_soup_can")):
        assert metrics.rotation_error(T, spun, model.symmetry) == pytest.approx(0.0, abs=1e-7)
        assert np.allclose(metrics.per_axis_error(T, spun, model.symmetry), 0.0, atol=1e-7)
    assert metrics.rotation_error(T, spun) == pytest.approx(1.3)
