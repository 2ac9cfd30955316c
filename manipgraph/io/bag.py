"""ROS 1 bags, ROS 2 bags and MCAP through the ``rosbags`` library (no ROS install): standard messages only.

Reading (:class:`BagReader`) turns every message on a topic the rig names into a
validated record of :mod:`manipgraph.records`, stamped with its header stamp:

=========================================  ===========================================================
message                                    record
=========================================  ===========================================================
``geometry_msgs/PoseWithCovarianceStamped``  camera topic: :class:`~manipgraph.records.PoseDetection` ``C_T_O``;
                                           pad pose topic: :class:`PoseReading` ``W_T_S`` with covariance
``sensor_msgs/Image`` (32FC1, 64FC1)       :class:`~manipgraph.records.TactileDepthImage` (metres)
``sensor_msgs/Range``                      :class:`~manipgraph.records.ProximityBeams` (one beam along +z of
                                           its frame, placed in the rig's ``mount_frame``; +inf: no return)
``sensor_msgs/JointState``                 :class:`~manipgraph.records.JointReading` (with a URDF robot's
                                           ``base_frame``: ``W_T_F`` its root's world pose)
``sensor_msgs/PointCloud2``                :class:`~manipgraph.records.PointCloud` (a contact sensor's: its contact
                                           points in its own frame, placed by the robot's kinematics)
``geometry_msgs/PoseStamped``              ground truth ``W_T_O``; planned grasp ``G_T_O`` (:class:`PoseReading`)
``geometry_msgs/PoseWithCovarianceStamped``  an arm's base calibration ``W_T_B`` (:class:`PoseReading`)
``std_msgs/String``                        a grasp event (its text; stamped by its log time: no header)
``tf2_msgs/TFMessage`` (/tf, /tf_static)   the transform tree (:class:`TfTree`: /tf interpolated at a stamp);
                                           each reading carries ``W_T_F`` of its frame
=========================================  ===========================================================

Covariances: a ``geometry_msgs/PoseWithCovariance`` carries its covariance in ROS order (x, y, z, rx, ry,
rz) about the axes of the message's header frame (REP 103: the position error and the rotation error about
the fixed axes of the parent); the library's is [ω; v] (rotation first) in the pose's body frame (GTSAM's
right perturbation).  :func:`ros_to_gtsam_covariance` converts at this boundary, at the message's own pose,
and :func:`gtsam_to_ros_covariance` back (both :func:`manipgraph.se3.cov_from_ros` / ``cov_to_ros``),
nowhere else; docs/io.md, "Covariances", is the one description.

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

import heapq
import itertools
import sqlite3
import struct
import tempfile
from collections import deque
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
from manipgraph.records import (
    INDENTATION,
    JointReading,
    PointCloud,
    PoseDetection,
    ProximityBeams,
    TactileDepthImage,
    trusted,
)

Format = Literal["ros2", "mcap", "ros1"]
FORMATS: tuple[str, ...] = ("ros2", "mcap", "ros1")
TF_TOPICS = ("/tf_static", "/tf")

_ENCODINGS = {"32FC1": np.dtype("<f4"), "64FC1": np.dtype("<f8")}
_FIELD_TYPES = {7: "f4", 8: "f8"}  # sensor_msgs/PointField FLOAT32, FLOAT64


def ros_to_gtsam_covariance(cov_ros, parent_T_child: gtsam.Pose3) -> np.ndarray:
    """A 36-element ROS pose covariance (x, y, z, rx, ry, rz; about the header frame's axes) of the message's
    pose ``parent_T_child`` as the library's 6×6 body-frame [ω; v] covariance (:func:`manipgraph.se3.cov_from_ros`)."""
    return se3.cov_from_ros(cov_ros, parent_T_child)


def gtsam_to_ros_covariance(cov: np.ndarray, parent_T_child: gtsam.Pose3) -> np.ndarray:
    """Inverse of :func:`ros_to_gtsam_covariance`: 36 floats in ROS order about the header frame's axes."""
    return se3.cov_to_ros(cov, parent_T_child).ravel()


BLOCK = 64  # messages deserialised and converted together (the reader's vectorised conversions)
_BATCHED = ("detection", "pad_pose", "base", "ground_truth", "planned")  # kinds converted a block at a time
_ROS_ORDER = np.r_[3:6, 0:3]  # ROS [x, y, z, rot x, rot y, rot z] → [ω; v]


#: pose messages read as their float64s straight from little-endian CDR: type → how many (pose 7, covariance 36)
_NUMBERS = {"geometry_msgs/msg/PoseWithCovarianceStamped": 43, "geometry_msgs/msg/PoseStamped": 7}
_HEADER = struct.Struct("<iII")  # a CDR header's stamp (sec, nanosec) and its frame_id's length


@dataclass(frozen=True, slots=True)
class _Time:
    sec: int
    nanosec: int


@dataclass(frozen=True, slots=True)
class _Header:
    stamp: _Time
    frame_id: str


@dataclass(frozen=True, slots=True)
class _Numbers:
    """A pose message as its header and its float64s (x y z qx qy qz qw, then a covariance's 36), with its bytes
    for rosbags where the block's check refuses it."""

    header: _Header
    values: np.ndarray
    raw: object
    msgtype: str


_IMAGE = "sensor_msgs/msg/Image"


@dataclass(frozen=True, slots=True)
class _Image:
    """A ``sensor_msgs/Image`` read straight from little-endian CDR (its pixels a view of the message's bytes)."""

    header: _Header
    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: np.ndarray


def _image(raw, header: _Header, at: int) -> _Image:
    """The Image fields after its header (``at``: the byte after the frame id); CDR aligns each field to its
    size, counted from the payload after the 4-byte encapsulation."""
    def aligned(offset: int, size: int) -> int:
        return 4 + ((offset - 4 + size - 1) & ~(size - 1))

    at = aligned(at, 4)
    height, width, n = struct.unpack_from("<III", raw, at)
    encoding = bytes(raw[at + 12:at + 11 + n]).decode()
    at += 12 + n
    bigendian = raw[at]
    at = aligned(at + 1, 4)
    step, size = struct.unpack_from("<II", raw, at)
    return _Image(header, height, width, encoding, bigendian, step, np.frombuffer(raw, np.uint8, size, at + 8))


def _numbers(msg, covariance: bool) -> np.ndarray:
    """The float64s of a pose message (:class:`_Numbers`, or a rosbags message)."""
    if isinstance(msg, _Numbers):
        return msg.values
    pose = msg.pose.pose if covariance else msg.pose
    p, o = pose.position, pose.orientation
    head = [p.x, p.y, p.z, o.x, o.y, o.z, o.w]
    return np.array(head + list(msg.pose.covariance) if covariance else head, dtype=float)


def _quaternion_matrices(q: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions (w, x, y, z) → (N, 3, 3) rotation matrices, as Eigen forms them (a quaternion that is
    not of unit norm gives a matrix that is not a rotation, which the check then refuses)."""
    w, x, y, z = q.T
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1).reshape(-1, 3, 3)


def stamp_seconds(stamp) -> float:
    """``builtin_interfaces/Time`` → seconds."""
    return stamp.sec + 1e-9 * stamp.nanosec


def _time(ns: int):
    """Integer nanoseconds as a ``builtin_interfaces/Time``-like (sec, nanosec) pair."""
    from types import SimpleNamespace

    return SimpleNamespace(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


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
    ``depth``, ``pad_pose``, ``range``, ``joints``, ``cloud``, ``ground_truth``, ``base``, ``event``,
    ``planned``), the record, ``W_T_F``: the world pose of the message's frame from TF (``None`` for
    world-frame messages and for ranges placed in their mount frame), and ``frame``: its header.frame_id."""

    stamp: float
    topic: str
    sensor: str
    kind: str
    record: object
    W_T_F: gtsam.Pose3 | None = None
    frame: str = ""


class TfTree:
    """Transforms from /tf_static and /tf, looked up at a stamp.

    A static transform holds at every stamp.  A /tf transform is a stamped sample: a lookup between two samples
    of a frame interpolates on SE(3), ``T(t) = T₀ · Exp(s · Log(T₀⁻¹ T₁))`` with ``s = (t − t₀) / (t₁ − t₀)``
    (the constant-twist path between them; exact at the samples); a lookup outside the samples takes the nearest
    one if it lies within ``tolerance`` seconds and is refused otherwise (:class:`~manipgraph.errors.MeasurementError`
    naming the rig's ``tf_tolerance``).  Lookups come in stamp order, so samples older than the one before the
    last lookup are dropped: memory stays bounded on a long recording.
    """

    def __init__(self, world: str, tolerance: float = 0.0):
        self.world, self.tolerance = world, tolerance
        self._parent: dict[str, str] = {}
        self._static: dict[str, gtsam.Pose3] = {}
        self._samples: dict[str, deque[tuple[float, gtsam.Pose3]]] = {}

    def add(self, msg, *, static: bool = True) -> None:
        for tf in msg.transforms:
            t, q = tf.transform.translation, tf.transform.rotation
            child, T = tf.child_frame_id, _pose_of(t, q)
            self._parent[child] = tf.header.frame_id
            if static:
                self._static[child] = T
                continue
            samples = self._samples.setdefault(child, deque())
            stamp = stamp_seconds(tf.header.stamp)
            if samples and stamp <= samples[-1][0]:
                raise MeasurementError(f"/tf: transform to {child!r} at {stamp:.9f} s is not newer than the one at "
                                       f"{samples[-1][0]:.9f} s; /tf samples of a frame must increase in stamp")
            samples.append((stamp, T))

    def _chain(self, frame: str, parent: str) -> list[str] | None:
        """The frames from ``frame`` up to (not including) ``parent``; None if ``parent`` is not an ancestor."""
        chain, seen = [], set()
        while frame != parent:
            if frame in seen or frame not in self._parent:
                return None
            seen.add(frame)
            chain.append(frame)
            frame = self._parent[frame]
        return chain

    def covers(self, frame: str, stamp: float, parent: str | None = None) -> bool:
        """Whether every /tf link from ``parent`` to ``frame`` has a sample at or after ``stamp`` (so a lookup
        interpolates rather than extrapolates); unknown frames count as covered (the lookup will say so)."""
        chain = self._chain(frame, self.world if parent is None else parent) or []
        return all(f in self._static or f not in self._samples or self._samples[f][-1][0] >= stamp for f in chain)

    def lookup(self, frame: str, stamp: float = 0.0, parent: str | None = None) -> gtsam.Pose3 | None:
        """``parent_T_frame`` at ``stamp`` (``parent``: the world frame), or ``None`` when ``frame`` is not
        connected to ``parent``; raises when a /tf link would be extrapolated beyond the tolerance."""
        chain = self._chain(frame, self.world if parent is None else parent)
        if chain is None:
            return None
        T = gtsam.Pose3()
        for f in chain:
            T = (self._static[f] if f in self._static else self._at(f, stamp)).compose(T)
        return T

    def _at(self, frame: str, t: float) -> gtsam.Pose3:
        samples = self._samples[frame]
        while len(samples) >= 2 and samples[1][0] <= t:
            samples.popleft()
        (t0, T0), nxt = samples[0], (samples[1] if len(samples) > 1 else None)
        if t == t0:
            return T0
        if t < t0 or nxt is None:
            gap = t0 - t if t < t0 else t - t0
            if gap > self.tolerance:
                raise MeasurementError(
                    f"TF: frame {frame!r} at {t:.9f} s lies {gap:.6f} s {'before' if t < t0 else 'after'} its "
                    f"{'first' if t < t0 else 'last'} /tf sample ({t0:.9f} s), beyond the rig's tf_tolerance "
                    f"{self.tolerance} s; transforms are interpolated, never extrapolated")
            return T0
        t1, T1 = nxt
        return se3.interpolate(T0, T1, 1.0 if t == t1 else (t - t0) / (t1 - t0))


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
        for c in rig.contacts:
            self._sensors[c.topic] = (c.name, "contact", c)
        for a in rig.arms:
            self._sensors[a.base_topic] = (a.name, "base", a)
        if rig.grasps is not None:
            self._sensors[rig.grasps.events] = ("grasps", "event", rig.grasps)
            self._sensors[rig.grasps.planned] = ("grasps", "planned", rig.grasps)
        if rig.ground_truth is not None:
            self._sensors[rig.ground_truth] = ("ground_truth", "ground_truth", None)

    def _defect(self, action: str, message: str) -> None:
        if action == "raise":
            raise MeasurementError(message)
        self.skipped.append(message)

    def __iter__(self) -> Iterator[Reading]:
        policy = self.rig.policy
        tf = TfTree(self.rig.world_frame, self.rig.tf_tolerance)
        last: dict[str, float] = {}
        released = -np.inf  # the newest stamp the reorder buffer has let through
        newest = -np.inf  # the newest stamp seen
        pending: list[tuple[float, int, str, object]] = []  # the reorder buffer: a heap by header stamp
        held: deque[tuple[str, object, float]] = deque()  # messages waiting for /tf to reach their stamp
        window = self.rig.reorder_window

        def release(stamp: float, topic: str, msg) -> None:
            nonlocal released
            if topic in last and stamp <= last[topic] or stamp < released:
                previous = last.get(topic, released) if stamp <= last.get(topic, -np.inf) else released
                same = stamp == previous
                self._defect(policy.duplicate_stamp if same else policy.out_of_order,
                             f"topic {topic}: stamp {stamp:.9f} s {'repeats' if same else 'is older than'} the "
                             f"previous one ({previous:.9f} s) and arrived beyond the rig's reorder_window "
                             f"({window} s); messages must arrive within reorder_window of their stamp's order")
                return
            last[topic] = released = stamp
            held.append((topic, msg, stamp))

        def ready() -> Iterator[Reading]:
            while held and self._ready(*held[0], tf):
                reading = self._reading(*held.popleft(), tf)
                if reading is not None:
                    yield reading

        messages = self._messages()
        while block := [(topic, log_ns, self._decode(raw, msgtype))
                        for topic, msgtype, log_ns, raw in itertools.islice(messages, BLOCK)]:
            records = self._block_records(block)
            for i, (topic, log_ns, msg) in enumerate(block):
                self.messages_read += 1
                if topic in TF_TOPICS:
                    tf.add(msg, static=topic == "/tf_static")
                else:  # std_msgs/String has no header: its log time is its stamp
                    stamp = stamp_seconds(msg.header.stamp if hasattr(msg, "header") else _time(log_ns))
                    heapq.heappush(pending, (stamp, self.messages_read, topic, (msg, records.get(i))))
                    newest = max(newest, stamp)
                    while pending and pending[0][0] <= newest - window:
                        stamp, _, topic, msg = heapq.heappop(pending)
                        release(stamp, topic, msg)
                yield from ready()
        while pending:  # the recording ended: the reorder buffer empties, in stamp order
            stamp, _, topic, msg = heapq.heappop(pending)
            release(stamp, topic, msg)
        yield from ready()
        while held:  # what still waits for /tf is looked up within the tolerance
            reading = self._reading(*held.popleft(), tf)
            if reading is not None:
                yield reading

    def _messages(self) -> Iterator[tuple[str, str, int, bytes]]:
        """(topic, message type, log time ns, raw bytes) of every message on the topics read, in log order; a
        recording that cannot be read to its end is the ``damaged`` policy's (module docstring)."""
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        typestore = get_typestore(Stores.ROS2_HUMBLE)
        self._deserialize, self._cdr = typestore.deserialize_cdr, self.path.is_dir()
        try:
            reader = AnyReader([self.path], default_typestore=typestore)
            reader.open()
        except Exception as exc:  # rosbags' reader errors carry no common base
            if self.path.is_dir() and (any(self.path.glob("*.db3")) or any(self.path.glob("*.mcap"))):
                yield from self._salvage(_one_line(exc))
                return
            raise MeasurementError(f"bag {self.path}: cannot be opened as a ROS 1/ROS 2/MCAP recording: "
                                   f"{_one_line(exc)}") from None
        self._deserialize = reader.deserialize
        try:
            self._check_topics({c.topic: c.msgtype for c in reader.connections})
            wanted = [c for c in reader.connections if c.topic in self._sensors or c.topic in TF_TOPICS]
            self.total = sum(c.msgcount for c in wanted)
            read, log_ns = 0, 0
            try:
                for connection, log_ns, raw in reader.messages(connections=wanted):
                    read += 1
                    yield connection.topic, connection.msgtype, log_ns, raw
            except Exception as exc:  # a corrupt chunk or page in an indexed recording
                self._damaged(_one_line(exc), read, log_ns)
        finally:
            reader.close()

    def _check_topics(self, present: dict[str, str]) -> None:
        for topic, msgtype in self.rig.topics().items():
            if topic not in present:
                self._defect(self.rig.policy.missing_topic, f"topic {topic}: named in the rig but absent from "
                                                            f"{self.path}")
            elif present[topic] != msgtype:
                raise MeasurementError(f"topic {topic}: carries {present[topic]}, the rig expects {msgtype}")

    def _damaged(self, reason: str, read: int, log_ns: int) -> None:
        """A recording readable only to its ``read``-th message (log time ``log_ns``): one line, or tracked so far."""
        where = f"{read} messages readable, to log time {log_ns * 1e-9:.3f} s" if read else "no message readable"
        self._defect(self.rig.policy.damaged, f"bag {self.path}: damaged ({reason}); {where}"
                     + (" (policy.damaged: skip tracks them)" if read and self.rig.policy.damaged == "raise" else ""))

    def _salvage(self, reason: str) -> Iterator[tuple[str, str, int, bytes]]:
        """A ROS 2 bag rosbags cannot open (cut: no index, no footer): its messages read in file order up to
        the damage, under the ``damaged`` policy (raise: one line saying how far it could be read)."""
        if self.rig.policy.damaged == "raise":
            read, log_ns = 0, 0
            for row in _salvage_rows(self.path):
                read, log_ns = read + 1, row[2]
            self._damaged(reason, read, log_ns)
        rows = _salvage_rows(self.path)
        present, read, log_ns = {}, 0, 0
        for topic, msgtype, log_ns, raw in rows:
            present[topic] = msgtype
            if topic in self._sensors or topic in TF_TOPICS:
                read += 1
                yield topic, msgtype, log_ns, raw
        self._check_topics(present)
        self._damaged(reason, read, log_ns)

    def _frames(self, topic: str, msg) -> tuple[str, str | None] | None:
        """(frame, parent) a message's record needs from TF (parent None: the world), or None."""
        sensor, kind, spec = self._sensors[topic]
        if kind == "range" and spec.mount_frame is not None:
            return msg.header.frame_id, spec.mount_frame
        robot = self.rig.robot
        if kind == "joints" and robot is not None and robot.joints == sensor and robot.base_frame is not None:
            return robot.base_frame, None  # the URDF's root in the world, for its kinematics
        return (msg.header.frame_id, None) if kind in ("detection", "range", "cloud") else None

    def _decode(self, raw, msgtype: str):
        """A message from its bytes: a pose message of a ROS 2 recording as its numbers (:class:`_Numbers`: the
        fixed layout read straight from the CDR bytes), any other through rosbags."""
        count = _NUMBERS.get(msgtype)
        if (count is None and msgtype != _IMAGE) or not self._cdr or raw[1] != 1:  # 1: little-endian CDR
            return self._deserialize(raw, msgtype)
        sec, nanosec, n = _HEADER.unpack_from(raw, 4)  # header: stamp, frame_id (length, chars + NUL)
        if count is None:
            return _image(raw, _Header(_Time(sec, nanosec), bytes(raw[16:15 + n]).decode()), 16 + n)
        start = 4 + (((12 + n) + 7) & ~7)  # the pose's float64s, aligned to 8 in the payload after 4 bytes
        values = np.frombuffer(raw, "<f8", count, start)
        return _Numbers(_Header(_Time(sec, nanosec), bytes(raw[16:15 + n]).decode()), values, raw, msgtype)

    def _ready(self, topic: str, item, stamp: float, tf: TfTree) -> bool:
        frames = self._frames(topic, item[0])
        return frames is None or tf.covers(frames[0], stamp, frames[1])

    def _block_records(self, block: list[tuple[str, int, object]]) -> dict[int, object]:
        """The records of a block's pose messages, converted and checked at once (vectorised): index in the
        block → record.  A message the check refuses is left to :func:`_record`, which names what is wrong."""
        out: dict[int, object] = {}
        groups: dict[str, list[int]] = {}
        for i, (topic, _, _) in enumerate(block):
            kind = self._sensors[topic][1] if topic in self._sensors else None
            if kind in _BATCHED:
                groups.setdefault(kind, []).append(i)
            elif kind == "depth":
                record = self._depth_record(topic, block[i][2])
                if record is not None:
                    out[i] = record
        for kind, index in groups.items():
            msgs = [block[i][2] for i in index]
            covariance = kind in ("detection", "pad_pose", "base")
            values = np.stack([_numbers(m, covariance) for m in msgs])  # x y z qx qy qz qw [covariance]
            t, q = values[:, :3], values[:, [6, 3, 4, 5]]
            stamps = np.array([stamp_seconds(m.header.stamp) for m in msgs])
            R = _quaternion_matrices(q)
            ok = V.rotations_accepted(R) & np.isfinite(t).all(axis=1) & (stamps >= 0.0) if kind == "detection" \
                else np.isfinite(R).all(axis=(1, 2)) & np.isfinite(t).all(axis=1)
            if kind == "detection":
                ok &= np.abs(t).max(axis=1) <= V.SCENE_LENGTH.high
            if covariance:
                cov = values[:, 7:].reshape(-1, 6, 6)[:, _ROS_ORDER][:, :, _ROS_ORDER]
                J = np.zeros((len(msgs), 6, 6))
                J[:, :3, :3] = J[:, 3:, 3:] = R.transpose(0, 2, 1)  # about the header's axes → the body's
                cov = J @ cov @ J.transpose(0, 2, 1)
                ok &= V.covariances_accepted(cov, (V.POSE_SIGMA_R, V.POSE_SIGMA_T) if kind == "detection" else ())
            for j in np.flatnonzero(ok).tolist():
                i, (w, qx, qy, qz) = index[j], q[j].tolist()
                T = gtsam.Pose3(gtsam.Rot3.Quaternion(w, qx, qy, qz), t[j])
                if kind == "detection":
                    cov[j].setflags(write=False)
                    out[i] = trusted(PoseDetection, C_T_O=T, covariance=cov[j], stamp=float(stamps[j]),
                                     unobserved=None)
                else:
                    out[i] = PoseReading(T, cov[j] if covariance else None, float(stamps[j]))
        return out

    def _depth_record(self, topic: str, msg) -> TactileDepthImage | None:
        """A depth image's record when it passes :class:`TactileDepthImage`'s checks (its pitch and depth limit are
        the rig's, checked to the record's bounds by the rig); None leaves it to :func:`_record`."""
        sensor, _, spec = self._sensors[topic]
        if msg.encoding not in _ENCODINGS:
            return None
        try:
            depth = _depth(msg)
        except MeasurementError:
            return None
        stamp = stamp_seconds(msg.header.stamp)
        if not (depth.size and np.isfinite(depth.sum()) and depth.min() >= 0.0 and depth.max() <= INDENTATION.high
                and stamp >= 0.0):
            return None
        depth.setflags(write=False)
        return trusted(TactileDepthImage, depth=depth, pixel_pitch=float(spec.pixel_pitch),
                       max_depth=float(spec.max_depth), sensor=sensor, stamp=stamp, correlation_length=0.0)

    def _reading(self, topic: str, item, stamp: float, tf: TfTree) -> Reading | None:
        msg, record = item
        if record is None and isinstance(msg, _Numbers):  # refused by the block's check: rosbags' message says why
            msg = self._deserialize(msg.raw, msg.msgtype)
        sensor, kind, spec = self._sensors[topic]
        policy = self.rig.policy
        frames = self._frames(topic, msg)
        P_T_F = None
        if frames is not None:
            frame, parent = frames
            if kind == "detection" and frame != spec.frame:
                raise MeasurementError(f"topic {topic}: header.frame_id {frame!r} is not the camera frame "
                                       f"{spec.frame!r} the rig names")
            try:
                P_T_F = tf.lookup(frame, stamp, parent)
            except MeasurementError as exc:
                self._defect(policy.missing_frame, f"topic {topic} at {stamp:.9f} s: {exc}")
                return None
            if P_T_F is None:
                self._defect(policy.missing_frame, f"topic {topic} at {stamp:.9f} s: TF has no transform from "
                                                   f"{parent or self.rig.world_frame!r} to frame {frame!r}")
                return None
        elif kind in ("pad_pose", "ground_truth", "base") and msg.header.frame_id != self.rig.world_frame:
            raise MeasurementError(f"topic {topic}: header.frame_id {msg.header.frame_id!r}; this pose must be in "
                                   f"the world frame {self.rig.world_frame!r}")
        if kind == "depth" and msg.encoding not in _ENCODINGS:
            self._defect(policy.unknown_encoding, f"topic {topic} at {stamp:.9f} s: image encoding {msg.encoding!r} "
                                                  f"is not one of {sorted(_ENCODINGS)} (depth in metres)")
            return None
        try:
            mounted = kind == "range" and spec.mount_frame is not None
            if record is None:
                record = _record(kind, msg, spec, sensor, stamp, P_T_F if mounted else None)
        except MeasurementError as exc:
            self._defect(policy.bad_measurement, f"topic {topic} at {stamp:.9f} s: {exc}")
            return None
        return Reading(stamp, topic, sensor, kind, record, None if mounted else P_T_F,
                       msg.header.frame_id if hasattr(msg, "header") else "")


def _record(kind: str, msg, spec, sensor: str, stamp: float, M_T_S: gtsam.Pose3 | None = None):
    """The record of one message; ``M_T_S`` places a range sensor in its mount frame (None: its own frame)."""
    if kind == "event":
        return str(msg.data)
    if kind == "detection":
        p = msg.pose
        C_T_O = _pose_of(p.pose.position, p.pose.orientation)
        return PoseDetection(C_T_O, ros_to_gtsam_covariance(p.covariance, C_T_O), stamp=stamp)
    if kind in ("pad_pose", "ground_truth", "planned", "base"):
        if kind in ("pad_pose", "base"):
            pose = _pose_of(msg.pose.pose.position, msg.pose.pose.orientation)
            cov = V.covariance(ros_to_gtsam_covariance(msg.pose.covariance, pose), "covariance", 6)
        else:
            pose, cov = _pose_of(msg.pose.position, msg.pose.orientation), None
        if not np.all(np.isfinite(pose.matrix())):
            raise MeasurementError("pose: contains NaN or inf")
        return PoseReading(pose, cov, stamp)
    if kind == "depth":
        return TactileDepthImage(_depth(msg), spec.pixel_pitch, spec.max_depth, sensor=sensor, stamp=stamp)
    if kind == "range":  # +inf: no return (REP 117); the beam is free space up to max_range
        value, max_range = float(msg.range), float(msg.max_range)
        returned = bool(np.isfinite(value))
        if np.isnan(value) or value == -np.inf:
            raise MeasurementError(f"range: {value} (NaN, or -inf: closer than min_range) cannot place a return")
        M_T_S = gtsam.Pose3() if M_T_S is None else M_T_S
        return ProximityBeams(se3.translation(M_T_S)[None, :], M_T_S.rotation().matrix()[:, 2][None, :],
                              np.array([value if returned else max_range]), spec.sigma, max_range,
                              returned=np.array([returned]), sensor=sensor, stamp=stamp)
    if kind == "joints":
        return JointReading(tuple(msg.name), np.asarray(msg.position, dtype=float), spec.sigma, stamp=stamp)
    return PointCloud(_cloud_points(msg), sensor=sensor, stamp=stamp)


def _depth(msg) -> np.ndarray:
    """A 32FC1 / 64FC1 image's pixels (metres) as a float64 array (rows of ``step`` bytes, either byte order)."""
    dtype = _ENCODINGS[msg.encoding].newbyteorder(">" if msg.is_bigendian else "<")
    row = msg.width * dtype.itemsize
    if msg.step < row or len(msg.data) < msg.step * msg.height:
        raise MeasurementError(f"image: {len(msg.data)} bytes, step {msg.step} cannot hold "
                               f"{msg.height}×{msg.width} {msg.encoding}")
    data = np.asarray(msg.data, dtype=np.uint8)  # rosbags' own array: no copy
    rows = data[: msg.step * msg.height].reshape(msg.height, msg.step)[:, :row]
    return np.ascontiguousarray(rows).view(dtype).reshape(msg.height, msg.width).astype(float)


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


def _one_line(exc: Exception) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _salvage_rows(path: Path) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, type, log ns, raw) of a cut ROS 2 bag folder, in file order, up to where it breaks off."""

    for db in sorted(path.glob("*.db3")):
        data = db.read_bytes()
        page = int.from_bytes(data[16:18], "big") or 65536  # the sqlite header: page size, page count
        pages = int.from_bytes(data[28:32], "big")
        with tempfile.TemporaryDirectory() as tmp:  # padded to its declared size, sqlite reads the pages left
            copy = Path(tmp) / db.name
            copy.write_bytes(data + b"\0" * max(0, page * pages - len(data)))
            del data
            con = sqlite3.connect(f"file:{copy}?mode=ro", uri=True)
            try:
                topics = {i: (name, kind) for i, name, kind in con.execute("SELECT id, name, type FROM topics")}
                for topic_id, log_ns, raw in con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id"):
                    yield (*topics[topic_id], log_ns, raw)
            except sqlite3.DatabaseError:
                return
            finally:
                con.close()
    for file in sorted(path.glob("*.mcap")):
        data = file.read_bytes()
        if data[:8] != _MCAP_MAGIC:
            return
        yield from _mcap_records(memoryview(data)[8:], {}, {})


_MCAP_MAGIC = b"\x89MCAP0\r\n"


def _mcap_records(buf: memoryview, schemas: dict, channels: dict) -> Iterator[tuple[str, str, int, bytes]]:
    """The messages of MCAP records in ``buf`` (a file after its magic, or a chunk's records), in file order,
    up to the first record the buffer cuts off; an uncompressed chunk cut off is read as far as it goes."""
    from rosbags.rosbag2.storage_mcap import decompress

    def string(b: memoryview, at: int) -> tuple[str, int]:
        n = int.from_bytes(b[at:at + 4], "little")
        return bytes(b[at + 4:at + 4 + n]).decode(), at + 4 + n

    at = 0
    while at + 9 <= len(buf):
        op, size = buf[at], int.from_bytes(buf[at + 1:at + 9], "little")
        body = buf[at + 9:at + 9 + size]
        cut = len(body) < size
        at += 9 + size
        if op == 0x03 and not cut:  # schema: id, name, encoding, data
            schemas[int.from_bytes(body[:2], "little")] = string(body, 2)[0]
        elif op == 0x04 and not cut:  # channel: id, schema id, topic, ...
            topic, _ = string(body, 4)
            channels[int.from_bytes(body[:2], "little")] = (topic, schemas.get(int.from_bytes(body[2:4], "little")))
        elif op == 0x05 and not cut:  # message: channel, sequence, log time, publish time, data
            topic, msgtype = channels[int.from_bytes(body[:2], "little")]
            yield topic, msgtype, int.from_bytes(body[6:14], "little"), bytes(body[22:])
        elif op == 0x06 and len(body) >= 32:  # chunk: start, end, size, crc, compression, records
            compression, i = string(body, 28)
            n = int.from_bytes(body[i:i + 8], "little")
            records = body[i + 8:i + 8 + n]
            if compression == "":
                yield from _mcap_records(records, schemas, channels)
            elif len(records) == n:
                size = int.from_bytes(body[16:24], "little")
                crc = int.from_bytes(body[24:28], "little")
                yield from _mcap_records(memoryview(decompress(bytes(records), compression, size, crc)), schemas,
                                         channels)
        if cut:
            return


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
        """``PoseWithCovarianceStamped``: ``frame_T_B`` with its body-frame [ω; v] 6×6 covariance (written, as ROS
        has it, about the axes of ``frame``)."""
        pwc = self.types["geometry_msgs/msg/PoseWithCovariance"](pose=self._pose(T),
                                                                  covariance=gtsam_to_ros_covariance(cov, T))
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

    def event(self, topic: str, stamp: float, text: str) -> None:
        """``std_msgs/String`` logged at ``stamp`` (the message has no header)."""
        self._write(topic, self.types["std_msgs/msg/String"](data=text), stamp)

    def range(self, topic: str, frame: str, stamp: float, value: float, max_range: float,
              field_of_view: float = 0.05) -> None:
        """``Range`` of an infrared (ToF) sensor along +z of ``frame`` (``value`` +inf: no return, REP 117)."""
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
