"""Global matcher: FPFH + RANSAC + ICP recovers a cube up to its symmetry group; hypotheses are classes."""

import gtsam
import numpy as np
import pytest

import manipgraph.objects as objects
from manipgraph import se3
from manipgraph.errors import EstimationError, MeasurementError
from manipgraph.frontends.camera import depth_to_points
from manipgraph.frontends.matcher import FeatureMatcher
from manipgraph.objects import Symmetry, axis_angle
from manipgraph.sim.camera import render_depth
from manipgraph.sim.raycast import Raycaster

K = np.array([[600.0, 0.0, 160.0], [0.0, 600.0, 120.0], [0.0, 0.0, 1.0]])
SHAPE = (240, 320)  # a crop around the object: the cube spans ~50 px, the cup ~170 px
NOISE = 1e-3


def _view(raycaster, rng, distance):
    C_T_O = se3.pose(gtsam.Rot3.Expmap(rng.normal(size=3) * 3.0).matrix(),
                     [rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), distance])
    return C_T_O, depth_to_points(render_depth(raycaster, C_T_O, K, SHAPE, sigma=NOISE, rng=rng), K)


@pytest.fixture(scope="module")
def calibration_cube():
    return objects.get("calibration_cube")


def test_cube_pose_recovered_up_to_its_24_rotations(calibration_cube):
    """≥ 95 % success over 20 seeded partial depth clouds at 1 mm noise (the calibration cubes of the
    RGB-D/proximity thesis), judged on the symmetry-nearest truth."""
    raycaster = Raycaster(calibration_cube)
    matcher = FeatureMatcher(calibration_cube, n_runs=1, ransac_iterations=20000)
    successes = 0
    for seed in range(20):
        C_T_O, p_C = _view(raycaster, np.random.default_rng(seed), 0.3)
        best = matcher.match(p_C, NOISE)[0].M_T_O
        R_near = calibration_cube.symmetry.closest(se3.rotation(C_T_O), se3.rotation(best))
        rot_err = np.degrees(se3.rotation_angle(R_near.T @ se3.rotation(best)))
        t_err = np.linalg.norm(se3.translation(best) - se3.translation(C_T_O))
        successes += bool(rot_err < 3.0 and t_err < 1.5e-3)
    assert successes >= 19


def test_symmetric_candidates_form_one_class(calibration_cube):
    raycaster = Raycaster(calibration_cube)
    C_T_O, p_C = _view(raycaster, np.random.default_rng(7), 0.3)
    hypotheses = FeatureMatcher(calibration_cube, n_runs=3, ransac_iterations=20000, seed=5).match(p_C, NOISE)
    assert len(hypotheses) == 1 and hypotheses[0].support == 3
    equivalents = hypotheses[0].equivalents()
    assert len(equivalents) == 24
    assert min(np.linalg.norm(gtsam.Pose3.Logmap(C_T_O.between(T))) for T in equivalents) < 0.05


def test_equivalence_is_modulo_symmetry_only(calibration_cube):
    matcher = FeatureMatcher(calibration_cube, n_runs=1)
    T = se3.pose(gtsam.Rot3.Ypr(0.2, -0.4, 1.0).matrix(), [0.0, 0.05, 0.3])
    quarter = se3.pose(gtsam.Rot3.Rx(np.pi / 2).matrix())
    assert matcher.equivalent(T, T.compose(quarter))  # a cube symmetry
    assert not matcher.equivalent(T, T.compose(se3.pose(gtsam.Rot3.Rx(np.pi / 4).matrix())))
    assert not matcher.equivalent(T, se3.pose(se3.rotation(T), se3.translation(T) + [0.01, 0.0, 0.0]))


def test_seeded_runs_are_reproducible(calibration_cube):
    raycaster = Raycaster(calibration_cube)
    _, p_C = _view(raycaster, np.random.default_rng(3), 0.3)
    a = FeatureMatcher(calibration_cube, n_runs=1, ransac_iterations=5000, seed=11).match(p_C, NOISE)[0]
    b = FeatureMatcher(calibration_cube, n_runs=1, ransac_iterations=5000, seed=11).match(p_C, NOISE)[0]
    assert np.allclose(a.M_T_O.matrix(), b.M_T_O.matrix(), atol=1e-9)


def test_asymmetric_object_gets_its_single_pose():
    cup = objects.get("cup")  # the handle breaks the symmetry
    raycaster = Raycaster(cup)
    C_T_O, p_C = _view(raycaster, np.random.default_rng(1), 0.45)
    best = FeatureMatcher(cup, n_runs=2, ransac_iterations=20000).match(p_C, NOISE)[0]
    err = se3.local(C_T_O, best.M_T_O)
    assert np.linalg.norm(err[:3]) < np.radians(3.0) and np.linalg.norm(err[3:]) < 2e-3


def test_bad_inputs_are_refused(calibration_cube):
    matcher = FeatureMatcher(calibration_cube, n_runs=1)
    with pytest.raises(MeasurementError, match="at least"):
        matcher.match(np.zeros((3, 3)), NOISE)
    with pytest.raises(MeasurementError, match="NaN"):
        matcher.match(np.full((50, 3), np.nan), NOISE)
    raycaster = Raycaster(calibration_cube)
    _, p_C = _view(raycaster, np.random.default_rng(0), 0.3)
    with pytest.raises(MeasurementError, match="millimetres"):
        matcher.match(p_C * 1e3, NOISE)
    with pytest.raises(EstimationError):
        matcher.match(np.random.default_rng(0).uniform(-0.1, 0.1, (400, 3)) + [0, 0, 0.5], NOISE)


def test_a_declared_mesh_symmetry_makes_symmetric_poses_one_hypothesis_class():
    import trimesh

    mesh = trimesh.creation.box(extents=[40.0, 40.0, 40.0])
    T = se3.pose(axis_angle([0.3, -0.5, 0.8], 0.9), [0.1, 0.0, 0.5])
    turned = se3.pose(se3.rotation(T) @ axis_angle([0, 1, 0], np.pi / 2), se3.translation(T))
    declared = FeatureMatcher(objects.from_mesh(mesh, units="mm", symmetry=Symmetry.cube()), n_runs=1)
    plain = FeatureMatcher(objects.from_mesh(mesh, units="mm"), n_runs=1)
    assert declared.equivalent(T, turned) and not plain.equivalent(T, turned)


@pytest.mark.parametrize("index", [0, 17])
def test_score_separates_a_pose_from_its_flip_where_fitness_cannot(index):
    """Random pybullet shapes seen by a Kinect-class camera (1.5 mm): ICP converges on the 180° flip about
    O's y axis with fitness 1.000, as at the true pose; the score ranks the true pose first."""
    from pathlib import Path

    import pybullet_data

    shape = objects.from_urdf(Path(pybullet_data.getDataPath()) / "random_urdfs" / f"{index:03d}" / f"{index:03d}.urdf")
    C_T_O = se3.pose(gtsam.Rot3.Ypr(0.3, -0.5, 2.0).matrix(), [0.0, 0.0, 0.7])
    Kk = np.array([[580.0, 0.0, 160.0], [0.0, 580.0, 120.0], [0.0, 0.0, 1.0]])
    p_C = depth_to_points(render_depth(Raycaster(shape), C_T_O, Kk, SHAPE, sigma=1.5e-3,
                                       rng=np.random.default_rng(0)), Kk)
    matcher = FeatureMatcher(shape, n_runs=1, ransac_iterations=100)
    true = matcher.icp.register(p_C, C_T_O, 1.5e-3)
    flip = matcher.icp.register(p_C, C_T_O.compose(se3.pose(axis_angle([0, 1, 0], np.pi))), 1.5e-3)
    assert se3.rotation_angle(se3.rotation(true.M_T_O).T @ se3.rotation(flip.M_T_O)) > np.radians(170.0)
    assert true.fitness == flip.fitness == 1.0  # the old ranking: a tie
    origin = np.zeros(3)
    assert matcher.score(p_C, true.M_T_O, 1.5e-3, origin) > matcher.score(p_C, flip.M_T_O, 1.5e-3, origin) + 0.02
