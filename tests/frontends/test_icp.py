"""ICP front-end: covariance directions, consistency, fusion behaviour and refusals."""

import gtsam
import numpy as np
import pytest
from scipy.stats import chi2

from manipgraph import se3
from manipgraph.errors import ConfigError, EstimationError, MeasurementError
from manipgraph.frontends.icp import IcpRegistration
from manipgraph.frontends.tactile import depth_image_to_patch
from manipgraph.sim.tactile import render_tactile_depth
from manipgraph.units import mm
from tests.frontends.pads import PAD_MAX_DEPTH, PAD_PITCH, PAD_SHAPE, can_pad_pose, pad_pose_on_surface

SIGMA = 3e-5  # GelSight depth noise, metres


def _patch(raycaster, S_T_O, rng, stride=3, sigma=SIGMA):
    image = render_tactile_depth(raycaster, S_T_O, PAD_SHAPE, PAD_PITCH, PAD_MAX_DEPTH, sigma=sigma, rng=rng)
    return depth_image_to_patch(image, sigma=sigma, stride=stride)


def _init(truth, rng, rot=0.03, trans=2e-3):
    return se3.retract(truth, np.concatenate([rng.uniform(-rot, rot, 3), rng.uniform(-trans, trans, 3)]))


def _angle_deg(u, v):
    return np.degrees(np.arccos(min(1.0, abs(float(u @ v)) / np.linalg.norm(u) / np.linalg.norm(v))))


@pytest.fixture(scope="module")
def can_icp(can):
    return IcpRegistration(can)


def test_can_patch_leaves_axis_translation_and_yaw_unobserved(can_icp, can_raycaster, rng):
    truth = can_pad_pose(phi=0.7, height=0.02, alpha=0.4)
    patch = _patch(can_raycaster, truth, rng)
    init = _init(truth, rng)
    result = can_icp.register(patch.p_S, init, patch.sigma)

    w, V = np.linalg.eigh(result.covariance)
    yaw, axis = np.eye(6)[2], np.eye(6)[5]  # body frame of O: the can axis is z
    assert _angle_deg(V[:, -1], yaw) < 10.0
    assert _angle_deg(V[:, -2], axis) < 10.0
    assert w[-2] > 0.5 and w[-3] < 1e-4  # huge (weak prior), then observed
    assert result.degenerate and result.unobserved.shape == (2, 6)
    assert result.eigenvalue_ratio < 1e-10
    # The data says nothing about them: those components stay at the initial pose ...
    drift = se3.local(init, result.M_T_O)
    assert abs(drift[2]) < 1e-4 and abs(drift[5]) < 1e-5  # vs. 0.03 rad and 2 mm of initial error
    # ... while the observed ones moved to the truth, within a few standard deviations.
    err = se3.local(truth, result.M_T_O)
    sd = np.sqrt(np.diag(result.covariance))
    assert np.all(np.abs(err[[0, 1, 3, 4]]) < 5 * sd[[0, 1, 3, 4]])
    assert result.fitness > 0.9 and result.n_inliers == patch.p_S.shape[0]


def test_box_corner_patch_is_full_rank(cube, cube_raycaster, rng):
    half = 0.0285
    corner, normal = np.full(3, half), np.ones(3) / np.sqrt(3.0)
    truth = pad_pose_on_surface(corner, normal, indent=1.5e-3, alpha=0.3)
    patch = _patch(cube_raycaster, truth, rng, stride=1)
    result = IcpRegistration(cube).register(patch.p_S, _init(truth, rng, rot=0.02, trans=5e-4), patch.sigma)
    assert not result.degenerate and result.unobserved.shape == (0, 6)
    assert result.eigenvalue_ratio > 1e-6
    assert np.linalg.eigvalsh(result.covariance).max() < 1e-2  # nothing near the weak prior's (1 m)²
    err = se3.local(truth, result.M_T_O)
    assert np.all(np.abs(err) < 5 * np.sqrt(np.diag(result.covariance)))


def test_covariance_is_consistent_on_the_observed_directions(can, can_raycaster):
    """NEES over seeded trials within the two-sided 99 % χ² bounds (4 observed dof per trial)."""
    icp = IcpRegistration(can)
    nees, dof = [], 0
    for seed in range(25):
        rng = np.random.default_rng(seed)
        truth = can_pad_pose(phi=rng.uniform(-np.pi, np.pi), height=rng.uniform(-0.03, 0.03),
                             indent=rng.uniform(0.8e-3, 1.5e-3), alpha=rng.uniform(-np.pi, np.pi))
        patch = _patch(can_raycaster, truth, rng, stride=4)
        result = icp.register(patch.p_S, _init(truth, rng), patch.sigma)
        err = se3.local(truth, result.M_T_O)
        nees.append(err @ result.information @ err)  # the information is null on the unobserved directions
        dof += 6 - result.unobserved.shape[0]
    assert dof == 25 * 4
    lo, hi = chi2.ppf([0.005, 0.995], dof)
    assert lo < sum(nees) < hi, f"ANEES {sum(nees) / 25:.2f} for 4 dof"


def test_fused_with_an_image_prior_the_patch_leaves_yaw_and_height_to_the_image(can_icp, can_raycaster, rng):
    """The principled "confidence rate" of the Tiago thesis: yaw and axis come from the image alone."""
    truth = can_pad_pose(phi=-1.2, height=-0.01)
    patch = _patch(can_raycaster, truth, rng)
    image_pose = _init(truth, rng)
    result = can_icp.register(patch.p_S, image_pose, patch.sigma)
    image_sigmas = np.array([0.05, 0.05, 0.05, 0.03, 0.03, 0.03])
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorPose3(0, image_pose, gtsam.noiseModel.Diagonal.Sigmas(image_sigmas)))
    graph.add(gtsam.PriorFactorPose3(0, result.M_T_O, gtsam.noiseModel.Gaussian.Covariance(result.covariance)))
    values.insert(0, image_pose)
    estimate = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    fused_sd = np.sqrt(np.diag(gtsam.Marginals(graph, estimate).marginalCovariance(0)))
    assert fused_sd[2] == pytest.approx(image_sigmas[2], rel=1e-3)
    assert fused_sd[5] == pytest.approx(image_sigmas[5], rel=1e-3)
    assert np.all(fused_sd[[0, 1]] < 0.2 * image_sigmas[[0, 1]])  # tilts; turning about the normal is weak
    assert np.all(fused_sd[[3, 4]] < 0.01 * image_sigmas[[3, 4]])  # the patch fixes the cross-axis position


def test_require_full_rank_refuses_the_can_patch(can, can_raycaster, rng):
    truth = can_pad_pose(phi=0.0, height=0.0)
    patch = _patch(can_raycaster, truth, rng)
    with pytest.raises(EstimationError, match="unobserved direction"):
        IcpRegistration(can, require_full_rank=True).register(patch.p_S, truth, patch.sigma)


@pytest.mark.parametrize("method", ["point_to_point", "generalized"])
def test_other_icp_variants_share_the_point_to_surface_covariance(method, can, can_raycaster, rng):
    truth = can_pad_pose(phi=2.0, height=0.01)
    patch = _patch(can_raycaster, truth, rng)
    result = IcpRegistration(can, method=method).register(patch.p_S, _init(truth, rng, rot=0.01, trans=5e-4),
                                                           patch.sigma)
    assert result.unobserved.shape[0] == 2  # point-to-point residuals would have claimed the sliding directions
    err = se3.local(truth, result.M_T_O)
    assert np.all(np.abs(err[[0, 1, 3, 4]]) < 5 * np.sqrt(np.diag(result.covariance))[[0, 1, 3, 4]])


def test_median_rejector_drops_outliers(cube, rng):
    """A pre-touch-like scan of two faces with 15 % gross outliers: they are rejected, the pose holds."""
    pts, normals = cube.surface_samples(3000, seed=3)
    keep = (normals[:, 0] > 0.9) | (normals[:, 1] > 0.9)
    scan_O = pts[keep][:400] + rng.normal(0.0, 1e-3, (400, 3)) * normals[keep][:400]
    outliers = rng.uniform(-0.03, 0.06, (60, 3)) + np.array([0.02, 0.02, 0.0])
    truth = se3.pose(gtsam.Rot3.Rz(0.3).matrix(), [0.1, -0.05, 0.02])
    p_M = se3.transform_points(truth, np.vstack([scan_O, outliers]))
    icp = IcpRegistration(cube, max_correspondence_distance=0.015)
    result = icp.register(p_M, _init(truth, rng, rot=0.05, trans=5e-3), 1e-3)
    assert result.n_inliers < 430  # most outliers rejected
    err = se3.local(truth, result.M_T_O)
    observed = np.abs(err) < 5 * np.sqrt(np.diag(result.covariance))
    assert observed.all()
    without = IcpRegistration(cube, max_correspondence_distance=0.015, median_factor=None)
    assert without.register(p_M, _init(truth, rng, rot=0.05, trans=5e-3), 1e-3).n_inliers > result.n_inliers


def test_detection_view_is_a_validated_pose_detection(can_icp, can_raycaster, rng):
    truth = can_pad_pose(phi=0.3, height=0.0)
    result = can_icp.register(_patch(can_raycaster, truth, rng).p_S, truth, SIGMA, stamp=2.5)
    detection = result.as_detection()
    assert detection.stamp == 2.5 and np.allclose(detection.covariance, result.covariance)


@pytest.mark.parametrize("points, message", [
    (np.zeros((0, 3)), "at least 10"),
    (np.full((5, 3), 0.01), "at least 10"),
    (np.array([[0.0, 0.0, np.nan]] * 20), "NaN"),
    (np.zeros((20, 2)), r"\(N, 3\)"),
])
def test_bad_clouds_are_refused(can_icp, points, message):
    with pytest.raises(MeasurementError, match=message):
        can_icp.register(points, gtsam.Pose3(), SIGMA)


def test_cloud_in_millimetres_is_refused(cube, cube_raycaster):
    from manipgraph.frontends.camera import depth_to_points
    from manipgraph.sim.camera import render_depth

    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    C_T_O = se3.pose(gtsam.Rot3.Ypr(0.3, 0.4, 0.5).matrix(), [0.0, 0.0, 0.4])
    p_C = depth_to_points(render_depth(cube_raycaster, C_T_O, K, (240, 320)), K)
    with pytest.raises(MeasurementError, match="millimetres"):
        IcpRegistration(cube).register(p_C * 1e3, C_T_O, 1e-3)


def test_no_convergence_is_an_error_not_a_pose(can, can_raycaster, rng):
    truth = can_pad_pose(phi=0.0, height=0.0)
    patch = _patch(can_raycaster, truth, rng)
    far = se3.pose(t=[0.0, 0.0, 0.02]).compose(truth)  # the can 2 cm beyond the pad
    with pytest.raises(EstimationError, match="did not converge"):
        IcpRegistration(can, max_correspondence_distance=mm(5)).register(patch.p_S, far, patch.sigma)


def test_bad_configuration_is_refused(can):
    with pytest.raises(ConfigError, match="method"):
        IcpRegistration(can, method="point_to_line")
    with pytest.raises(ConfigError, match="millimetres"):
        IcpRegistration(can, max_correspondence_distance=30.0)
    with pytest.raises(MeasurementError, match="sigma"):
        IcpRegistration(can).register(np.random.default_rng(0).normal(0, 0.01, (20, 3)), gtsam.Pose3(), 0.0)


def test_point_to_surface_jacobian_matches_central_differences(can, rng):
    """The Hessian's rows ∂d/∂ξ (right perturbation of M_T_O, [ω; v]) against numerical derivatives."""
    icp = IcpRegistration(can)
    for _ in range(20):
        M_T_O = se3.random_pose(rng, sigma_rot=1.0, sigma_t=0.05)
        p_O, _ = can.surface_samples(50, seed=int(rng.integers(1000)))
        p_M = se3.transform_points(M_T_O, p_O + rng.normal(0.0, 2e-3, p_O.shape))
        _, J = icp._residuals(M_T_O, p_M)
        h = 1e-7
        numeric = np.stack([(icp._residuals(se3.retract(M_T_O, h * e), p_M)[0]
                             - icp._residuals(se3.retract(M_T_O, -h * e), p_M)[0]) / (2 * h) for e in np.eye(6)],
                           axis=1)
        assert np.allclose(J, numeric, atol=1e-6)


def test_tof_edge_scan_registers_with_its_own_noise(cube, cube_raycaster, rng):
    """The pre-touch thesis's flow: ToF beams swept over two faces → hit points → ICP to the model."""
    from manipgraph.frontends.proximity_model import beam_points
    from manipgraph.sim.tof import TofSensor

    G_T_O = se3.pose(gtsam.Rot3.Rz(0.2).matrix(), [0.0, 0.0, 0.0])
    u = np.linspace(-0.02, 0.02, 21)  # three passes over each of two faces, inside the faces' x extent
    side = np.array([[x, -0.07, z] for z in (-0.015, 0.0, 0.015) for x in u])
    top = np.array([[x, y, 0.07] for y in (-0.015, 0.0, 0.015) for x in u])
    origins = se3.transform_points(G_T_O, np.vstack([side, top]))
    dirs = se3.rotate_vectors(G_T_O, np.vstack([np.tile([0.0, 1.0, 0.0], (63, 1)), np.tile([0.0, 0.0, -1.0], (63, 1))]))
    beams = TofSensor().simulate(cube_raycaster, G_T_O, origins, dirs, rng)
    assert beams.returned.all()
    result = IcpRegistration(cube).register(beam_points(beams), _init(G_T_O, rng, rot=0.03, trans=3e-3),
                                            beams.sigma)
    err = se3.local(G_T_O, result.M_T_O)
    assert err @ result.information @ err < chi2.ppf(0.999, 6 - result.unobserved.shape[0])
    assert result.fitness > 0.95
    # Two faces leave the slide along their common edge (x of O) unobserved.
    assert result.unobserved.shape[0] == 1 and _angle_deg(result.unobserved[0], np.eye(6)[3]) < 10.0


@pytest.mark.parametrize("declared", [False, True])
def test_a_declared_mesh_symmetry_leaves_its_turn_unobserved_as_for_the_primitive(declared, rng):
    import trimesh

    from manipgraph import objects
    from manipgraph.objects import Symmetry
    from manipgraph.sim.raycast import Raycaster

    mesh = trimesh.creation.cylinder(radius=30.0, height=100.0, sections=48)
    model = objects.from_mesh(mesh, units="mm", name="mesh_can", symmetry=Symmetry.cylinder() if declared else None)
    truth = can_pad_pose(phi=0.7, height=0.02, alpha=0.4)
    patch = _patch(Raycaster(model), truth, rng)
    result = IcpRegistration(model).register(patch.p_S, _init(truth, rng), patch.sigma)
    yaw = np.eye(6)[2]
    turn_unobserved = any(_angle_deg(u, yaw) < 1.0 for u in result.unobserved)
    assert turn_unobserved == declared  # the facets alone make the turn look observed
    if declared:
        assert abs(result.information[2] @ result.information[2]) < 1e-20  # projected out exactly


def _sphere_view(sigma, rng):
    """A 1.5 cm sphere 0.4 m in front of a camera (80 × 80 pixels), its depth cloud with ``sigma`` along the rays."""
    from manipgraph.frontends.camera import depth_to_points
    from manipgraph.objects import Sphere
    from manipgraph.sim.camera import render_depth
    from manipgraph.sim.raycast import Raycaster

    sphere = Sphere(0.015)
    K = np.array([[570.0, 0.0, 40.0], [0.0, 570.0, 40.0], [0.0, 0.0, 1.0]])
    C_T_O = se3.pose(t=[0.0, 0.0, 0.4])
    raycaster = Raycaster(sphere)
    return sphere, C_T_O, lambda: depth_to_points(render_depth(raycaster, C_T_O, K, (80, 80), sigma=sigma, rng=rng), K)


def test_range_residual_is_unbiased_where_the_point_to_surface_fit_is_not(rng):
    """Noise along the rays (3 mm) on a curved surface: each point lands outside by ε² sin²θ / 2R on average,
    so the point-to-surface fit puts the sphere nearer the camera by many of its own σ; the range residual
    (``noise="ray"``) is linear in the noise — its position errors are centred and their NEES is χ²(3)."""
    sphere, C_T_O, cloud = _sphere_view(3e-3, rng)
    icp = IcpRegistration(sphere)
    errors = {"surface": [], "ray": []}
    for _ in range(20):
        p_C = cloud()
        for noise, out in errors.items():
            m = icp.register(p_C, C_T_O, 3e-3, noise=noise)
            e = se3.local(C_T_O, m.M_T_O)[3:]
            out.append((e, m.covariance[3:, 3:]))
    for noise, out in errors.items():
        e = np.array([x for x, _ in out])
        sd = np.sqrt(np.mean([c[2, 2] for _, c in out]))
        z = e[:, 2].mean() / (sd / np.sqrt(len(out)))  # along the optical axis
        anees = np.mean([x @ np.linalg.solve(c, x) for x, c in out])
        if noise == "surface":
            assert abs(z) > 8.0 and anees > 2.0 * chi2.ppf(0.999, 60) / 20, (z, anees)
        else:
            assert abs(z) < 3.5 and chi2.ppf(0.001, 60) / 20 < anees < chi2.ppf(0.999, 60) / 20, (z, anees)


def test_a_depth_images_cloud_takes_the_range_residual_by_default(rng):
    """``depth_to_points`` returns points that know they were seen along rays from the camera centre: ICP uses
    the unbiased range residual on them unasked, and on the same points after a transform (no longer seen from
    the origin) the point-to-surface cost; an explicit ``noise=`` still decides."""
    sphere, C_T_O, cloud = _sphere_view(3e-3, rng)
    icp = IcpRegistration(sphere)
    p_C = cloud()
    default, ray = icp.register(p_C, C_T_O, 3e-3), icp.register(p_C, C_T_O, 3e-3, noise="ray")
    assert default.M_T_O.equals(ray.M_T_O, 1e-12)
    cropped = p_C[p_C[:, 0] > -0.01]  # a row selection is still a depth image's cloud
    assert icp.register(cropped, C_T_O, 3e-3).M_T_O.equals(icp.register(cropped, C_T_O, 3e-3, noise="ray").M_T_O,
                                                           1e-12)
    shifted = p_C + np.array([0.0, 0.0, 0.1])  # the camera moved back by 10 cm: not seen from this origin
    moved = se3.pose(t=[0.0, 0.0, 0.5])
    plain = icp.register(shifted, moved, 3e-3)
    assert plain.M_T_O.equals(icp.register(shifted, moved, 3e-3, noise="surface").M_T_O, 1e-12)
    assert not default.M_T_O.equals(icp.register(p_C, C_T_O, 3e-3, noise="surface").M_T_O, 1e-6)


def test_range_rows_match_central_differences(rng):
    """∂rᵢ/∂ξ = (∂dᵢ/∂ξ)/(∇dᵢ·uᵢ) at the hit point (right perturbation of M_T_O) against numerical derivatives
    of the ray-cast range, on the rays usable at every perturbed pose."""
    sphere, C_T_O, cloud = _sphere_view(1e-3, rng)
    icp = IcpRegistration(sphere)
    p_C = cloud()
    measured = np.linalg.norm(p_C, axis=1)
    u = p_C / measured[:, None]
    icp.register(p_C, C_T_O, 1e-3, noise="ray")  # builds the ray-casting scene
    for _ in range(5):
        M_T_O = se3.retract(C_T_O, rng.normal(0.0, [0.05] * 3 + [1e-3] * 3))
        r, J = icp._ranges(M_T_O, u, measured, 0.01)
        h = 1e-6
        plus = [icp._ranges(se3.retract(M_T_O, h * e), u, measured, 0.01)[0] for e in np.eye(6)]
        minus = [icp._ranges(se3.retract(M_T_O, -h * e), u, measured, 0.01)[0] for e in np.eye(6)]
        numeric = np.stack([(a - b) / (2 * h) for a, b in zip(plus, minus)], axis=1)
        rows = np.full((len(u), 6), np.nan)
        rows[np.isfinite(r)] = J
        ok = np.all(np.isfinite(numeric), axis=1) & np.isfinite(r)
        assert ok.sum() > 0.8 * np.isfinite(r).sum()
        assert np.allclose(rows[ok], numeric[ok], atol=1e-4, rtol=1e-3)


def test_unknown_noise_kind_is_a_configuration_error():
    sphere, C_T_O, cloud = _sphere_view(1e-3, np.random.default_rng(0))
    with pytest.raises(ConfigError, match="noise must be 'surface' or 'ray'"):
        IcpRegistration(sphere).register(cloud(), C_T_O, 1e-3, noise="rays")
