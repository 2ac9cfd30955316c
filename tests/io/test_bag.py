"""Bag readers and writers: every standard message comes back as its record; each defect of a recording is the
named MeasurementError, or a reported skip where the rig says so."""

import gtsam
import numpy as np
import pytest

from manipgraph import se3
from manipgraph.errors import ConfigError, MeasurementError
from manipgraph.io import bag, rig

RIG = {
    "object": {"name": "rubiks_cube"},
    "cameras": [{"name": "cam", "topic": "/cam/detection", "frame": "cam"}],
    "ranges": [{"name": "tof", "topic": "/tof", "frame": "tof", "sigma": 0.001}],
    "joints": [{"name": "arm", "topic": "/joint_states", "sigma": 0.002}],
    "clouds": [{"name": "depth", "topic": "/cam/points", "frame": "cam"}],
}


def _rig(**policy):
    return rig.parse({**RIG, "policy": policy})


def _write(path, fmt="ros2", *, cloud_scale=1.0, tf=True, stamps=(0.5, 1.0), rng=None):
    rng = rng or np.random.default_rng(0)
    W_T_cam, cam_T_O = se3.random_pose(rng, 1.0, 0.5), se3.random_pose(rng, 1.0, 0.5)
    A = rng.normal(size=(6, 6))
    cov = (A @ A.T + np.eye(6)) * 1e-4  # σ of a few cm and rad: a plausible detection (records refuse metres)
    points = rng.uniform(-0.5, 0.5, (50, 3)) + [0, 0, 1.0]
    with bag.BagWriter(path, fmt) as w:
        if tf:
            w.transforms("world", {"cam": W_T_cam, "tof": se3.random_pose(rng, 1.0, 0.5)})
        for t in stamps:
            w.pose_with_covariance("/cam/detection", "cam", t, cam_T_O, cov)
            w.range("/tof", "tof", t, 0.05, 0.3)
            w.joints("/joint_states", t, ("j1", "j2"), np.array([0.1, -0.2]))
            w.cloud("/cam/points", "cam", t, points * cloud_scale)
    return W_T_cam, cam_T_O, cov, points


@pytest.mark.parametrize("fmt", ["ros2", "mcap", "ros1"])
def test_messages_come_back_as_their_records(tmp_path, fmt):
    path = tmp_path / ("b.bag" if fmt == "ros1" else "b")
    W_T_cam, cam_T_O, cov, points = _write(path, fmt)
    readings = list(bag.BagReader(path, _rig()))
    assert [r.kind for r in readings[:4]] == ["detection", "range", "joints", "cloud"]
    assert [r.stamp for r in readings] == [0.5] * 4 + [1.0] * 4
    det = readings[0]
    assert np.abs(se3.local(det.record.C_T_O, cam_T_O)).max() < 1e-15
    assert np.abs(se3.local(det.W_T_F, W_T_cam)).max() < 1e-15
    assert np.allclose(det.record.covariance, cov, rtol=0, atol=1e-15 * np.abs(cov).max())  # written and read back
    assert readings[1].record.range[0] == pytest.approx(0.05, abs=1e-8)
    assert readings[2].record.names == ("j1", "j2") and np.array_equal(readings[2].record.q, [0.1, -0.2])
    assert np.allclose(readings[3].record.p_S, points, atol=1e-7)  # float32 cloud


def test_covariance_order_is_rotation_first():
    ros = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).ravel()  # x y z rx ry rz
    identity = gtsam.Pose3()
    assert np.array_equal(np.diag(bag.ros_to_gtsam_covariance(ros, identity)), [4, 5, 6, 1, 2, 3])
    assert np.array_equal(bag.gtsam_to_ros_covariance(bag.ros_to_gtsam_covariance(ros, identity), identity), ros)


def test_covariance_is_carried_from_the_header_frame_to_the_body_frame():
    """A pose turned 90° about z of its header frame: σ along the header's x is σ along the body's −y."""
    ros = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])  # x y z rx ry rz about the header frame's axes
    T = gtsam.Pose3(gtsam.Rot3.Rz(np.pi / 2), np.array([0.1, 0.2, 0.3]))
    cov = bag.ros_to_gtsam_covariance(ros.ravel(), T)
    assert np.allclose(np.diag(cov), [5, 4, 6, 2, 1, 3], atol=1e-12)  # [ω; v] about the body's axes
    assert np.allclose(bag.gtsam_to_ros_covariance(cov, T), ros.ravel(), atol=1e-12)


def test_millimetre_cloud_is_refused(tmp_path):
    _write(tmp_path / "b", cloud_scale=1000.0)
    with pytest.raises(MeasurementError, match=r"/cam/points.*millimetres"):
        list(bag.BagReader(tmp_path / "b", _rig()))


def test_missing_tf_frame_raises_or_is_reported(tmp_path):
    _write(tmp_path / "b", tf=False)
    with pytest.raises(MeasurementError, match=r"/cam/detection.*no transform from 'world' to frame 'cam'"):
        list(bag.BagReader(tmp_path / "b", _rig()))
    reader = bag.BagReader(tmp_path / "b", _rig(missing_frame="skip"))
    kinds = [r.kind for r in reader]
    assert kinds == ["joints", "joints"]  # only the world-independent messages
    assert len(reader.skipped) == 6 and all("no transform" in s for s in reader.skipped)


def test_duplicate_stamp_raises(tmp_path):
    _write(tmp_path / "b", stamps=(0.5, 0.5))
    with pytest.raises(MeasurementError, match=r"stamp 0\.500000000 s repeats"):
        list(bag.BagReader(tmp_path / "b", _rig()))


def test_topic_named_in_the_rig_but_absent(tmp_path):
    _write(tmp_path / "b")
    spec = {**RIG, "ground_truth": "/truth"}
    with pytest.raises(MeasurementError, match="topic /truth: named in the rig but absent"):
        list(bag.BagReader(tmp_path / "b", rig.parse(spec)))
    reader = bag.BagReader(tmp_path / "b", rig.parse({**spec, "policy": {"missing_topic": "skip"}}))
    assert len(list(reader)) == 8 and "/truth" in reader.skipped[0]


def test_nan_image_is_refused(tmp_path):
    spec = rig.parse({"object": {"name": "tomato_soup_can"},
                      "tactile": [{"name": "g", "topic": "/g/depth", "pose_topic": "/g/pose", "pixel_pitch": 2e-4,
                                   "max_depth": 1.5e-3, "depth_sigma": 2e-5, "patch_sigma": 1e-4}]})
    with bag.BagWriter(tmp_path / "b") as w:
        w.pose_with_covariance("/g/pose", "world", 0.0, se3.pose(), np.eye(6) * 1e-6)
        w.depth_image("/g/depth", "g", 0.0, np.full((30, 40), np.nan), encoding="32FC1")
    with pytest.raises(MeasurementError, match=r"/g/depth at 0\.000000000 s: depth: contains NaN"):
        list(bag.BagReader(tmp_path / "b", spec))


def test_unknown_image_encoding_raises_or_is_reported(tmp_path):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    spec = {"object": {"name": "tomato_soup_can"},
            "tactile": [{"name": "g", "topic": "/g/depth", "pose_topic": "/g/pose", "pixel_pitch": 2e-4,
                         "max_depth": 1.5e-3, "depth_sigma": 2e-5, "patch_sigma": 1e-4}],
            "policy": {"missing_topic": "skip"}}
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="g")
    image = T["sensor_msgs/msg/Image"](header=header, height=2, width=2, encoding="16UC1", is_bigendian=0, step=4,
                                       data=np.zeros(8, dtype=np.uint8))
    with Writer(tmp_path / "b", version=9) as w:
        conn = w.add_connection("/g/depth", image.__msgtype__, typestore=store)
        w.write(conn, 10**9, store.serialize_cdr(image, image.__msgtype__))
    with pytest.raises(MeasurementError, match=r"/g/depth at 1\.000000000 s: image encoding '16UC1'"):
        list(bag.BagReader(tmp_path / "b", rig.parse(spec)))
    reader = bag.BagReader(tmp_path / "b", rig.parse({**spec, "policy": {"missing_topic": "skip",
                                                                         "unknown_encoding": "skip"}}))
    assert list(reader) == [] and any("16UC1" in s for s in reader.skipped)
    with bag.BagWriter(tmp_path / "c") as w, pytest.raises(ConfigError, match="encoding"):
        w.depth_image("/g/depth", "g", 0.0, np.zeros((2, 2)), encoding="16UC1")


def test_writers_never_overwrite(tmp_path):
    _write(tmp_path / "b")
    with pytest.raises(ConfigError, match="exists already"):
        bag.BagWriter(tmp_path / "b")
    with pytest.raises(ConfigError, match="format"):
        bag.BagWriter(tmp_path / "c", "hdf5")


@pytest.mark.parametrize("frame", ["g", "ab", "pad", "gel0", "gelsi", "gelsig", "gelsigh", "gelsight"])
def test_pose_and_image_bytes_read_as_rosbags_reads_them(tmp_path, frame):
    """The reader takes pose messages and images straight from their CDR bytes: for every alignment the frame
    id leaves, in both byte orders and with padded rows, the records equal those of rosbags' own messages."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store, rng = get_typestore(Stores.ROS2_HUMBLE), np.random.default_rng(len(frame))
    T = store.types
    spec = rig.parse({"object": {"name": "tomato_soup_can"}, "world_frame": frame,
                      "tactile": [{"name": "g", "topic": "/g/depth", "pose_topic": "/g/pose", "pixel_pitch": 2e-4,
                                   "max_depth": 1.5e-3, "depth_sigma": 2e-5, "patch_sigma": 1e-4}]})
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=3, nanosec=141), frame_id=frame)
    W_T_S = se3.random_pose(rng, 1.0, 0.3)
    q, p = W_T_S.rotation().toQuaternion(), W_T_S.translation()
    A = rng.normal(size=(6, 6))
    cov = (A @ A.T + np.eye(6)) * 1e-6  # ROS order, about the header frame
    pose = T["geometry_msgs/msg/PoseWithCovarianceStamped"](header=header, pose=T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                                         orientation=T["geometry_msgs/msg/Quaternion"](x=q.x(), y=q.y(), z=q.z(),
                                                                                      w=q.w())),
        covariance=cov.ravel()))
    depth = rng.uniform(0.0, 1e-3, (3, 5))
    big = len(frame) % 2 == 1
    pixels = depth.astype(">f4" if big else "<f4")
    rows = np.zeros((3, 5 * 4 + 4), dtype=np.uint8)  # each row padded by 4 bytes
    rows[:, :20] = pixels.view(np.uint8).reshape(3, 20)
    image = T["sensor_msgs/msg/Image"](header=header, height=3, width=5, encoding="32FC1", is_bigendian=int(big),
                                       step=24, data=rows.ravel())
    with Writer(tmp_path / "b", version=9) as w:
        for topic, msg in (("/g/pose", pose), ("/g/depth", image)):
            conn = w.add_connection(topic, msg.__msgtype__, typestore=store)
            w.write(conn, 3 * 10**9, store.serialize_cdr(msg, msg.__msgtype__))
    pad, img = list(bag.BagReader(tmp_path / "b", spec))
    assert pad.stamp == img.stamp == 3.000000141
    assert np.abs(se3.local(pad.record.pose, W_T_S)).max() < 1e-15
    assert np.allclose(pad.record.covariance, bag.ros_to_gtsam_covariance(cov.ravel(), pad.record.pose), rtol=0,
                       atol=1e-18)
    assert np.array_equal(img.record.depth, pixels.astype(float))
