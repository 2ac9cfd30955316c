"""Test helpers: a recording written with rosbags alone, as a user's own logging would write it.

An object follows a random walk (the rig's ``constant_pose`` process model, so its NEES is a χ² fact) in
front of a fixed camera on ``/tf_static``; the camera publishes ``PoseWithCovarianceStamped`` detections
whose noise is drawn about the camera's axes and whose covariance is written as ROS has it (x, y, z, rx, ry,
rz about the header frame); the truth is a ``PoseStamped``.  Variants: gross outliers at chosen steps,
ground truth on its own grid, stamp jitter, logging latency (messages logged at their arrival time).

Nothing of manipgraph is used to write or to draw: the truth, the noise and the covariance conventions are
numpy and gtsam only, so a reader that gets a convention wrong disagrees with this file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import gtsam
import numpy as np

WORLD, CAMERA = "world", "camera"
DETECTION, TRUTH = "/camera/detection", "/ground_truth/object"
SIGMA_T = np.array([0.002, 0.002, 0.006])  # m along the camera's x, y, z (depth)
SIGMA_R = np.array([0.010, 0.010, 0.020])  # rad about the camera's x, y, z
SIGMA_ROT, SIGMA_TRANS = 0.05, 0.01  # the rig's default constant_pose densities (rad/√s, m/√s)
W_T_C = gtsam.Pose3(gtsam.Rot3.Ypr(0.0, 0.6, 0.0).compose(gtsam.Rot3.Ypr(-np.pi / 2, 0.0, -np.pi / 2)),
                    np.array([-0.4, 0.0, 0.5]))  # looking along +x of the world, tilted down


@dataclass
class Outside:
    """What was written: the detection stamps, the true pose at each, the detections and their covariances
    about the camera axes ([θ; t], rotation first)."""

    stamps: list[float] = field(default_factory=list)
    truth: list[gtsam.Pose3] = field(default_factory=list)
    C_T_O: list[gtsam.Pose3] = field(default_factory=list)
    cov_C: np.ndarray = field(default_factory=lambda: np.diag(np.r_[SIGMA_R, SIGMA_T] ** 2))


def random_walk(n: int, dt: float, rng: np.random.Generator) -> list[gtsam.Pose3]:
    """``n`` poses of X(t+1) = X(t) · Exp(ξ), ξ ~ N(0, Δt diag(σ_rot² I, σ_trans² I))."""
    poses = [gtsam.Pose3(gtsam.Rot3.Ypr(0.3, 0.1, -0.2), np.array([0.4, 0.0, 0.05]))]
    sig = np.sqrt(dt) * np.r_[[SIGMA_ROT] * 3, [SIGMA_TRANS] * 3]
    for _ in range(n - 1):
        poses.append(poses[-1].compose(gtsam.Pose3.Expmap(rng.normal(0.0, sig))))
    return poses


def interpolate(stamps: np.ndarray, poses: list[gtsam.Pose3], t: float) -> gtsam.Pose3:
    """The pose at ``t`` on the constant-twist path between the two samples around it."""
    i = int(np.searchsorted(stamps, t, side="right")) - 1
    if stamps[i] == t:
        return poses[i]
    s = (t - stamps[i]) / (stamps[i + 1] - stamps[i])
    return poses[i].compose(gtsam.Pose3.Expmap(s * gtsam.Pose3.Logmap(poses[i].between(poses[i + 1]))))


def write(path: Path, n: int = 200, *, seed: int = 0, dt: float = 0.1, outliers: tuple[int, ...] = (),
          outlier_m: float = 0.2, truth_grid: bool = False, jitter: float = 0.0, latency: float = 0.0,
          storage: str = "sqlite3") -> Outside:
    """Write the recording; return what it holds (see the module docstring).

    ``truth_grid``: the truth is logged on its own grid (``k·dt``, one sample more at the end) and the true
    pose at a detection's stamp is the interpolation of that grid; ``jitter``: each detection stamp moves by
    U(−jitter, jitter) s; ``latency``: the detections are logged ``latency`` s after their stamp (arrival
    order, as ``ros2 bag record`` logs), the truth at its stamp; ``outliers``: steps whose detection is moved
    by ``outlier_m`` along a random direction."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    rng = np.random.default_rng(seed)
    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    grid = np.arange(n + (1 if truth_grid else 0)) * dt
    walk = random_walk(len(grid), dt, rng)
    stamps = grid[:n] + (rng.uniform(-jitter, jitter, n) if jitter else 0.0)
    if jitter:
        stamps[0] = abs(stamps[0])
    out = Outside()

    def time(t: float):
        ns = int(round(t * 1e9))
        return T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def header(t: float, frame: str):
        return T["std_msgs/msg/Header"](stamp=time(t), frame_id=frame)

    def pose_msg(P: gtsam.Pose3):
        q, p = P.rotation().toQuaternion(), P.translation()
        return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                                           orientation=T["geometry_msgs/msg/Quaternion"](x=q.x(), y=q.y(), z=q.z(),
                                                                                        w=q.w()))

    rows: list[tuple[int, str, str, object]] = []  # (log ns, topic, type, message)
    q, p = W_T_C.rotation().toQuaternion(), W_T_C.translation()
    tf = T["geometry_msgs/msg/TransformStamped"](
        header=header(0.0, WORLD), child_frame_id=CAMERA,
        transform=T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2]),
                                                   rotation=T["geometry_msgs/msg/Quaternion"](x=q.x(), y=q.y(),
                                                                                             z=q.z(), w=q.w())))
    rows.append((0, "/tf_static", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=[tf])))
    cov_ros = np.zeros((6, 6))
    cov_ros[:3, :3], cov_ros[3:, 3:] = np.diag(SIGMA_T ** 2), np.diag(SIGMA_R ** 2)  # x y z rx ry rz
    for k, t in enumerate(stamps):
        W_T_O = interpolate(grid, walk, t) if truth_grid or jitter else walk[k]
        C_T_O = W_T_C.between(W_T_O)
        theta, delta = rng.normal(0.0, SIGMA_R), rng.normal(0.0, SIGMA_T)  # about / along the camera's axes
        u = rng.normal(size=3)  # drawn at every step: the variants share every other draw
        if k in outliers:
            delta = delta + outlier_m * u / np.linalg.norm(u)
        meas = gtsam.Pose3(gtsam.Rot3.Expmap(theta).compose(C_T_O.rotation()), C_T_O.translation() + delta)
        out.stamps.append(float(t))
        out.truth.append(W_T_O)
        out.C_T_O.append(meas)
        msg = T["geometry_msgs/msg/PoseWithCovarianceStamped"](
            header=header(t, CAMERA),
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose_msg(meas), covariance=cov_ros.ravel()))
        rows.append((int(round((t + latency) * 1e9)), DETECTION, "geometry_msgs/msg/PoseWithCovarianceStamped", msg))
    for t, W_T_O in (zip(grid, walk) if truth_grid else zip(stamps, out.truth)):
        rows.append((int(round(t * 1e9)), TRUTH, "geometry_msgs/msg/PoseStamped",
                     T["geometry_msgs/msg/PoseStamped"](header=header(t, WORLD), pose=pose_msg(W_T_O))))
    rows.sort(key=lambda r: r[0])
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = {}
        for ns, topic, msgtype, msg in rows:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conns[topic], ns, store.serialize_cdr(msg, msgtype))
    return out


def rig_data(**extra) -> dict:
    """The rig a user would write for it: the random-walk motion model at its default densities."""
    return {"object": {"name": "rubiks_cube"}, "world_frame": WORLD, "ground_truth": TRUTH,
            "cameras": [{"name": "camera", "topic": DETECTION, "frame": CAMERA}],
            "motion": {"model": "constant_pose"}, **extra}
