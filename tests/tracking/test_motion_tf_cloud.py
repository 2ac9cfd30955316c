"""/tf interpolated at a reading's stamp (never extrapolated beyond the rig's tolerance), the constant-pose motion
model between steps, and point clouds registered by ICP into pose factors — each on a small recording."""

from types import SimpleNamespace

import gtsam
import numpy as np
import pytest

from manipgraph import se3
from manipgraph.errors import MeasurementError
from manipgraph.io import rig as rig_file
from manipgraph.io.bag import BagReader, BagWriter, TfTree
from manipgraph.sim import detections
from manipgraph.tracking.pipeline import track


def _tf(parent: str, child: str, stamp: float, T: gtsam.Pose3):
    t, q = se3.translation(T), T.rotation().toQuaternion()
    sec, ns = divmod(int(round(stamp * 1e9)), 1_000_000_000)
    return SimpleNamespace(transforms=[SimpleNamespace(
        header=SimpleNamespace(frame_id=parent, stamp=SimpleNamespace(sec=sec, nanosec=ns)), child_frame_id=child,
        transform=SimpleNamespace(translation=SimpleNamespace(x=t[0], y=t[1], z=t[2]),
                                  rotation=SimpleNamespace(x=q.x(), y=q.y(), z=q.z(), w=q.w())))])


T0 = se3.pose(gtsam.Rot3.Rz(0.2).matrix(), [0.1, 0.0, 0.3])
T1 = se3.pose(gtsam.Rot3.Rz(1.0).matrix(), [0.5, 0.2, 0.3])


def test_tf_between_two_samples_is_the_constant_twist_path():
    tree = TfTree("world", tolerance=0.1)
    tree.add(_tf("world", "base", 0.0, se3.pose(t=[1.0, 0.0, 0.0])))  # static, under the dynamic one
    tree.add(_tf("base", "tool", 1.0, T0), static=False)
    tree.add(_tf("base", "tool", 3.0, T1), static=False)
    assert np.abs(se3.local(tree.lookup("tool", 1.0, "base"), T0)).max() < 1e-15  # exact at a sample
    mid = tree.lookup("tool", 1.5, "base")  # a quarter of the way: a rotation about z by 0.2 + 0.25 · 0.8
    assert abs(gtsam.Rot3.Logmap(mid.rotation())[2] - 0.4) < 1e-12
    expected = T0.compose(gtsam.Pose3.Expmap(0.25 * gtsam.Pose3.Logmap(T0.between(T1))))
    assert np.abs(se3.local(expected, mid)).max() < 1e-15
    assert np.allclose(se3.translation(tree.lookup("tool", 1.5)), se3.translation(mid) + [1.0, 0.0, 0.0])
    assert np.abs(se3.local(tree.lookup("tool", 3.05, "base"), T1)).max() < 1e-15  # held within the tolerance
    with pytest.raises(MeasurementError, match=r"'tool' at 3\.2.* after its last /tf sample.*tf_tolerance 0\.1"):
        tree.lookup("tool", 3.2, "base")
    early = TfTree("world", tolerance=0.1)
    early.add(_tf("world", "tool", 1.0, T0), static=False)
    with pytest.raises(MeasurementError, match="before its first /tf sample"):
        early.lookup("tool", 0.5)
    with pytest.raises(MeasurementError, match="not newer"):
        early.add(_tf("world", "tool", 1.0, T1), static=False)


def _range_rig(**extra):
    return rig_file.parse({"object": {"name": "rubiks_cube"}, "ranges": [
        {"name": "tof", "topic": "/tof", "frame": "tof", "mount_frame": "gripper", "sigma": 0.001}], **extra})


def test_a_range_waits_for_the_next_transform_and_is_placed_between_the_two(tmp_path):
    """The Range at 1.5 s is logged before the /tf sample at 3 s: the reader holds it until /tf passes its stamp."""
    path = tmp_path / "b"
    with BagWriter(path) as bag:
        bag.transforms("gripper", {"tof": T0}, 1.0, static=False)
        bag.range("/tof", "tof", 1.5, 0.05, 0.1)
        bag.range("/tof", "tof", 2.0, np.inf, 0.1)
        bag.transforms("gripper", {"tof": T1}, 3.0, static=False)
        bag.range("/tof", "tof", 3.5, 0.05, 0.1)
    readings = list(BagReader(path, _range_rig(tf_tolerance=0.6)))
    assert [r.stamp for r in readings] == [1.5, 2.0, 3.5]
    mid = T0.compose(gtsam.Pose3.Expmap(0.25 * gtsam.Pose3.Logmap(T0.between(T1))))
    beams = readings[0].record
    assert np.allclose(beams.origin_S[0], se3.translation(mid), atol=1e-12)
    assert np.allclose(beams.direction_S[0], mid.rotation().matrix()[:, 2], atol=1e-12)
    assert not readings[1].record.returned[0] and readings[1].record.range[0] == pytest.approx(0.1)  # +inf: none
    with pytest.raises(MeasurementError, match=r"/tof at 3\.5.*tf_tolerance 0\.0"):
        list(BagReader(path, _range_rig()))
    skipping = BagReader(path, _range_rig(policy={"missing_frame": "skip"}))
    assert [r.stamp for r in skipping] == [1.5, 2.0] and "never extrapolated" in skipping.skipped[0]


# ------------------------------------------------------------------ detections: the motion model
CAMERA, WORLD_T_CAMERA, COV = detections.CAMERA, detections.W_T_C, detections.COVARIANCE


def _detection_rig(**extra):
    return rig_file.parse(detections.rig_data(**extra))


def test_the_constant_pose_model_smooths_noisy_detections(tmp_path):
    path = detections.write(tmp_path / "d", 30)
    alone = track(path, _detection_rig(), tmp_path / "alone")
    walk = track(path, _detection_rig(motion={"model": "constant_pose", "sigma_rot": 0.05, "sigma_trans": 0.01}),
                 tmp_path / "walk")
    assert walk.errors["smoothed"]["ate_m"] < 0.6 * alone.errors["smoothed"]["ate_m"]
    assert walk.errors["online"]["ate_m"] < alone.errors["online"]["ate_m"]  # filtering helps too
    import json

    chi2 = json.loads((tmp_path / "walk" / "report.json").read_text())["smoothed"]["residuals"]
    assert chi2["constant_pose"]["factors"] == 29 and "constant_pose" not in json.loads(
        (tmp_path / "alone" / "report.json").read_text())["smoothed"]["residuals"]


def test_a_known_extrinsic_gives_the_estimate_of_a_tightly_held_one(tmp_path):
    path = detections.write(tmp_path / "d", 10)
    data = detections.rig_data(motion={"model": "constant_pose"})
    held = track(path, rig_file.parse(data), tmp_path / "held")
    known = track(path, rig_file.parse({**data, "cameras": [{**data["cameras"][0], "extrinsic": "known"}]}),
                  tmp_path / "known")
    gap = max(np.abs(se3.local(a, b)).max() for a, b in zip(held.smoothed, known.smoothed))
    assert 0 < gap < 1e-5  # the held camera's prior σ is 1e-6


def test_two_steps_under_the_random_walk_meet_in_closed_form(tmp_path):
    """Two detections with covariance Σ each, the walk's Q = Δt·diag(σ²) between: the smoothed pair is the
    information-weighted fusion; in the linear limit each moves toward the other by Σ/(2Σ + Q) of their gap."""
    path = tmp_path / "two"
    a = se3.pose(t=[0.5, 0.0, 0.0])
    b = se3.pose(t=[0.5, 0.004, 0.0])
    with BagWriter(path) as bag:
        bag.transforms("world", {CAMERA: WORLD_T_CAMERA})
        for t, T in ((0.0, a), (0.25, b)):
            bag.pose_with_covariance(detections.DETECTION, CAMERA, t, WORLD_T_CAMERA.between(T), COV)
    rig = _detection_rig(ground_truth=None, motion={"model": "constant_pose", "sigma_trans": 0.004})
    result = track(path, rig, tmp_path / "out")
    s2, q2 = 0.004 ** 2, 0.25 * 0.004 ** 2
    moved = se3.translation(result.smoothed[0])[1]  # the first detection's y is 0
    assert moved == pytest.approx(0.004 * s2 / (2 * s2 + q2), rel=1e-3)


# ------------------------------------------------------------------ clouds: ICP front-end → pose factors
def _cloud_bag(path, n=3):
    from manipgraph import objects
    from manipgraph.frontends.camera import depth_to_points
    from manipgraph.sim.camera import render_depth
    from manipgraph.sim.raycast import Raycaster

    K = np.array([[580.0, 0.0, 160.0], [0.0, 580.0, 120.0], [0.0, 0.0, 1.0]])
    cube, rng = objects.get("rubiks_cube"), np.random.default_rng(1)
    stamps, truth = detections.trajectory(n, 0.1)
    clouds = []
    with BagWriter(path) as bag:
        bag.transforms("world", {CAMERA: WORLD_T_CAMERA})
        for k, (T, t) in enumerate(zip(truth, stamps)):
            C_T_O = WORLD_T_CAMERA.between(T)
            if k == 0:  # one detection starts the track; the clouds carry it on
                bag.pose_with_covariance(detections.DETECTION, CAMERA, t, se3.perturb(C_T_O, COV, rng), COV)
            p_C = depth_to_points(render_depth(Raycaster(cube), C_T_O, K, (240, 320), sigma=1e-3, rng=rng), K)
            clouds.append(p_C.astype(np.float32).astype(float))
            bag.cloud("/points", CAMERA, t, p_C)
            bag.pose(detections.GROUND_TRUTH, "world", t, T)
    return path, truth, clouds


def test_clouds_become_icp_pose_factors(tmp_path):
    from manipgraph.frontends.icp import IcpRegistration

    path, truth, clouds = _cloud_bag(tmp_path / "c")
    rig = _detection_rig(clouds=[{"name": "depth", "topic": "/points", "frame": CAMERA, "sigma": 1e-3}])
    result = track(path, rig, tmp_path / "out")
    assert len(result.online) == 3 and not result.skipped
    # Step 1 has only its cloud: the pose factor is ICP from the previous online estimate, the camera held by TF.
    icp = IcpRegistration(rig.object_model(), max_correspondence_distance=0.01)
    # (a recorded cloud is registered with the point-to-surface cost: the bag does not say it is a depth image's)
    fit = icp.register(clouds[1], WORLD_T_CAMERA.between(result.online[0]), 1e-3, noise="surface")
    assert np.abs(se3.local(WORLD_T_CAMERA.compose(fit.M_T_O), result.online[1])).max() < 1e-5
    # The clouds pin the cube far tighter than the 4 mm detection (the cube's symmetries aside: position).
    assert all(np.linalg.norm(se3.translation(T) - se3.translation(E)) < 1.5e-3
               for T, E in zip(truth, result.smoothed))


def test_a_cloud_without_a_start_is_skipped_and_reported(tmp_path):
    path, _, _ = _cloud_bag(tmp_path / "c", n=1)
    rig = rig_file.parse({"object": {"name": "rubiks_cube"}, "policy": {"missing_topic": "skip"},
                          "cameras": [{"name": "cam", "topic": "/nothing", "frame": CAMERA}],
                          "clouds": [{"name": "depth", "topic": "/points", "frame": CAMERA}]})
    with pytest.raises(MeasurementError, match="no step"):
        track(path, rig, tmp_path / "out")
