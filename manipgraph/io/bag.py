"""ROS 1 bags, ROS 2 bags and MCAP through the ``rosbags`` library (no ROS install): standard messages only.

Reading (:class:`BagReader`) turns every message on a topic the rig names into a
validated record of :mod:`manipgraph.records`, stamped with its header stamp:

=========================================  ===========================================================
message                                    record
=========================================  ===========================================================
``geometry_msgs/PoseWithCovarianceStamped``  camera topic: :class:`~manipgraph.records.PoseDetection` ``C_T_O``;
                                           pad pose topic: :class:`PoseReading` ``W_T_S`` with covariance
``sensor_msgs/Image`` (32FC1, 64FC1)       :class:`~manipgraph.records.TactileDepthImage` (metres)
``sensor_msgs/Range``                      :class:`~manipgraph.records.ProximityBeams` (one beam along +z)
``sensor_msgs/JointState``                 :class:`~manipgraph.records.JointReading`
``sensor_msgs/PointCloud2``                :class:`~manipgraph.records.PointCloud`
``geometry_msgs/PoseStamped``              ground truth ``W_T_O`` (:class:`PoseReading`, no covariance)
``tf2_msgs/TFMessage`` (/tf, /tf_static)   the transform tree; each reading carries ``W_T_F`` of its frame
=========================================  ===========================================================

Covariances: ROS orders a pose covariance (x, y, z, rx, ry, rz); GTSAM orders its
tangent [ω; v] (rotation first).  Both are read as the body-frame covariance of
the pose (GTSAM's right perturbation) and permuted at this boundary
(:func:`ros_to_gtsam_covariance`), nowhere else.

Messages are merged across topics by the bag's log time (the writers log each
message at its header stamp), one at a time: memory does not grow with the
bag's length.  A defect — a stamp older than or equal to the previous one on the
same topic, an unknown image encoding, a header frame TF cannot place in the
world, a topic the rig names but the bag lacks, a message whose record fails
validation — raises a :class:`~manipgraph.errors.MeasurementError` naming the
topic and stamp, or is skipped and listed in :attr:`BagReader.skipped`, as the
rig's :class:`~manipgraph.io.rig.Policy` decides.

Writing (:class:`BagWriter`) uses the same messages, so what a scenario exports
reads back as the records it was made from (bit for bit with the 64FC1 encoding).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import gtsam
import numpy as np

from manipgraph import se3
from manipgraph import validate as V
from manipgraph.errors import ConfigError, MeasurementError
from manipgraph.io.rig import Rig
from manipgraph.records import JointReading, PointCloud, PoseDetection, ProximityBeams, TactileDepthImage

Format = Literal["ros2", "mcap", "ros1"]
FORMATS: tuple[str, ...] = ("ros2", "mcap", "ros1")
TF_TOPICS = ("/tf_static", "/tf")

_ENCODINGS = {"32FC1": np.dtype("<f4"), "64FC1": np.dtype("<f8")}
_FIELD_TYPES = {7: "f4", 8: "f8"}  # sensor_msgs/PointField FLOAT32, FLOAT64


def ros_to_gtsam_covariance(cov_ros) -> np.ndarray:
    """A 36-element ROS pose covariance (x, y, z, rx, ry, rz order) as GTSAM's 6×6 [ω; v] matrix
    (:func:`manipgraph.se3.cov_from_ros`, the order only)."""
    return se3.cov_from_ros(cov_ros)


def gtsam_to_ros_covariance(cov: np.ndarray) -> np.ndarray:
    """Inverse of :func:`ros_to_gtsam_covariance`: 36 floats in ROS order."""
    return se3.cov_to_ros(cov).ravel()


def stamp_seconds(stamp) -> float:
    """``builtin_interfaces/Time`` → seconds."""
    return stamp.sec + 1e-9 * stamp.nanosec


def stamp_ns(t: float) -> int:
    """Seconds → integer nanoseconds (the bags' time unit)."""
    return int(round(float(t) * 1e9))


def _pose_of(position, orientation) -> gtsam.Pose3:
    R = gtsam.Rot3.Quaternion(orientation.w, orientation.x, orientation.y, orientation.z)
    return gtsam.Pose3(R, np.array([position.x, position.y, position.z], dtype=float))


@dataclass(frozen=True)
class PoseReading:
    """A stamped pose ``W_T_B`` in the world frame, with its body-frame 6×6 covariance where the message has one."""

    pose: gtsam.Pose3
    covariance: np.ndarray | None
    stamp: float


@dataclass(frozen=True)
class Reading:
    """One message as a record: its ``topic``, the rig's ``sensor`` name, its ``kind`` (``detection``,
    ``depth``, ``pad_pose``, ``range``, ``joints``, ``cloud``, ``ground_truth``), the record, and
    ``W_T_F``: the world pose of the message's frame from TF (``None`` for world-frame messages)."""

    stamp: float
    topic: str
    sensor: str
    kind: str
    record: object
    W_T_F: gtsam.Pose3 | None = None


class TfTree:
    """Transforms from /tf_static and /tf: the latest transform of each child frame, chained to the world."""

    def __init__(self, world: str):
        self.world = world
        self._parent: dict[str, tuple[str, gtsam.Pose3]] = {}

    def add(self, msg) -> None:
        for tf in msg.transforms:
            t, q = tf.transform.translation, tf.transform.rotation
            self._parent[tf.child_frame_id] = (tf.header.frame_id, _pose_of(t, q))

    def lookup(self, frame: str) -> gtsam.Pose3 | None:
        """``W_T_frame``, or ``None`` when the frame is not connected to the world frame."""
        T, seen = gtsam.Pose3(), set()
        while frame != self.world:
            if frame in seen or frame not in self._parent:
                return None
            seen.add(frame)
            frame, P_T_F = self._parent[frame]
            T = P_T_F.compose(T)
        return T


class BagReader:
    """Stream a recording's messages as :class:`Reading` s, in time order, as the rig says.

    ``path``: a ROS 1 ``.bag`` file or a ROS 2 bag folder (sqlite3 or MCAP storage).
    ``skipped`` lists every message or topic the rig's policy skipped, with the reason.
    """

    def __init__(self, path: str | Path, rig: Rig):
        self.path = Path(path)
        if not self.path.exists():
            raise MeasurementError(f"bag: no such file or folder {self.path}")
        self.rig = rig
        self.skipped: list[str] = []
        self.messages_read = 0
        self.total: int | None = None  # messages on the topics read, known once iteration has opened the bag
        self._sensors: dict[str, tuple[str, str, object]] = {}
        for c in rig.cameras:
            self._sensors[c.topic] = (c.name, "detection", c)
        for t in rig.tactile:
            self._sensors[t.topic] = (t.name, "depth", t)
            self._sensors[t.pose_topic] = (t.name, "pad_pose", t)
        for r in rig.ranges:
            self._sensors[r.topic] = (r.name, "range", r)
        for j in rig.joints:
            self._sensors[j.topic] = (j.name, "joints", j)
        for c in rig.clouds:
            self._sensors[c.topic] = (c.name, "cloud", c)
        if rig.ground_truth is not None:
            self._sensors[rig.ground_truth] = ("ground_truth", "ground_truth", None)

    def _defect(self, action: str, message: str) -> None:
        if action == "raise":
            raise MeasurementError(message)
        self.skipped.append(message)

    def __iter__(self) -> Iterator[Reading]:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        policy = self.rig.policy
        try:
            reader = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        except Exception as exc:  # rosbags' reader errors carry no common base
            raise MeasurementError(f"bag {self.path}: cannot be opened as a ROS 1/ROS 2/MCAP recording: {exc}"
                                   ) from None
        with reader:
            present = {c.topic: c.msgtype for c in reader.connections}
            for topic, msgtype in self.rig.topics().items():
                if topic not in present:
                    self._defect(policy.missing_topic, f"topic {topic}: named in the rig but absent from {self.path}")
                elif present[topic] != msgtype:
                    raise MeasurementError(f"topic {topic}: carries {present[topic]}, the rig expects {msgtype}")
            wanted = [c for c in reader.connections if c.topic in self._sensors or c.topic in TF_TOPICS]
            self.total = sum(c.msgcount for c in wanted)
            tf = TfTree(self.rig.world_frame)
            last: dict[str, float] = {}
            for connection, _, raw in reader.messages(connections=wanted):
                msg = reader.deserialize(raw, connection.msgtype)
                self.messages_read += 1
                if connection.topic in TF_TOPICS:
                    tf.add(msg)
                    continue
                stamp = stamp_seconds(msg.header.stamp)
                topic = connection.topic
                if topic in last and stamp <= last[topic]:
                    same = stamp == last[topic]
                    self._defect(policy.duplicate_stamp if same else policy.out_of_order,
                                 f"topic {topic}: stamp {stamp:.9f} s {'repeats' if same else 'is older than'} "
                                 f"the previous one ({last[topic]:.9f} s); messages on a topic must arrive in "
                                 "strictly increasing stamp order")
                    continue
                last[topic] = stamp
                reading = self._reading(topic, msg, stamp, tf)
                if reading is not None:
                    yield reading

    def _reading(self, topic: str, msg, stamp: float, tf: TfTree) -> Reading | None:
        sensor, kind, spec = self._sensors[topic]
        policy = self.rig.policy
        frame = msg.header.frame_id
        W_T_F = None
        if kind in ("detection", "range", "cloud"):
            if kind == "detection" and frame != spec.frame:
                raise MeasurementError(f"topic {topic}: header.frame_id {frame!r} is not the camera frame "
                                       f"{spec.frame!r} the rig names")
            W_T_F = tf.lookup(frame)
            if W_T_F is None:
                self._defect(policy.missing_frame, f"topic {topic} at {stamp:.9f} s: TF has no transform from "
                                                   f"{self.rig.world_frame!r} to frame {frame!r}")
                return None
        elif frame != self.rig.world_frame and kind in ("pad_pose", "ground_truth"):
            raise MeasurementError(f"topic {topic}: header.frame_id {frame!r}; this pose must be in the world "
                                   f"frame {self.rig.world_frame!r}")
        if kind == "depth" and msg.encoding not in _ENCODINGS:
            self._defect(policy.unknown_encoding, f"topic {topic} at {stamp:.9f} s: image encoding {msg.encoding!r} "
                                                  f"is not one of {sorted(_ENCODINGS)} (depth in metres)")
            return None
        try:
            record = _record(kind, msg, spec, sensor, stamp)
        except MeasurementError as exc:
            self._defect(policy.bad_measurement, f"topic {topic} at {stamp:.9f} s: {exc}")
            return None
        return Reading(stamp, topic, sensor, kind, record, W_T_F)


def _record(kind: str, msg, spec, sensor: str, stamp: float):
    if kind == "detection":
        p = msg.pose
        return PoseDetection(_pose_of(p.pose.position, p.pose.orientation), ros_to_gtsam_covariance(p.covariance),
                             stamp=stamp)
    if kind in ("pad_pose", "ground_truth"):
        if kind == "pad_pose":
            pose = _pose_of(msg.pose.pose.position, msg.pose.pose.orientation)
            cov = V.covariance(ros_to_gtsam_covariance(msg.pose.covariance), "covariance", 6)
        else:
            pose, cov = _pose_of(msg.pose.position, msg.pose.orientation), None
        if not np.all(np.isfinite(pose.matrix())):
            raise MeasurementError("pose: contains NaN or inf")
        return PoseReading(pose, cov, stamp)
    if kind == "depth":
        dtype = _ENCODINGS[msg.encoding].newbyteorder(">" if msg.is_bigendian else "<")
        row = msg.width * dtype.itemsize
        if msg.step < row or len(msg.data) < msg.step * msg.height:
            raise MeasurementError(f"image: {len(msg.data)} bytes, step {msg.step} cannot hold "
                                   f"{msg.height}×{msg.width} {msg.encoding}")
        data = np.frombuffer(np.asarray(msg.data, dtype=np.uint8).tobytes(), dtype=np.uint8)
        rows = data[: msg.step * msg.height].reshape(msg.height, msg.step)[:, :row]
        depth = np.ascontiguousarray(rows).view(dtype).reshape(msg.height, msg.width).astype(float)
        return TactileDepthImage(depth, spec.pixel_pitch, spec.max_depth, sensor=sensor, stamp=stamp)
    if kind == "range":
        return ProximityBeams(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), np.array([float(msg.range)]),
                              spec.sigma, float(msg.max_range), sensor=sensor, stamp=stamp)
    if kind == "joints":
        return JointReading(tuple(msg.name), np.asarray(msg.position, dtype=float), spec.sigma, stamp=stamp)
    return PointCloud(_cloud_points(msg), sensor=sensor, stamp=stamp)


def _cloud_points(msg) -> np.ndarray:
    fields = {f.name: f for f in msg.fields}
    missing = [n for n in "xyz" if n not in fields]
    if missing:
        raise MeasurementError(f"cloud: fields {missing} missing (has {sorted(fields)})")
    bad = [n for n in "xyz" if fields[n].datatype not in _FIELD_TYPES]
    if bad:
        raise MeasurementError(f"cloud: fields {bad} are not FLOAT32/FLOAT64")
    order = ">" if msg.is_bigendian else "<"
    dtype = np.dtype({"names": list("xyz"), "formats": [order + _FIELD_TYPES[fields[n].datatype] for n in "xyz"],
                      "offsets": [fields[n].offset for n in "xyz"], "itemsize": msg.point_step})
    n = msg.width * msg.height
    data = np.asarray(msg.data, dtype=np.uint8).tobytes()
    if len(data) < n * msg.point_step:
        raise MeasurementError(f"cloud: {len(data)} bytes cannot hold {n} points of {msg.point_step} bytes")
    pts = np.frombuffer(data[: n * msg.point_step], dtype=dtype)
    p = np.stack([pts["x"], pts["y"], pts["z"]], axis=1).astype(float)
    return p[np.all(np.isfinite(p), axis=1)] if not msg.is_dense else p


class BagWriter:
    """Write standard messages into a new ROS 2 bag folder (sqlite3: ``ros2``, or ``mcap``) or a ROS 1 ``.bag``.

    Each message is logged at its header stamp.  Use as a context manager: the bag
    is finalised (its index and metadata written) on exit, also on Ctrl-C.
    """

    def __init__(self, path: str | Path, fmt: Format = "ros2"):
        from rosbags.typesys import Stores, get_typestore

        if fmt not in FORMATS:
            raise ConfigError(f"format: {fmt!r} is not one of {FORMATS}")
        self.path, self.fmt = Path(path), fmt
        if self.path.exists():
            raise ConfigError(f"bag: {self.path} exists already; writers never overwrite")
        self.typestore = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
        if fmt == "ros1":  # rosbags' Noetic store lacks tf2_msgs; its ROS 1 definition is this one line
            from rosbags.typesys import get_types_from_msg

            self.typestore.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                       "tf2_msgs/msg/TFMessage"))
        self.types = self.typestore.types
        if fmt == "ros1":
            from rosbags.rosbag1 import Writer

            self._writer = Writer(self.path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
            self._writer = Writer(self.path, version=9, storage_plugin=plugin)
        self._connections: dict[str, object] = {}
        self._seq = 0

    def __enter__(self) -> BagWriter:
        self._writer.open()
        return self

    def __exit__(self, *exc) -> None:
        self._writer.close()

    def _write(self, topic: str, msg, stamp: float) -> None:
        msgtype = msg.__msgtype__
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self.typestore)
        data = (self.typestore.serialize_ros1(msg, msgtype) if self.fmt == "ros1"
                else self.typestore.serialize_cdr(msg, msgtype))
        self._writer.write(self._connections[topic], stamp_ns(stamp), data)

    def _header(self, stamp: float, frame: str):
        ns = stamp_ns(stamp)
        time = self.types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        if self.fmt == "ros1":
            self._seq += 1
            return self.types["std_msgs/msg/Header"](seq=self._seq, stamp=time, frame_id=frame)
        return self.types["std_msgs/msg/Header"](stamp=time, frame_id=frame)

    def _pose(self, T: gtsam.Pose3):
        t = np.asarray(T.translation(), dtype=float)
        q = T.rotation().toQuaternion()
        return self.types["geometry_msgs/msg/Pose"](
            position=self.types["geometry_msgs/msg/Point"](x=t[0], y=t[1], z=t[2]),
            orientation=self.types["geometry_msgs/msg/Quaternion"](x=q.x(), y=q.y(), z=q.z(), w=q.w()))

    def transforms(self, parent: str, children: dict[str, gtsam.Pose3], stamp: float = 0.0, *,
                   static: bool = True) -> None:
        """``P_T_child`` for each child frame, on /tf_static (or /tf)."""
        tfs = []
        for child, T in children.items():
            t = np.asarray(T.translation(), dtype=float)
            q = T.rotation().toQuaternion()
            transform = self.types["geometry_msgs/msg/Transform"](
                translation=self.types["geometry_msgs/msg/Vector3"](x=t[0], y=t[1], z=t[2]),
                rotation=self.types["geometry_msgs/msg/Quaternion"](x=q.x(), y=q.y(), z=q.z(), w=q.w()))
            tfs.append(self.types["geometry_msgs/msg/TransformStamped"](header=self._header(stamp, parent),
                                                                       child_frame_id=child, transform=transform))
        self._write("/tf_static" if static else "/tf", self.types["tf2_msgs/msg/TFMessage"](transforms=tfs), stamp)

    def pose_with_covariance(self, topic: str, frame: str, stamp: float, T: gtsam.Pose3, cov: np.ndarray) -> None:
        """``PoseWithCovarianceStamped``: ``frame_T_B`` with its body-frame [ω; v] 6×6 covariance."""
        pwc = self.types["geometry_msgs/msg/PoseWithCovariance"](pose=self._pose(T),
                                                                  covariance=gtsam_to_ros_covariance(cov))
        self._write(topic, self.types["geometry_msgs/msg/PoseWithCovarianceStamped"](
            header=self._header(stamp, frame), pose=pwc), stamp)

    def pose(self, topic: str, frame: str, stamp: float, T: gtsam.Pose3) -> None:
        """``PoseStamped``: ``frame_T_B``."""
        self._write(topic, self.types["geometry_msgs/msg/PoseStamped"](header=self._header(stamp, frame),
                                                                        pose=self._pose(T)), stamp)

    def depth_image(self, topic: str, frame: str, stamp: float, depth: np.ndarray,
                    encoding: Literal["32FC1", "64FC1"] = "64FC1") -> None:
        """``Image`` of a depth map in metres (64FC1 keeps every bit of a float64 map)."""
        if encoding not in _ENCODINGS:
            raise ConfigError(f"encoding: {encoding!r} is not one of {sorted(_ENCODINGS)} (depth in metres)")
        d = np.ascontiguousarray(depth, dtype=_ENCODINGS[encoding])
        self._write(topic, self.types["sensor_msgs/msg/Image"](
            header=self._header(stamp, frame), height=d.shape[0], width=d.shape[1], encoding=encoding,
            is_bigendian=0, step=d.shape[1] * d.itemsize, data=np.frombuffer(d.tobytes(), dtype=np.uint8)), stamp)

    def range(self, topic: str, frame: str, stamp: float, value: float, max_range: float,
              field_of_view: float = 0.05) -> None:
        """``Range`` of an infrared (ToF) sensor along +z of ``frame``."""
        msg = self.types["sensor_msgs/msg/Range"](header=self._header(stamp, frame), radiation_type=1,
                                                  field_of_view=field_of_view, min_range=0.0, max_range=max_range,
                                                  range=value)
        self._write(topic, msg, stamp)

    def joints(self, topic: str, stamp: float, names: tuple[str, ...], q: np.ndarray) -> None:
        """``JointState`` positions (no velocity, no effort)."""
        q = np.asarray(q, dtype=float)
        msg = self.types["sensor_msgs/msg/JointState"](header=self._header(stamp, ""), name=list(names), position=q,
                                                       velocity=np.zeros(0), effort=np.zeros(0))
        self._write(topic, msg, stamp)

    def cloud(self, topic: str, frame: str, stamp: float, p_S: np.ndarray) -> None:
        """``PointCloud2`` of float32 x, y, z (metres, in ``frame``)."""
        p = np.ascontiguousarray(p_S, dtype="<f4")
        fields = [self.types["sensor_msgs/msg/PointField"](name=n, offset=4 * i, datatype=7, count=1)
                  for i, n in enumerate("xyz")]
        msg = self.types["sensor_msgs/msg/PointCloud2"](
            header=self._header(stamp, frame), height=1, width=p.shape[0], fields=fields, is_bigendian=False,
            point_step=12, row_step=12 * p.shape[0], data=np.frombuffer(p.tobytes(), dtype=np.uint8), is_dense=True)
        self._write(topic, msg, stamp)
