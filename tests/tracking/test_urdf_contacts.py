"""A URDF robot the library does not ship (pybullet's KUKA iiwa) holding a cube between two fingertip contact
sensors, seen by a camera whose extrinsic is estimated: the recording is written with rosbags alone and the
truth placed by pybullet's own forward kinematics, so neither depends on the library's kinematics."""

import json

import gtsam
import numpy as np
import pytest

from manipgraph.io import rig as rig_file
from manipgraph.tracking.pipeline import track

pybullet = pytest.importorskip("pybullet")
pybullet_data = pytest.importorskip("pybullet_data")

URDF = f"{pybullet_data.getDataPath()}/kuka_iiwa/model.urdf"
TOOL, JOINTS = "lbr_iiwa_link_7", tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8))
HALF = 0.0285  # m: half the Rubik's cube
TCP = gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, 0.10]))
FINGERS = {"finger_left": gtsam.Pose3(gtsam.Rot3.Rx(np.pi / 2), np.array([0.0, HALF, 0.0])),  # z into the cube
           "finger_right": gtsam.Pose3(gtsam.Rot3.Rx(-np.pi / 2), np.array([0.0, -HALF, 0.0]))}
TCP_T_O = gtsam.Pose3(gtsam.Rot3.Ry(0.15), np.array([0.002, 0.0, -0.001]))  # the grasp: faces ⊥ y on the pads
SIGMA_Q, SIGMA_P = 2e-4, 5e-4  # rad per joint, m per contact point
SIGMA_T, SIGMA_R = np.array([0.002, 0.002, 0.006]), np.array([0.01, 0.01, 0.02])  # about the camera's axes
W_T_C = gtsam.Pose3(gtsam.Rot3.Ypr(np.pi, 0.5, 0.0).compose(gtsam.Rot3.Ypr(-np.pi / 2, 0.0, -np.pi / 2)),
                    np.array([1.6, 0.0, 1.4]))  # looking back at the arm, tilted down
POSES = 8


def _fk_pybullet(q: np.ndarray) -> gtsam.Pose3:
    """The tool link's world pose at ``q`` by pybullet (base at the origin)."""
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(URDF, useFixedBase=True, physicsClientId=client)
        for j in range(7):
            pybullet.resetJointState(body, j, q[j], physicsClientId=client)
        state = pybullet.getLinkState(body, 6, computeForwardKinematics=True, physicsClientId=client)
        x, y, z, w = state[5]
        return gtsam.Pose3(gtsam.Rot3.Quaternion(w, x, y, z), np.array(state[4]))
    finally:
        pybullet.disconnect(client)


def _write(path, seed=0):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    rng = np.random.default_rng(seed)
    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types

    def header(t, frame):
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=0), frame_id=frame)

    def quat(R):
        q = R.toQuaternion()
        return T["geometry_msgs/msg/Quaternion"](x=q.x(), y=q.y(), z=q.z(), w=q.w())

    def pose(P):
        p = P.translation()
        return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                                           orientation=quat(P.rotation()))

    W_T_C_tf = W_T_C.compose(gtsam.Pose3.Expmap(np.r_[0.002, -0.002, 0.003, 0.003, -0.002, 0.004]))  # calibrated off
    rows = []
    p = W_T_C_tf.translation()
    tf = T["geometry_msgs/msg/TransformStamped"](
        header=header(0, "world"), child_frame_id="camera",
        transform=T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2]),
                                                   rotation=quat(W_T_C_tf.rotation())))
    rows.append((0, "/tf_static", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=[tf])))
    fields = [T["sensor_msgs/msg/PointField"](name=n, offset=4 * i, datatype=7, count=1)
              for i, n in enumerate(("x", "y", "z", "normal_x", "normal_y", "normal_z"))]
    cov = np.diag(np.r_[SIGMA_T, SIGMA_R] ** 2)  # ROS order x y z rx ry rz, about the camera's axes
    truth = []
    q0 = np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.8, 0.0])
    for k in range(POSES):
        t = float(k + 1)
        q = q0 + rng.uniform(-1.0, 1.0, 7) * [1.0, 0.3, 0.3, 0.3, 1.0, 0.6, 1.0]  # the pinch axis turns widely
        W_T_tcp = _fk_pybullet(q).compose(TCP)
        W_T_O = W_T_tcp.compose(TCP_T_O)
        truth.append(W_T_O)
        rows.append((t, "/iiwa/joint_states", "sensor_msgs/msg/JointState", T["sensor_msgs/msg/JointState"](
            header=header(t, ""), name=list(JOINTS), position=q + rng.normal(0.0, SIGMA_Q, 7),
            velocity=np.zeros(0), effort=np.zeros(0))))
        for name in FINGERS:
            g = np.stack(np.meshgrid(np.linspace(-0.005, 0.005, 4), np.linspace(-0.005, 0.005, 4)), -1).reshape(-1, 2)
            pts = np.c_[g, rng.normal(0.0, SIGMA_P, len(g))]  # on the pad (z = 0): the cube's face
            cloud = np.c_[pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1))].astype("<f4")
            rows.append((t, f"/{name}/contacts", "sensor_msgs/msg/PointCloud2", T["sensor_msgs/msg/PointCloud2"](
                header=header(t, name), height=1, width=len(cloud), fields=fields, is_bigendian=False,
                point_step=24, row_step=24 * len(cloud), data=np.frombuffer(cloud.tobytes(), np.uint8),
                is_dense=True)))
        C_T_O = W_T_C.between(W_T_O)
        meas = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0.0, SIGMA_R)).compose(C_T_O.rotation()),
                           C_T_O.translation() + rng.normal(0.0, SIGMA_T))
        rows.append((t, "/camera/detection", "geometry_msgs/msg/PoseWithCovarianceStamped",
                     T["geometry_msgs/msg/PoseWithCovarianceStamped"](
                         header=header(t, "camera"),
                         pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(meas), covariance=cov.ravel()))))
        rows.append((t, "/ground_truth/cube", "geometry_msgs/msg/PoseStamped",
                     T["geometry_msgs/msg/PoseStamped"](header=header(t, "world"), pose=pose(W_T_O))))
    with Writer(path, version=9) as writer:
        conns = {}
        for t, topic, msgtype, msg in rows:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conns[topic], int(t * 1e9), store.serialize_cdr(msg, msgtype))
    return truth


def _rig(contacts=True) -> dict:
    def six(P):
        return [*P.translation(), *gtsam.Rot3.Logmap(P.rotation())]

    return {"object": {"name": "rubiks_cube"}, "world_frame": "world", "ground_truth": "/ground_truth/cube",
            "cameras": [{"name": "camera", "topic": "/camera/detection", "frame": "camera", "extrinsic_sigma": 0.01}],
            "joints": [{"name": "iiwa", "topic": "/iiwa/joint_states", "sigma": SIGMA_Q}],
            "robot": {"urdf": URDF, "tool_link": TOOL, "joints": "iiwa", "tcp": six(TCP)},
            "contacts": [{"name": n, "topic": f"/{n}/contacts", "link": "tcp", "mount": six(M), "sigma": SIGMA_P}
                         for n, M in FINGERS.items()] if contacts else []}


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("iiwa")
    truth = _write(tmp / "bag")
    return truth, track(tmp / "bag", rig_file.parse(_rig()), tmp / "out"), tmp


def test_fingertip_contacts_on_a_urdf_robot_track_the_grasped_cube(tracked):
    """The two pads, placed by the iiwa's kinematics at each joint reading, pin the cube along the pinch axis
    (its y) to the contact noise at every pose; the camera alone leaves it at its detection error there."""
    truth, result, tmp = tracked
    assert len(result.stamps) == POSES and result.truth_steps == list(range(POSES))
    assert not [s for s in result.skipped if "contact" in s]
    alone = track(tmp / "bag", rig_file.parse({**_rig(contacts=False), "joints": []} | {"robot": None}),
                  tmp / "alone")
    pinch = lambda poses: np.abs([T.transformTo(P.translation())[1] for T, P in zip(truth, poses)])  # noqa: E731
    assert pinch(result.smoothed).max() < 1e-3 and pinch(result.online).max() < 1e-3
    assert pinch(alone.smoothed).mean() > 3 * pinch(result.smoothed).mean()
    report = json.loads((result.out / "report.json").read_text())
    assert report["smoothed"]["residuals"]["tactile_patch"]["factors"] == 2 * POSES  # both pads, every pose


def test_a_contact_rig_needs_a_urdf_robot_and_its_joints():
    from manipgraph.errors import ConfigError

    data = _rig()
    with pytest.raises(ConfigError, match="contacts: a contact sensor is placed by the robot's kinematics"):
        rig_file.parse({**data, "robot": None})
    with pytest.raises(ConfigError, match="robot.joints: no joints entry named 'arm'"):
        rig_file.parse({**data, "robot": {**data["robot"], "joints": "arm"}})
    with pytest.raises(ConfigError, match="exactly one of robot.model"):
        rig_file.parse({**data, "robot": {**data["robot"], "model": "rubiks_cell"}})
