"""Front-end overhead against calling open3d directly on the same clouds, and global-match time.

* ICP (``IcpRegistration.register``) on a 5,000-point camera cloud of the Rubik's
  cube and on a GelSight patch of the can, against open3d's own
  ``registration_icp`` (point-to-plane, same target cloud, threshold and
  criteria) followed by ``get_information_matrix_from_point_clouds`` — what a
  caller would write to get a pose and an information matrix.  Two front-end
  settings: a single open3d call (``median_factor=None``: the overhead is the
  validation, the SDF refinement and the covariance) and the default median
  rejector (one or two more warm-started open3d calls).
* Global match (``FeatureMatcher.match``, one RANSAC run) of the same 5,000-point
  cloud, against open3d FPFH + RANSAC + ICP written out directly with the same
  parameters.

``ratio`` = baseline time / front-end time (> 1: faster than calling open3d;
0.91 is the 10 % overhead target).
"""

from __future__ import annotations

import time

import gtsam
import numpy as np
import open3d as o3d

import manipgraph.objects as objects
from benchmarks._timing import row
from manipgraph import se3
from manipgraph.frontends.camera import depth_to_points
from manipgraph.frontends.icp import IcpRegistration
from manipgraph.frontends.matcher import FeatureMatcher
from manipgraph.frontends.tactile import depth_image_to_patch
from manipgraph.sim.camera import render_depth
from manipgraph.sim.raycast import Raycaster
from manipgraph.sim.tactile import render_tactile_depth

N_POINTS = 5000
REPEATS = 15
CAMERA_NOISE = 1e-3
TACTILE_NOISE = 3e-5
reg = o3d.pipelines.registration


def run(quick: bool = False) -> list[dict]:
    repeats = 1 if quick else REPEATS
    cube = objects.get("rubiks_cube")
    can = objects.get("tomato_soup_can")
    rng = np.random.default_rng(0)
    cube_truth, cube_cloud = _camera_cloud(cube, rng)
    can_truth, can_patch = _gelsight_patch(can, rng)
    rows = []
    for label, model, truth, cloud, sigma in (("cube camera cloud", cube, cube_truth, cube_cloud, CAMERA_NOISE),
                                              ("can GelSight patch", can, can_truth, can_patch, TACTILE_NOISE)):
        init = se3.retract(truth, np.array([0.02, -0.02, 0.01, 2e-3, -1e-3, 1e-3]))
        for setting, kwargs in (("single open3d call, no median rejector", {"median_factor": None}),
                                ("median rejector", {})):
            icp = IcpRegistration(model, **kwargs)
            value, direct = _median_times(
                lambda icp=icp, cloud=cloud, init=init, sigma=sigma: icp.register(cloud, init, sigma),
                lambda icp=icp, cloud=cloud, init=init, sigma=sigma: _open3d_icp(icp, cloud, init, sigma), repeats)
            rows.append(row(f"frontends.icp {label} ({len(cloud)} pts, {setting})", value * 1e3, "ms",
                            "open3d registration_icp + get_information_matrix", direct * 1e3, lower_is_better=True))
    matcher = FeatureMatcher(cube, n_runs=1, ransac_iterations=3000 if quick else 30000)
    value, direct = _median_times(lambda: matcher.match(cube_cloud, CAMERA_NOISE),
                                  lambda: _open3d_global(matcher, cube_cloud), 1 if quick else 3)
    rows.append(row(f"frontends.matcher global match ({len(cube_cloud)} pts, FPFH+RANSAC+ICP)", value * 1e3, "ms",
                    "open3d FPFH + RANSAC + ICP direct", direct * 1e3, lower_is_better=True))
    return rows


def _camera_cloud(model, rng):
    K = np.array([[600.0, 0.0, 160.0], [0.0, 600.0, 120.0], [0.0, 0.0, 1.0]])
    C_T_O = se3.pose(gtsam.Rot3.Ypr(0.6, -0.5, 0.8).matrix(), [0.0, 0.0, 0.3])
    p_C = depth_to_points(render_depth(Raycaster(model), C_T_O, K, (240, 320), sigma=CAMERA_NOISE, rng=rng), K)
    return C_T_O, p_C[rng.choice(len(p_C), N_POINTS, replace=False)]


def _gelsight_patch(model, rng):
    n = np.array([1.0, 0.0, 0.0])
    O_T_S = se3.pose(np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], -n]), 0.029 * n)
    S_T_O = O_T_S.inverse()
    image = render_tactile_depth(Raycaster(model), S_T_O, (60, 80), 1.5e-4, 2e-3, sigma=TACTILE_NOISE, rng=rng)
    return S_T_O, depth_image_to_patch(image, sigma=TACTILE_NOISE, stride=2).p_S


def _open3d_icp(icp: IcpRegistration, cloud, init, sigma):
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(cloud)))
    result = reg.registration_icp(source, icp.target, icp.max_correspondence_distance, init.inverse().matrix(),
                                  reg.TransformationEstimationPointToPlane(),
                                  reg.ICPConvergenceCriteria(1e-6, 1e-6, 50))
    info = reg.get_information_matrix_from_point_clouds(source, icp.target, icp.max_correspondence_distance,
                                                        result.transformation)
    return result.transformation, info / sigma ** 2


def _open3d_global(matcher: FeatureMatcher, cloud):
    v = matcher.voxel_size
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(cloud)))
    down = source.voxel_down_sample(v)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * v, max_nn=30))
    down.orient_normals_towards_camera_location(np.zeros(3))
    fpfh = reg.compute_fpfh_feature(down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * v, max_nn=100))
    o3d.utility.random.seed(0)
    coarse = reg.registration_ransac_based_on_feature_matching(
        down, matcher.target, fpfh, matcher.target_fpfh, False, 1.5 * v,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(1.5 * v)],
        reg.RANSACConvergenceCriteria(30000, 0.999))
    return reg.registration_icp(source, matcher.icp.target, 2 * v, coarse.transformation,
                                reg.TransformationEstimationPointToPlane(), reg.ICPConvergenceCriteria(1e-6, 1e-6, 50))


def _median_times(front_end, baseline, repeats: int) -> tuple[float, float]:
    """Median seconds of each, timed alternately so that load from other processes hits both alike."""
    times = {front_end: [], baseline: []}
    for _ in range(repeats):
        for fn in (front_end, baseline):
            start = time.perf_counter()
            fn()
            times[fn].append(time.perf_counter() - start)
    return float(np.median(times[front_end])), float(np.median(times[baseline]))
