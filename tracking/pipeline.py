"""A recording through the tracking graph: the online estimator message by message, then the batch smoother.

:func:`track` reads a bag with :class:`~manipgraph.io.bag.BagReader` (streaming,
merged by stamp), gathers the readings of one header stamp into one step
(:func:`observations`), updates the rig's online estimator after each step (the
online estimate, as the robot would have had it: iSAM2 unless the rig's
``estimator.kind`` names another) and, once the recording ends, solves the whole
sequence in batch (offline, the rig's ``estimator.smoother``).  It writes into ``out``:

* ``online.tum``, ``smoothed.tum`` — the object ``W_T_O`` per step (TUM format,
  world frame of the rig), ``online_cov.npz``, ``smoothed_cov.npz`` — the 6×6
  body-frame covariances ([ω; v], see :mod:`manipgraph.io.tum`);
* ``report.json`` — the smoothed estimate's χ² per factor family, the online
  rejections, unobserved directions, every message the rig's policy skipped;
* with a ground-truth topic: ``ground_truth.tum`` and ``errors.json`` (ATE, RPE,
  mean absolute per-axis error of both estimates);
* with ``record=True``: ``track.rrd``, the 3-D recording (:mod:`manipgraph.io.recording`) on a timeline
  per step and per stamp — the online estimate with its 3σ position ellipsoid, the truth (grey), the camera
  and pad frames, each patch's points in the world, the position and rotation error per step, iSAM2's χ²
  and degrees of freedom per factor family per step (``chi2/online/<family>``, ``dof/online/<family>``);
  once the recording ends, the smoothed estimate of every step beside it (``smoothed/object``, its errors,
  its χ² at the last step); skipped messages, rejections, iSAM2 rebuilds and relinearisations as events.

A step is the readings stamped within the rig's ``step_window`` after its first
one (default 0: one exact header stamp), each topic at most once: the camera's
detection (one camera per step), and per pad its pose and depth image.  The
step's stamp is its first reading's.  A step without a
detection is skipped and reported.  Every file is written whole or not at all;
on Ctrl-C (``KeyboardInterrupt``) the online results of the steps done so far
are written, marked ``"interrupted": true`` in the report, and the interrupt
is re-raised.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from manipgraph import se3
from manipgraph.errors import MeasurementError
from manipgraph.frontends.tactile import depth_image_to_patch
from manipgraph.io import tum
from manipgraph.io.bag import BagReader, Reading
from manipgraph.io.recording import GREY, NULL, Recording
from manipgraph.io.rig import Rig
from manipgraph.metrics import AXES, ate, per_axis_error, position_error, rotation_error, rpe
from manipgraph.records import ProximityBeams, TactilePatch
from manipgraph.tracking.graph import Observation, OnlineTracker, Touch, View, smooth
from manipgraph.tracking.grasps import ArmModel, GraspTracker

PLOTS = ("error", "chi2", "dof")  # the recording's time-series views
SMOOTHED = (20, 170, 160, 255)  # the smoothed estimate's colour in the recording


@dataclass
class TrackResult:
    """What :func:`track` wrote and estimated."""

    out: Path
    stamps: list[float] = field(default_factory=list)
    online: list[gtsam.Pose3] = field(default_factory=list)
    smoothed: list[gtsam.Pose3] = field(default_factory=list)
    truth: list[gtsam.Pose3] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    messages: int = 0
    errors: dict | None = None
    interrupted: bool = False


def _step_of(rig: Rig, readings: list[Reading], skipped: list[str], prediction: gtsam.Pose3 | None = None,
             icp: dict | None = None) -> tuple[Observation | None, gtsam.Pose3 | None]:
    """One step's readings → an :class:`Observation` (``None`` when it has no detection) and the true pose.

    A cloud is registered by ICP (``icp``: rig cloud name → registration) from the step's detection if it has
    one, else from ``prediction`` (the last estimate)."""
    stamp = readings[0].stamp
    by: dict[tuple[str, str], Reading] = {}
    for r in readings:
        if (r.sensor, r.kind) in by:
            raise MeasurementError(f"topic {r.topic}: two messages ({by[(r.sensor, r.kind)].stamp:.9f} s and "
                                   f"{r.stamp:.9f} s) within one step of step_window {rig.step_window} s; "
                                   "shorten the rig's step_window")
        by[(r.sensor, r.kind)] = r
    truth = by.get(("ground_truth", "ground_truth"))
    cams = [(i, by[(c.name, "detection")]) for i, c in enumerate(rig.cameras) if (c.name, "detection") in by]
    if len(cams) > 1:
        raise MeasurementError(f"step at {stamp:.9f} s: detections from {len(cams)} cameras; one per step is tracked")
    views = []
    for j, c in enumerate(rig.clouds):
        cloud = by.get((c.name, "cloud"))
        if cloud is None:
            continue
        start = cams[0][1].W_T_F.compose(cams[0][1].record.C_T_O) if cams else prediction
        if start is None:
            skipped.append(f"topic {cloud.topic} at {stamp:.9f} s: a cloud with neither a detection nor an earlier "
                           "estimate to start ICP from; the cloud is skipped")
            continue
        try:
            fit = icp[c.name].register(cloud.record.p_S, cloud.W_T_F.between(start), c.sigma, stamp=stamp)
        except MeasurementError as exc:
            if rig.policy.bad_measurement == "raise":
                raise MeasurementError(f"topic {cloud.topic} at {stamp:.9f} s: ICP: {exc}") from None
            skipped.append(f"topic {cloud.topic} at {stamp:.9f} s: ICP: {exc}")
            continue
        views.append(View(len(rig.cameras) + j, cloud.W_T_F, fit.as_detection(),
                          None if c.extrinsic == "known" else c.extrinsic_sigma))
    if not cams and not views:
        skipped.append(f"step at {stamp:.9f} s: no detection from any camera or cloud; the step is skipped")
        return None, None
    touches = []
    for body, t in enumerate(rig.tactile):
        image, pose = by.get((t.name, "depth")), by.get((t.name, "pad_pose"))
        if image is None or pose is None:
            if (image is None) != (pose is None):
                skipped.append(f"step at {stamp:.9f} s: {t.name} has {'a pose' if image is None else 'an image'} "
                               "without its pair; the pad is left out of this step")
            continue
        try:
            patch = depth_image_to_patch(image.record, t.depth_sigma)
        except MeasurementError:  # fewer than 3 pixels in contact: nothing touched
            continue
        touches.append(Touch(pose.record.pose, pose.record.covariance,
                             TactilePatch(patch.p_S, max(t.patch_sigma, patch.sigma), patch.sensor),
                             body=body, point_kernel=None if t.point_kernel == "none" else t.point_kernel,
                             point_k=t.point_k))
    if cams:
        index, det = cams[0]
        cam = rig.cameras[index]
        obs = Observation(stamp, det.W_T_F, det.record, tuple(touches), camera=index,
                          camera_sigma=None if cam.extrinsic == "known" else cam.extrinsic_sigma, views=tuple(views))
    else:
        first, *rest = views
        obs = Observation(stamp, first.W_T_C, first.detection, tuple(touches), camera=first.camera,
                          camera_sigma=first.camera_sigma, views=tuple(rest))
    return obs, None if truth is None else truth.record.pose


def groups(reader: BagReader) -> Iterator[list[Reading]]:
    """The reader's stream in steps: the readings stamped within ``rig.step_window`` of each step's first one."""
    pending: list[Reading] = []
    for reading in reader:
        if pending and reading.stamp < pending[0].stamp:
            raise MeasurementError(f"topic {reading.topic}: stamp {reading.stamp:.9f} s arrives after the step "
                                   f"at {pending[0].stamp:.9f} s; log each message at its header stamp")
        if pending and reading.stamp > pending[0].stamp + reader.rig.step_window:
            yield pending
            pending = []
        pending.append(reading)
    if pending:
        yield pending


def observations(reader: BagReader, skipped: list[str], predict: Callable[[], gtsam.Pose3 | None] = lambda: None
                 ) -> Iterator[tuple[Observation, gtsam.Pose3 | None]]:
    """Group the reader's stream into steps (``rig.step_window``) and yield them as observations; ``predict()``
    gives the estimate a step's cloud registration starts from when the step has no detection."""
    from manipgraph.frontends.icp import IcpRegistration

    model = reader.rig.object_model() if reader.rig.clouds else None
    icp = {c.name: IcpRegistration(model, max_correspondence_distance=c.max_correspondence_distance)
           for c in reader.rig.clouds}
    for readings in groups(reader):
        obs, truth = _step_of(reader.rig, readings, skipped, predict(), icp)
        if obs is not None:
            yield obs, truth


class _DetectionRun:
    """Detections, tactile patches (and the rig's motion model) per step: :mod:`.graph`."""

    def __init__(self, rig: Rig, model):
        self.rig, self.model = rig, model
        self.online = OnlineTracker(model, estimator=rig.estimator, initial_fit=rig.object.initial_fit,
                                    motion=rig.motion, cameras=len(rig.cameras) + len(rig.clouds))
        self.seen: list[Observation] = []

    def steps(self, reader: BagReader, skipped: list[str]):
        last: list[gtsam.Pose3 | None] = [None]  # the latest online estimate (a cloud's ICP starts from it)
        for obs, truth in observations(reader, skipped, lambda: last[0]):
            estimate = self.online.update(obs)
            t = len(self.seen)
            self.seen.append(obs)
            last[0] = estimate.pose(X(t))
            yield obs.stamp, last[0], estimate.covariance(X(t)), truth, obs

    def report(self):
        return self.online.tracker.estimate().report()

    def smooth(self):
        est = smooth(self.model, self.seen, estimator=self.rig.estimator, initial_fit=self.rig.object.initial_fit,
                     motion=self.rig.motion)
        return est, [X(t) for t in range(len(self.seen))]


class _GraspRun:
    """Grasp events, joint readings and ToF sweeps: :class:`~manipgraph.tracking.grasps.GraspTracker`.  A step
    is a scan: its stamp is the scan event's, its pose the object's estimate right after the sweep."""

    def __init__(self, rig: Rig, model):
        self.rig, self.model = rig, model
        self.arms = {a.name: a for a in rig.arms}
        self.joints = {a.joints: a.name for a in rig.arms}
        self.ranges = {r.name: r for r in rig.ranges}
        self.tof = {a.tof: a.name for a in rig.arms if a.tof is not None}
        self.tracker: GraspTracker | None = None
        self.bases: dict[str, Reading] = {}
        self.keys: list[int] = []

    def _tracker(self, stamp: float) -> GraspTracker:
        if self.tracker is None:
            missing = [a for a in self.arms if a not in self.bases]
            if missing:
                raise MeasurementError(f"grasp event at {stamp:.9f} s before the base calibration of arms {missing} "
                                       f"(topics {[self.arms[a].base_topic for a in missing]})")
            robot = robot_arms(self.rig.robot.model)
            sigma = {j.name: j.sigma for j in self.rig.joints}
            self.tracker = GraspTracker(self.model, {
                name: ArmModel(robot[name], self.bases[name].record.pose, self.bases[name].record.covariance,
                               sigma[a.joints]) for name, a in self.arms.items()}, self.rig.grasps, self.rig.estimator)
        return self.tracker

    def _q(self, by: dict, arm: str, stamp: float, event: str) -> np.ndarray:
        reading = by.get(("joints", self.arms[arm].joints))
        if reading is None:
            topic = next(j.topic for j in self.rig.joints if j.name == self.arms[arm].joints)
            raise MeasurementError(f"grasp event {event!r} at {stamp:.9f} s: no JointState of arm {arm!r} "
                                   f"({topic}) at its stamp")
        names = tuple(self.tracker.arms[arm].robot.joint_names)
        rec = reading.record
        if tuple(rec.names) != names:
            raise MeasurementError(f"topic {reading.topic}: joints {list(rec.names)}, the robot's arm {arm!r} has "
                                   f"{list(names)} (in that order)")
        return rec.q

    def _planned(self, by: dict, arm: str, stamp: float, event: str) -> gtsam.Pose3:
        reading = by.get(("planned", "grasps"))
        if reading is None or reading.frame != self.arms[arm].gripper_frame:
            raise MeasurementError(f"grasp event {event!r} at {stamp:.9f} s: needs the planned grasp on "
                                   f"{self.rig.grasps.planned} in frame {self.arms[arm].gripper_frame!r} at its stamp")
        return reading.record.pose

    def steps(self, reader: BagReader, skipped: list[str]):
        scan = None  # (arm, joint reading, stamp, beams so far)
        truth = None
        for readings in groups(reader):
            by = {(r.kind, r.sensor): r for r in readings}
            stamp = readings[0].stamp
            event = by.get(("event", "grasps"))
            if event is not None and scan is not None:
                yield self._close(scan, truth)
                scan, truth = None, None
            for r in readings:
                if r.kind == "base":
                    self.bases[r.sensor] = r
                elif r.kind == "ground_truth":
                    truth = r.record.pose
            if event is not None:
                scan = self._event(event.record, by, stamp)
            for r in readings:
                if r.kind != "range":
                    continue
                if scan is None or self.tof.get(r.sensor) != scan[0]:
                    skipped.append(f"topic {r.topic} at {r.stamp:.9f} s: a range reading outside a scan of its arm")
                    continue
                scan[3].append(r.record)
        if scan is not None:
            yield self._close(scan, truth)
        if self.tracker is not None:
            self.tracker.finish()

    def _event(self, text: str, by: dict, stamp: float):
        kind, *args = text.split()
        arity = {"pickup": 1, "home": 1, "scan": 1, "turn": 0, "transfer": 1}
        if kind not in arity or len(args) != arity[kind]:
            raise MeasurementError(f"topic {self.rig.grasps.events} at {stamp:.9f} s: event {text!r} is not one of "
                                   "'pickup ARM', 'home ARM', 'scan ARM', 'turn', 'transfer ARM'")
        if args and args[0] not in self.arms:
            raise MeasurementError(f"grasp event {text!r} at {stamp:.9f} s: unknown arm {args[0]!r}; the rig's arms "
                                   f"are {list(self.arms)}")
        tracker = self._tracker(stamp)
        if kind == "pickup":
            tracker.start(args[0], self._planned(by, args[0], stamp, text))
        elif kind == "home":
            if args[0] != tracker.holder:
                raise MeasurementError(f"grasp event {text!r} at {stamp:.9f} s: the {tracker.holder} arm holds")
            self.keys.append(tracker.at_home(self._q(by, args[0], stamp, text))[0])
        elif kind == "scan":
            return args[0], self._q(by, args[0], stamp, text), stamp, []
        elif kind == "turn":
            tracker.turn()
        else:
            tracker.transfer(args[0], self._q(by, args[0], stamp, text), self._planned(by, args[0], stamp, text))
        return None

    def _close(self, scan, truth):
        arm, q, stamp, beams = scan
        tracker = self.tracker
        tracker.scan(arm, q, _sweep(beams, self.ranges[self.arms[arm].tof].sigma) if beams else None)
        return stamp, tracker.W_T_O(), tracker.covariance(), truth, None

    def report(self):
        return self.tracker.tracker.estimate().report()

    def smooth(self):
        return self.tracker.smooth(), self.keys


def _sweep(beams: list[ProximityBeams], sigma: float) -> ProximityBeams:
    """One sweep's readings as one record (beams in the gripper frame)."""
    max_range = {b.max_range for b in beams}
    if len(max_range) != 1:
        raise MeasurementError(f"sweep: its readings' max_range differ ({sorted(max_range)} m)")
    return ProximityBeams(np.vstack([b.origin_S for b in beams]), np.vstack([b.direction_S for b in beams]),
                          np.concatenate([b.range for b in beams]), sigma, max_range.pop(),
                          returned=np.concatenate([b.returned for b in beams]), sensor=beams[0].sensor)


def track(bag: str | Path, rig: Rig, out: str | Path, *, progress: Callable[[int, int], None] | None = None,
          record: bool = False) -> TrackResult:
    """Track the object through ``bag`` as ``rig`` describes it; write the files listed in the module docstring.

    ``progress(messages_read, messages_total)`` is called after every step; ``record`` also writes
    ``track.rrd``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model = rig.object_model()
    reader = BagReader(bag, rig)
    result = TrackResult(out)
    run = _GraspRun(rig, model) if rig.grasps is not None else _DetectionRun(rig, model)
    online_cov: list[np.ndarray] = []
    recording = Recording(out / "track.rrd", name=Path(bag).name, plots=PLOTS) if record else NULL
    try:
        try:
            for stamp, pose, cov, truth, obs in run.steps(reader, result.skipped):
                t = len(result.stamps)
                result.stamps.append(stamp)
                result.online.append(pose)
                online_cov.append(cov)
                if truth is not None:
                    result.truth.append(truth)
                if recording.enabled:
                    _record_step(recording, model, t, stamp, obs, pose, cov, truth)
                    recording.report("online", run.report())
                if progress is not None:
                    progress(reader.messages_read, reader.total)
        except KeyboardInterrupt:
            result.interrupted = True
        for line in reader.skipped + result.skipped:
            recording.event(f"skipped: {line}", level="WARN")
        result.skipped = reader.skipped + result.skipped
        result.messages = reader.messages_read
        if not result.stamps:
            what = rig.grasps.events if rig.grasps is not None else [c.topic for c in rig.cameras]
            raise MeasurementError(f"bag {bag}: no step (a detection, or a scan event) on {what}")
        frame = rig.world_frame
        n = len(result.stamps)
        tum.write_trajectory(out / "online.tum", result.stamps, result.online, frame=frame)
        tum.write_covariances(out / "online_cov.npz", result.stamps, online_cov, frame=frame)
        report = {"interrupted": result.interrupted, "steps": n, "messages": result.messages,
                  "skipped": result.skipped, "online": _report_dict(run.report())}
        if not result.interrupted:
            smoothed, keys = run.smooth()
            result.smoothed = [smoothed.pose(k) for k in keys[:n]]
            if recording.enabled:
                _record_smoothed(recording, model, result.stamps, smoothed, keys[:n], result.truth)
            tum.write_trajectory(out / "smoothed.tum", result.stamps, result.smoothed, frame=frame)
            tum.write_covariances(out / "smoothed_cov.npz", result.stamps,
                                  [smoothed.covariance(k) for k in keys[:n]], frame=frame)
            report["smoothed"] = _report_dict(smoothed.report())
        if len(result.truth) == n:
            tum.write_trajectory(out / "ground_truth.tum", result.stamps, result.truth, frame=frame)
            result.errors = {name: _errors(result.truth, poses)
                             for name, poses in (("online", result.online), ("smoothed", result.smoothed)) if poses}
            _write_json(out / "errors.json", result.errors)
        _write_json(out / "report.json", report)
    finally:
        recording.close()
    if result.interrupted:
        raise KeyboardInterrupt
    return result


def robot_arms(model: str) -> dict:
    """The arms (name → kinematic model of the gripper pose in the base) of a library robot named by a rig."""
    from manipgraph.robots.cell import rubiks_cell

    cell = {"rubiks_cell": rubiks_cell}[model]()
    return {"left": cell.left.arm, "right": cell.right.arm}


def _record_step(recording: Recording, model, t: int, stamp: float, obs: Observation | None, W_T_O: gtsam.Pose3,
                 cov: np.ndarray | None, truth: gtsam.Pose3 | None) -> None:
    """Step ``t`` of the 3-D recording: the online estimate, the truth, the sensors and their errors."""
    recording.step(t, stamp)
    recording.object_pose("online/object", model, W_T_O, covariance=cov)
    if obs is not None:
        recording.frame(f"camera_{obs.camera}", obs.W_T_C, axis_length=0.05)
    for i, touch in enumerate(obs.touches if obs is not None else ()):
        recording.frame(f"pad_{i}", touch.W_T_S, axis_length=0.02)
        W_T_P = touch.W_T_S.compose(touch.mount)
        recording.points(f"pad_{i}_patch", se3.transform_points(W_T_P, touch.patch.p_S), radius=0.0005)
    if truth is not None:
        recording.object_pose("truth/object", model, truth, color=GREY)
        recording.scalar("error/position", position_error(truth, W_T_O))
        recording.scalar("error/rotation", rotation_error(truth, W_T_O))


def _record_smoothed(recording: Recording, model, stamps: list[float], smoothed, keys: list[int],
                     truth: list[gtsam.Pose3]) -> None:
    """The batch solve of the whole sequence (object key ``keys[t]`` at step ``t``) on the recording's timeline,
    beside the online estimate."""
    for t, (stamp, key) in enumerate(zip(stamps, keys)):
        recording.step(t, stamp)
        W_T_O = smoothed.pose(key)
        recording.object_pose("smoothed/object", model, W_T_O, covariance=smoothed.covariance(key), color=SMOOTHED)
        if len(truth) == len(stamps):
            recording.scalar("error/smoothed/position", position_error(truth[t], W_T_O))
            recording.scalar("error/smoothed/rotation", rotation_error(truth[t], W_T_O))
    recording.report("smoothed", smoothed.report())


def _errors(truth: list[gtsam.Pose3], poses: list[gtsam.Pose3]) -> dict:
    per_axis = np.abs([per_axis_error(T, E) for T, E in zip(truth, poses)]).mean(axis=0)
    row = {"ate_m": ate(truth, poses), "rpe_m": rpe(truth, poses) if len(poses) > 1 else None}
    row |= {f"mae_{a}": float(v) for a, v in zip(AXES, per_axis)}
    return row


def _report_dict(report) -> dict:
    return {"residuals": {k: {"factors": r.factors, "dof": r.dof, "chi2": r.chi2} for k, r in report.residuals.items()},
            "unobserved": [u.message for u in report.unobserved], "rejected": [r.message for r in report.rejected],
            "solver": {k: v if isinstance(v, (int, float, str, bool)) or v is None else str(v)
                       for k, v in report.solver.items()}}


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(json.dumps(data, indent=2))
    tmp.replace(path)
