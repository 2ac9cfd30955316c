"""The rig file: what a recording shows and how to read it (YAML or TOML, unknown keys refused).

A rig names the object (a catalogue entry or a mesh file with its unit), the
world frame of the recording's TF tree, and one entry per sensor: its topic,
the TF frame its readings are expressed in and its measurement model (noise,
front-end).  It also decides what a reader does with a defect of the recording
(:class:`Policy`): raise a :class:`~manipgraph.errors.MeasurementError`, or skip
the message and report it.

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
from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, model_validator

from manipgraph.errors import ConfigError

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


class CameraSpec(_Strict):
    """A camera publishing object detections (``geometry_msgs/PoseWithCovarianceStamped`` in its frame)."""

    name: str
    topic: str
    frame: str = Field(..., description="TF frame of the camera; the detections' header.frame_id must name it")
    extrinsic_sigma: float = Field(1e-6, gt=0, le=1.0, description=(
        "m and rad: σ of the prior on the camera extrinsic W_T_C taken from TF"))


class TactileSpec(_Strict):
    """A GelSight-style pad: depth images (``sensor_msgs/Image``, 32FC1 or 64FC1, metres of indentation)
    and its proprioceptive pose (``PoseWithCovarianceStamped`` in the world frame)."""

    name: str
    topic: str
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
    """A ToF / proximity sensor (``sensor_msgs/Range``): one beam along +z of its frame."""

    name: str
    topic: str
    frame: str
    sigma: float = Field(..., gt=0, le=0.1, description="m: range noise")


class JointsSpec(_Strict):
    """Encoder readings (``sensor_msgs/JointState``)."""

    name: str
    topic: str
    sigma: float = Field(..., gt=0, le=0.1, description="rad (or m for prismatic joints): encoder noise")


class CloudSpec(_Strict):
    """A depth camera's point cloud (``sensor_msgs/PointCloud2``, float32/float64 x, y, z in metres)."""

    name: str
    topic: str
    frame: str


class SolverSpec(_Strict):
    """The batch smoother run over the whole recording (and over each step's initial fit)."""

    method: Literal["dogleg", "lm", "gauss_newton"] = "dogleg"
    max_iterations: int = Field(50, ge=1, le=1000)


class Policy(_Strict):
    """What a reader does with each defect of a recording: 'raise' a MeasurementError, or 'skip' the
    message (or topic) and list it in the report.  Skips are never silent."""

    out_of_order: Action = Field("raise", description="a stamp older than the previous one on the same topic")
    duplicate_stamp: Action = Field("raise", description="two messages with one stamp on the same topic")
    unknown_encoding: Action = Field("raise", description="an image encoding other than 32FC1 / 64FC1")
    missing_frame: Action = Field("raise", description="a header.frame_id TF cannot place in the world")
    missing_topic: Action = Field("raise", description="a topic the rig names that the recording lacks")
    bad_measurement: Action = Field("raise", description="a message whose record fails validation (NaN, mm, …)")


class Rig(_Strict):
    """One recording's setup (see the module docstring)."""

    object: ObjectSpec
    world_frame: str = Field("world", description="root frame of /tf and /tf_static; trajectories are in it")
    cameras: tuple[CameraSpec, ...] = ()
    tactile: tuple[TactileSpec, ...] = ()
    ranges: tuple[RangeSpec, ...] = ()
    joints: tuple[JointsSpec, ...] = ()
    clouds: tuple[CloudSpec, ...] = ()
    ground_truth: str | None = Field(None, description="PoseStamped topic of the true object pose W_T_O, if any")
    step_window: float = Field(0.0, ge=0.0, le=1.0, description=(
        "s: a step gathers the messages stamped within this window after its first one (0: one exact stamp); "
        "a topic may appear once per step"))
    solver: SolverSpec = SolverSpec()
    policy: Policy = Policy()
    _source: str | None = PrivateAttr(None)  # the file this rig was read from (set by parse/load)

    @model_validator(mode="after")
    def _distinct(self):
        names = [s.name for group in (self.cameras, self.tactile, self.ranges, self.joints, self.clouds) for s in group]
        topics = [s.topic for group in (self.cameras, self.tactile, self.ranges, self.joints, self.clouds)
                  for s in group] + [t.pose_topic for t in self.tactile]
        for what, items in (("sensor name", names), ("topic", topics)):
            dup = sorted({n for n in items if items.count(n) > 1})
            if dup:
                raise ValueError(f"{what}s must be distinct: {dup} appear more than once")
        return self

    def topics(self) -> dict[str, str]:
        """Every topic the rig reads → the message type it expects (ROS 2 spelling)."""
        out = {c.topic: "geometry_msgs/msg/PoseWithCovarianceStamped" for c in self.cameras}
        for t in self.tactile:
            out[t.topic] = "sensor_msgs/msg/Image"
            out[t.pose_topic] = "geometry_msgs/msg/PoseWithCovarianceStamped"
        out |= {r.topic: "sensor_msgs/msg/Range" for r in self.ranges}
        out |= {j.topic: "sensor_msgs/msg/JointState" for j in self.joints}
        out |= {c.topic: "sensor_msgs/msg/PointCloud2" for c in self.clouds}
        if self.ground_truth is not None:
            out[self.ground_truth] = "geometry_msgs/msg/PoseStamped"
        return out

    def object_model(self):
        """The object model the rig names (catalogue entry or mesh)."""
        from manipgraph import objects

        if self.object.name is not None:
            return objects.get(self.object.name)
        mesh = Path(self.object.mesh)
        if not mesh.is_absolute() and self._source is not None:
            mesh = Path(self._source).parent / mesh
        return objects.from_mesh(mesh, units=self.object.unit)


def parse(data: dict, source: str | None = None) -> Rig:
    """Validate a rig given as a mapping; one ConfigError naming every bad key."""
    try:
        rig = Rig.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc']) or '(rig)'}: {e['msg']}" for e in exc.errors())
        raise ConfigError(f"rig{f' {source}' if source else ''}: {problems}") from None
    rig._source = source
    return rig


def load(path: str | Path) -> Rig:
    """Read a rig file (``.yaml`` / ``.yml`` / ``.toml``)."""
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
    return parse(data, str(path))
