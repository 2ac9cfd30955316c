"""The rig file: what a recording shows and how to read it (YAML or TOML, unknown keys refused).

A rig names the object (a catalogue entry or a mesh file with its unit), the
world frame of the recording's TF tree, and one entry per sensor: its topic,
the TF frame its readings are expressed in and its measurement model (noise,
front-end).  It also decides what a reader does with a defect of the recording
(:class:`Policy`): raise a :class:`~manipgraph.errors.MeasurementError`, or skip
the message and report it.  A rig with ``robot``, ``arms`` and ``grasps``
describes an object moved by grasps (joint states, ToF ranges in the gripper,
grasp events: ``examples/rigs/rubiks.yaml``); ``motion`` links the steps of a
detection rig by a random walk; ``tf_tolerance`` bounds how far a /tf lookup may
lie outside its samples; ``estimator`` chooses the online estimator and the
smoother (the same keys as a scenario's ``--set estimator.…``).

Example (``examples/rigs/can.yaml``)::

    object: {name: tomato_soup_can, initial_fit: lateral_surface}
    world_frame: world
    cameras:
      - {name: head_camera, topic: /head_camera/detection, frame: head_camera}
    tactile:
      - {name: gelsight_0, topic: /gelsight_0/depth, pose_topic: /gelsight_0/pose,
         pixel_pitch: 0.000232, max_depth: 0.0015, depth_sigma: 2.0e-5, patch_sigma: 1.0e-4}
    ground_truth: /ground_truth/object

Every problem becomes one :class:`~manipgraph.errors.ConfigError` naming the key.
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Literal, get_args, get_origin

import yaml
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, model_validator

from manipgraph.errors import ConfigError
from manipgraph.estimator_config import BatchSettings, EstimatorConfig, Isam2Settings, on_top_of
from manipgraph.overrides import merge, parse_overrides

Action = Literal["raise", "skip"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)


class ObjectSpec(_Strict):
    """The tracked object: a catalogue ``name`` or a ``mesh`` file in ``unit``."""

    name: str | None = Field(None, description="built-in object (`manipgraph objects` lists them)")
    mesh: str | None = Field(None, description="triangle mesh file (relative paths: from the rig file's folder)")
    unit: Literal["m", "cm", "mm"] | None = Field(None, description="unit of the mesh coordinates (required with mesh)")
    initial_fit: Literal["none", "lateral_surface"] = Field("none", description=(
        "'lateral_surface': fit each step first against a cylinder's side wall alone, then the whole object, "
        "so a tactile patch near a rim is not pulled onto a cap (Tiago GelSight thesis, §4.3.3)"))

    @model_validator(mode="after")
    def _one_source(self):
        if (self.name is None) == (self.mesh is None):
            raise ValueError("give exactly one of object.name (catalogue) or object.mesh (file)")
        if self.mesh is not None and self.unit is None:
            raise ValueError("object.unit is required with object.mesh ('m', 'cm' or 'mm')")
        return self


Kernel = Literal["none", "huber", "cauchy", "tukey", "geman_mcclure", "dcs", "welsch"]


class _Robust(_Strict):
    """Outlier handling of a pose sensor (a camera's detections, a depth camera's registered clouds).

    ``gate``: with a motion model, each reading is tested against the online prediction of its step (the
    previous estimate carried by the random walk), with the covariance of the prediction, of the reading and of
    the camera prior: a squared Mahalanobis distance beyond the χ²(6) quantile of ``1 − gate`` rejects the
    reading (left out of the online and the smoothed graph, listed in report.json and on stdout); None: no gate.
    Without a motion model a step has no prediction and nothing is gated.  ``kernel``: a robust kernel on the
    reading's factor (whitened width ``kernel_k``) for what the gate lets through."""

    gate: float | None = Field(1e-6, gt=0, lt=0.5, description=(
        "probability that a reading which agrees with the model is rejected (χ²(6) gate against the prediction; "
        "needs a motion model); null: no gate"))
    kernel: Kernel = Field("none", description="robust kernel of the reading's pose factor")
    kernel_k: float = Field(1.345, gt=0, description="the kernel's width (whitened units)")


class CameraSpec(_Robust):
    """A camera publishing object detections (``geometry_msgs/PoseWithCovarianceStamped`` in its frame)."""

    name: str = Field(..., description="the sensor's name (distinct across the rig)")
    topic: str = Field(..., description="its topic")
    frame: str = Field(..., description="TF frame of the camera; the detections' header.frame_id must name it")
    extrinsic: Literal["estimated", "known"] = Field("estimated", description=(
        "'estimated': the extrinsic W_T_C is one variable over the recording with a prior at its TF pose; "
        "'known': it is TF's pose, a constant (no camera variable: a long recording's steps are not all tied "
        "to one variable, which keeps iSAM2's cost per step flat; docs/io.md)"))
    extrinsic_sigma: float = Field(1e-6, gt=0, le=1.0, description=(
        "m and rad: σ of the prior on the camera extrinsic W_T_C taken from TF (extrinsic 'estimated')"))


class TactileSpec(_Strict):
    """A GelSight-style pad: depth images (``sensor_msgs/Image``, 32FC1 or 64FC1, metres of indentation)
    and its proprioceptive pose (``PoseWithCovarianceStamped`` in the world frame)."""

    name: str = Field(..., description="the sensor's name (distinct across the rig)")
    topic: str = Field(..., description="its topic")
    pose_topic: str = Field(..., description="the pad pose W_T_S with its covariance, stamped as the images")
    pixel_pitch: float = Field(..., gt=0, le=0.01, description="m per pixel of the published image")
    max_depth: float = Field(..., gt=0, le=0.05, description=(
        "m: deepest indentation; pixels at or beyond it are dropped"))
    depth_sigma: float = Field(..., gt=0, le=1e-3, description="m: depth noise per pixel")
    patch_sigma: float = Field(..., gt=0, le=5e-3, description=(
        "m: σ of each patch point in the tactile-patch factor (the larger of it and depth_sigma is used)"))
    point_kernel: Literal["huber", "cauchy", "none"] = Field("huber", description="per-point IRLS kernel")
    point_k: float = Field(1.345, gt=0, description="per-point kernel width (whitened units)")


class RangeSpec(_Strict):
    """A ToF / proximity sensor (``sensor_msgs/Range``): one beam along +z of its frame.  A range of +inf is
    "no return" (REP 117): the beam is free space up to ``max_range``."""

    name: str = Field(..., description="the sensor's name (distinct across the rig)")
    topic: str = Field(..., description="its topic")
    frame: str = Field(..., description="TF frame of its readings (header.frame_id)")
    sigma: float = Field(..., gt=0, le=0.1, description="m: range noise")
    mount_frame: str | None = Field(None, description=(
        "TF frame the beam is expressed in (e.g. the gripper carrying the sensor, whose pose is estimated); "
        "None: the world"))


class JointsSpec(_Strict):
    """Encoder readings (``sensor_msgs/JointState``)."""

    name: str = Field(..., description="the sensor's name (distinct across the rig)")
    topic: str = Field(..., description="its topic")
    sigma: float = Field(..., gt=0, le=0.1, description="rad (or m for prismatic joints): encoder noise")


class CloudSpec(_Robust):
    """A depth camera's point cloud (``sensor_msgs/PointCloud2``, float32/float64 x, y, z in metres), registered
    to the object by ICP (:class:`manipgraph.frontends.icp.IcpRegistration`, point-to-plane, with its covariance)
    from the step's prediction; the result is a pose measurement of the camera frame like a detection."""

    name: str = Field(..., description="the sensor's name (distinct across the rig)")
    topic: str = Field(..., description="its topic")
    frame: str = Field(..., description="TF frame of its readings (header.frame_id)")
    sigma: float = Field(2e-3, gt=0, le=0.05, description="m: per-point noise of the cloud")
    max_correspondence_distance: float = Field(0.01, gt=0, le=0.25, description=(
        "m: ICP's correspondence radius (how far the prediction may be off)"))
    extrinsic: Literal["estimated", "known"] = Field("estimated", description="as for a camera")
    extrinsic_sigma: float = Field(1e-6, gt=0, le=1.0, description=(
        "m and rad: σ of the prior on the depth camera's extrinsic W_T_C taken from TF (extrinsic 'estimated')"))


Pose6 = tuple[float, float, float, float, float, float]


class RobotSpec(_Strict):
    """The robot whose kinematics turn joint readings into sensor and gripper poses: a model of the library
    (``model``, grasp rigs) or any URDF (``urdf``, with its tool link and the ``joints`` entry that drives it;
    sensors in ``contacts`` are mounted on its links)."""

    model: Literal["rubiks_cell"] | None = Field(None, description=(
        "'rubiks_cell': the two-arm cell of the pre-touch Rubik's cube thesis (manipgraph.robots.cell.rubiks_cell: "
        "two Panda arms 'left' and 'right' with PR2 grippers)"))
    urdf: str | None = Field(None, description="a URDF file (relative paths: from the rig file's folder)")
    tool_link: str | None = Field(None, description="the URDF's tool link (the flange or gripper link)")
    tcp: Pose6 = Field((0.0,) * 6, description=(
        "the tool-centre point in the tool link: x, y, z (m) and a rotation vector (rad); the frame `tcp` a "
        "contact sensor may be mounted on"))
    joints: str | None = Field(None, description=(
        "name of the `joints` entry whose JointState messages drive the URDF (names as in the URDF, any order)"))
    base_frame: str | None = Field(None, description=(
        "TF frame of the URDF's root link (its world pose is looked up at each joint reading); null: the world "
        "frame"))

    @model_validator(mode="after")
    def _one_robot(self):
        if (self.model is None) == (self.urdf is None):
            raise ValueError("give exactly one of robot.model (a library robot) or robot.urdf (a URDF file)")
        if self.urdf is not None and (self.tool_link is None or self.joints is None):
            raise ValueError("robot.urdf needs robot.tool_link and robot.joints (the joints entry that drives it)")
        return self


class ContactSpec(_Strict):
    """A fingertip contact sensor: its contact points (and optional normals) in its own frame as
    ``sensor_msgs/PointCloud2`` (float32/float64 x, y, z in metres; normal_x… are read past), mounted on a link
    of the URDF robot: its pose is the robot's forward kinematics at the step's joint reading, with the joint
    noise carried to it (J Σq Jᵀ), and its points pull the object's surface onto them (the tactile-patch
    factor)."""

    name: str = Field(..., description="the sensor's name (distinct across the rig)")
    topic: str = Field(..., description="its topic")
    link: str = Field(..., description="the URDF link it is mounted on, or `tcp` (the robot's tool-centre point)")
    mount: Pose6 = Field((0.0,) * 6, description=(
        "the sensor's pose in that link: x, y, z (m) and a rotation vector (rad)"))
    sigma: float = Field(1e-3, gt=0, le=0.02, description="m: noise of each contact point")
    point_kernel: Literal["huber", "cauchy", "none"] = Field("huber", description="per-point IRLS kernel")
    point_k: float = Field(1.345, gt=0, description="per-point kernel width (whitened units)")


class ArmSpec(_Strict):
    """One arm of the robot: its encoders, its base calibration and the sensor on its gripper."""

    name: str = Field(..., description="the arm in the robot model ('left' or 'right' for rubiks_cell)")
    joints: str = Field(..., description="name of the `joints` entry with this arm's encoder readings")
    base_topic: str = Field(..., description=(
        "PoseWithCovarianceStamped in the world frame: the calibrated base pose W_T_B and its covariance, "
        "published before the first event"))
    gripper_frame: str = Field(..., description="frame name of the gripper G (planned grasps are stamped in it)")
    tof: str | None = Field(None, description="name of the `ranges` entry on this gripper (its mount_frame)")


class GraspsSpec(_Strict):
    """An object moved by grasps (pre-touch Rubik's cube thesis, ch. 3): the event stream and the noise of each
    grasp event.  Every σ is per axis of the gripper frame G ([ω; v]); see :mod:`manipgraph.tracking.grasps`."""

    events: str = Field(..., description=(
        "std_msgs/String topic: 'pickup ARM', 'home ARM', 'scan ARM', 'turn', 'transfer ARM', stamped by log time"))
    planned: str = Field(..., description=(
        "PoseStamped topic: the planned in-hand pose G_T_O of a pickup or transfer, header.frame_id the gripper"))
    pickup_sigma: float = Field(2e-3, ge=0, le=0.02, description="m: in-hand offset after the pick-up (z, x of G)")
    turn_slip_sigma: float = Field(2.8e-3, ge=0, le=0.02, description="m: in-hand slip during a face turn (z, x of G)")
    regrasp_sigma: float = Field(1.8e-3, ge=0, le=0.02, description="m: execution error of a transfer (z, x of G)")
    regrasp_sigma_rot: float = Field(0.0087, ge=0, le=0.2, description="rad: rotation about the pinch axis y of G")
    centring_sigma: float = Field(4e-3, ge=0, le=0.05, description=(
        "m: how far a transfer's pinch may move the object along the closing axis y of G"))
    pinch_sigma: float = Field(2e-4, ge=0, le=0.005, description=(
        "m / rad: what the pinch leaves along the closing axis and of the tilt about z, x of G"))
    gate: float = Field(0.016, gt=0, le=0.05, description=(
        "m: a beam whose residual at the predicted pose exceeds this is left out of the graph"))
    free_samples: int = Field(3, ge=0, le=20, description="free-space samples per beam of the proximity factor")
    robust: Literal["huber", "cauchy", "tukey", "geman_mcclure", "dcs", "welsch"] = Field("huber", description=(
        "robust kernel of the proximity factor"))
    robust_k: float = Field(1.345, gt=0, description="robust kernel width of the proximity factor (whitened)")


class MotionSpec(_Strict):
    """How the object moves between two steps of a detection recording (the process model), e.g.
    ``motion: {model: constant_pose, sigma_rot: 0.05, sigma_trans: 0.01}``.

    'none': steps are independent re-detections.  'constant_pose': a random walk,
    ``X(t+1) = X(t) · Exp(ξ)``, ξ ~ N(0, Δt · diag(σ_rot², σ_rot², σ_rot², σ_trans², σ_trans², σ_trans²))
    in the object's body frame (a Wiener process on the pose: the variance grows with the time between steps)."""

    model: Literal["none", "constant_pose"] = Field("none", description=(
        "'none': independent steps; 'constant_pose': the random walk above"))
    sigma_rot: float = Field(0.05, gt=0, le=10.0, description="rad/√s: rotation process noise density")
    sigma_trans: float = Field(0.01, gt=0, le=10.0, description="m/√s: translation process noise density")


# The estimators a rig starts from (its `estimator` keys are applied on top): detections are tracked by the
# fixed-lag smoother with the tracker's defaults, every camera extrinsic kept in its window (every detection ties
# its step to the camera: over the whole history iSAM2's step grows with the recording, over the window it does
# not; docs/io.md), the recording smoothed by Powell's dogleg (a 20 µm tactile patch makes LM's damping too weak
# to stop a bad first step); a grasp sequence is short, so iSAM2 checks every variable at every update and takes
# one update per event, and the run is smoothed by LM (the rubiks study, docs/scenarios/rubiks.md).
DETECTION_ESTIMATOR = EstimatorConfig(kind="fixed_lag", smoother="dogleg", batch=BatchSettings(max_iterations=50))
GRASP_ESTIMATOR = EstimatorConfig(kind="isam2", smoother="lm", batch=BatchSettings(check_observability=False),
                                  isam2=Isam2Settings(relinearize_threshold=0.01, relinearize_skip=1,
                                                      partial_relinearization_check=False, step_iterations=0))


class Policy(_Strict):
    """What a reader does with each defect of a recording: 'raise' a MeasurementError, or 'skip' the
    message (or topic) and list it in the report.  Skips are never silent."""

    out_of_order: Action = Field("raise", description="a stamp older than the previous one on the same topic")
    duplicate_stamp: Action = Field("raise", description="two messages with one stamp on the same topic")
    unknown_encoding: Action = Field("raise", description="an image encoding other than 32FC1 / 64FC1")
    missing_frame: Action = Field("raise", description="a header.frame_id TF cannot place in the world")
    missing_topic: Action = Field("raise", description="a topic the rig names that the recording lacks")
    bad_measurement: Action = Field("raise", description="a message whose record fails validation (NaN, mm, …)")
    missing_truth: Action = Field("raise", description=(
        "a step whose true pose cannot be interpolated within ground_truth_tolerance ('skip': its errors are left "
        "out, listed)"))
    damaged: Action = Field("raise", description=(
        "a recording that cannot be read to its end (cut, corrupt): 'skip' tracks what was readable and lists "
        "how far that was"))


class Rig(_Strict):
    """One recording's setup: the object, the world frame, the sensors with their topics, frames and noise, the
    robot, the motion model, the ground truth and how stamps are matched, the estimator and the defect policy."""

    object: ObjectSpec = Field(..., description="the tracked object")
    world_frame: str = Field("world", description="root frame of /tf and /tf_static; trajectories are in it")
    cameras: tuple[CameraSpec, ...] = Field((), description="cameras publishing object detections")
    tactile: tuple[TactileSpec, ...] = Field((), description="GelSight-style pads (depth images and pad poses)")
    ranges: tuple[RangeSpec, ...] = Field((), description="ToF / proximity sensors")
    joints: tuple[JointsSpec, ...] = Field((), description="encoder readings")
    clouds: tuple[CloudSpec, ...] = Field((), description="depth cameras' point clouds, registered by ICP")
    contacts: tuple[ContactSpec, ...] = Field((), description="fingertip contact sensors on the URDF robot")
    robot: RobotSpec | None = Field(None, description="the robot: a library model (grasp rig) or a URDF")
    arms: tuple[ArmSpec, ...] = Field((), description="the robot's arms (grasp rig)")
    grasps: GraspsSpec | None = Field(None, description="grasp events and their noise (an object moved by grasps)")
    motion: MotionSpec = Field(MotionSpec(), description="the process model between two steps")
    ground_truth: str | None = Field(None, description="PoseStamped topic of the true object pose W_T_O, if any")
    tf_tolerance: float = Field(0.0, ge=0.0, le=1.0, description=(
        "s: how far a lookup may lie outside the stamps of a /tf transform (held at the nearest one); beyond it "
        "the reading is refused (missing_frame policy); between two stamps transforms are interpolated on SE(3)"))
    ground_truth_tolerance: float = Field(0.1, ge=0.0, le=10.0, description=(
        "s: the truth at a step's stamp is interpolated on SE(3) between the ground-truth samples around it, "
        "each at most this far from the stamp; beyond it the step's truth is refused (missing_truth policy)"))
    step_sensor: str | None = Field(None, description=(
        "name of the camera or cloud whose readings define the steps (a step's stamp is its reading's); "
        "null: any camera's or cloud's reading starts a step, another one's within step_window joins it"))
    step_window: float = Field(0.0, ge=0.0, le=1.0, description=(
        "s: a step gathers the other sensors' readings stamped within this window of its step-sensor reading "
        "(each to the nearest step; 0: the exact stamp); in a grasp rig, the messages within this window after "
        "a step's first one"))
    reorder_window: float = Field(0.5, ge=0.0, le=10.0, description=(
        "s: the reader re-sorts messages by header stamp within this window of the newest stamp seen (a bag "
        "logged in arrival order); a message later than that is out of order (out_of_order policy)"))
    estimator: EstimatorConfig = Field(DETECTION_ESTIMATOR, description=(
        "the online estimator and the smoother of the whole recording (manipgraph.estimator_config); the keys "
        "given apply on top of DETECTION_ESTIMATOR, or GRASP_ESTIMATOR for a rig with grasps"))
    policy: Policy = Field(Policy(), description="what the reader does with each defect of a recording")
    _source: str | None = PrivateAttr(None)  # the file this rig was read from (set by parse/load)

    @model_validator(mode="before")
    @classmethod
    def _estimator_onto_default(cls, data):
        if isinstance(data, dict):
            default = GRASP_ESTIMATOR if data.get("grasps") is not None else DETECTION_ESTIMATOR
            data = {**data, "estimator": on_top_of(default, data.get("estimator", {}))}
        return data

    @model_validator(mode="after")
    def _distinct(self):
        groups = (self.cameras, self.tactile, self.ranges, self.joints, self.clouds, self.contacts)
        names = [s.name for group in groups for s in group]
        topics = [s.topic for group in groups for s in group] + [t.pose_topic for t in self.tactile] + [
            a.base_topic for a in self.arms]
        for what, items in (("sensor name", names), ("topic", topics)):
            dup = sorted({n for n in items if items.count(n) > 1})
            if dup:
                raise ValueError(f"{what}s must be distinct: {dup} appear more than once")
        if self.grasps is not None:
            if self.robot is None or not self.arms:
                raise ValueError("grasps: a grasp-sequence rig needs `robot` and `arms`")
            if self.cameras or self.tactile:
                raise ValueError("grasps: a grasp-sequence rig tracks from grasp events, joints and ranges; "
                                 "its cameras and tactile entries would be ignored: remove them")
        joints, ranges = {j.name for j in self.joints}, {r.name: r for r in self.ranges}
        for i, arm in enumerate(self.arms):
            if arm.joints not in joints:
                raise ValueError(f"arms.{i}.joints: no joints entry named {arm.joints!r} (have {sorted(joints)})")
            if arm.tof is not None and (arm.tof not in ranges or ranges[arm.tof].mount_frame != arm.gripper_frame):
                raise ValueError(f"arms.{i}.tof: needs a ranges entry named {arm.tof!r} with mount_frame "
                                 f"{arm.gripper_frame!r}")
        if self.arms and self.robot is None:
            raise ValueError("arms: name the robot they belong to (`robot`)")
        if self.grasps is not None and self.robot.model is None:
            raise ValueError("robot: a grasp-sequence rig needs a library robot (robot.model)")
        urdf = self.robot is not None and self.robot.urdf is not None
        if self.contacts and not urdf:
            raise ValueError("contacts: a contact sensor is placed by the robot's kinematics; give robot.urdf")
        if urdf and self.robot.joints not in joints:
            raise ValueError(f"robot.joints: no joints entry named {self.robot.joints!r} (have {sorted(joints)})")
        pose_sensors = [s.name for s in (*self.cameras, *self.clouds)]
        if self.step_sensor is not None and self.step_sensor not in pose_sensors:
            raise ValueError(f"step_sensor: {self.step_sensor!r} is not a camera or cloud of the rig "
                             f"(have {pose_sensors})")
        return self

    def topics(self) -> dict[str, str]:
        """Every topic the rig reads → the message type it expects (ROS 2 spelling)."""
        out = {c.topic: "geometry_msgs/msg/PoseWithCovarianceStamped" for c in self.cameras}
        for t in self.tactile:
            out[t.topic] = "sensor_msgs/msg/Image"
            out[t.pose_topic] = "geometry_msgs/msg/PoseWithCovarianceStamped"
        out |= {r.topic: "sensor_msgs/msg/Range" for r in self.ranges}
        out |= {j.topic: "sensor_msgs/msg/JointState" for j in self.joints}
        out |= {c.topic: "sensor_msgs/msg/PointCloud2" for c in (*self.clouds, *self.contacts)}
        out |= {a.base_topic: "geometry_msgs/msg/PoseWithCovarianceStamped" for a in self.arms}
        if self.grasps is not None:
            out[self.grasps.events] = "std_msgs/msg/String"
            out[self.grasps.planned] = "geometry_msgs/msg/PoseStamped"
        if self.ground_truth is not None:
            out[self.ground_truth] = "geometry_msgs/msg/PoseStamped"
        return out

    def path(self, name: str) -> Path:
        """A file the rig names: relative paths are from the rig file's folder."""
        path = Path(name)
        return path if path.is_absolute() or self._source is None else Path(self._source).parent / path

    def object_model(self):
        """The object model the rig names (catalogue entry or mesh)."""
        from manipgraph import objects

        if self.object.name is not None:
            return objects.get(self.object.name)
        return objects.from_mesh(self.path(self.object.mesh), units=self.object.unit)


def _models(annotation) -> list[type[BaseModel]]:
    """The rig models an annotation holds (a model, a tuple of models, an optional model)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for arg in get_args(annotation) for m in _models(arg)]


def _model_at(loc: tuple) -> type[BaseModel] | None:
    """The model whose key ``loc`` names (list indexes skipped), for an unknown key's allowed keys."""
    model: type[BaseModel] | None = Rig
    for part in loc:
        if isinstance(part, int) or model is None:
            continue
        field = model.model_fields.get(part)
        found = _models(field.annotation) if field is not None else []
        model = found[0] if found else None
    return model


def _problem(error: dict) -> str:
    where = ".".join(str(p) for p in error["loc"]) or "(rig)"
    if error["type"] == "extra_forbidden":
        model = _model_at(error["loc"][:-1])
        if model is not None:
            return (f"{where}: unknown key; {_section(model)} takes {', '.join(model.model_fields)} "
                    "(`manipgraph rig --schema` describes each)")
    if error["type"] == "model_type":
        model = _model_at(error["loc"])
        if model is not None:
            return (f"{where}: {error['input']!r} is not a section; give a mapping of {', '.join(model.model_fields)}"
                    f" (e.g. {{{next(iter(model.model_fields))}: …}}; `manipgraph rig --schema`)")
    return f"{where}: {error['msg']}"


def _section(model: type[BaseModel]) -> str:
    return "the rig" if model is Rig else model.__name__


def _type(annotation) -> str:
    """A field's type as the rig file spells it."""
    origin, args = get_origin(annotation), get_args(annotation)
    if origin is Literal:
        return " \\| ".join(f"`{a}`" for a in args)
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return f"[{annotation.__name__}](#{annotation.__name__.lower()})"
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        return f"list of {_type(args[0])}"
    if origin is tuple and len(args) != 2 or origin is tuple and args[1] is not Ellipsis:
        if len(set(args)) == 1:
            return f"list of {len(args)} {_type(args[0])}s"
        return "list of " + ", ".join(_type(a) for a in args)
    if args:  # a union
        return " \\| ".join(_type(a) for a in args if a is not type(None)) + (
            " \\| null" if type(None) in args else "")
    return {float: "number", int: "integer", str: "text", bool: "true \\| false"}.get(annotation, str(annotation))


def _default(value) -> str:
    if isinstance(value, BaseModel):
        return "its defaults"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    return "`null`" if value is None else "`[]`" if value == () else f"`{value}`"


def reference() -> str:
    """The rig file's reference (Markdown), generated from the models themselves: every section, every key
    with its type, its default (or "required") and its description.  ``docs/rig.md`` is this text (tested)."""
    lines = ["# The rig file: reference", "",
             "Generated from the rig's models (`manipgraph/io/rig.py`) by `manipgraph rig --schema`; "
             "`tests/io/test_rig.py` checks that this page is current.  A rig is YAML or TOML; unknown keys are "
             "refused with the keys the section takes.", ""]
    seen: list[type[BaseModel]] = []
    todo = [Rig]
    while todo:
        model = todo.pop(0)
        if model in seen:
            continue
        seen.append(model)
        doc = " ".join((model.__doc__ or "").split())
        lines += [f"## {model.__name__}", "", doc, "", "| key | type | default | description |",
                  "| --- | --- | --- | --- |"]
        for name, field in model.model_fields.items():
            default = "required" if field.is_required() else _default(field.default)
            description = " ".join((field.description or "").split()).replace("|", "\\|")
            lines.append(f"| `{name}` | {_type(field.annotation)} | {default} | {description} |")
            todo += _models(field.annotation)
        lines.append("")
    return "\n".join(lines)


def parse(data: dict, source: str | None = None) -> Rig:
    """Validate a rig given as a mapping; one ConfigError naming every bad key (an unknown key with the keys its
    section takes)."""
    try:
        rig = Rig.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(_problem(e) for e in exc.errors())
        raise ConfigError(f"rig{f' {source}' if source else ''}: {problems}") from None
    rig._source = source
    return rig


def load(path: str | Path, overrides: Iterable[str] = ()) -> Rig:
    """Read a rig file (``.yaml`` / ``.yml`` / ``.toml``), with ``--set``-style ``overrides`` (``KEY=VALUE`` items
    of dotted keys, :func:`manipgraph.overrides.parse_overrides`) applied on top of it."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"rig: no file {path}")
    text = path.read_text()
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else yaml.safe_load(text)
    except (tomllib.TOMLDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(f"rig {path}: not valid {'TOML' if path.suffix == '.toml' else 'YAML'}: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"rig {path}: expected a mapping at the top level, got {type(data).__name__}")
    return parse(merge(data, parse_overrides(overrides)), str(path))
