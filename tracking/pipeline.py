"""A recording through the tracking graph: the online estimator message by message, then the batch smoother.

:func:`track` reads a bag with :class:`~manipgraph.io.bag.BagReader` (streaming,
merged by stamp), gathers the readings of one header stamp into one step
(:func:`observations`), updates the rig's online estimator after each step (the
online estimate, as the robot would have had it: for a detection recording a fixed-lag
smoother that keeps the camera extrinsics, for a grasp recording iSAM2, unless the rig's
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
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from manipgraph import se3
from manipgraph.errors import ConfigError, MeasurementError
from manipgraph.estimators.estimate import Estimate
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
    truth: list[gtsam.Pose3] = field(default_factory=list)  # at the steps ``truth_steps``
    truth_steps: list[int] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    rejected: list[str] = field(default_factory=list)
    messages: int = 0
    errors: dict | None = None
    interrupted: bool = False
    online_estimate: Estimate | None = None  # the online tracker's after the last step (calibration variables too)
    smoothed_estimate: Estimate | None = None  # the batch solution of the whole recording


DRIVING = ("detection", "cloud")  # the kinds of reading that can define a detection rig's steps
MEMBERS = ("detection", "cloud", "depth", "pad_pose", "contact")  # the kinds a detection rig's step gathers


def _step_of(rig: Rig, driver: Reading, members: list[Reading], skipped: list[str],
             prediction: gtsam.Pose3 | None = None, icp: dict | None = None, robot=None) -> Observation | None:
    """One step's readings → an :class:`Observation` (``None`` when no pose sensor measured it).

    ``driver`` is the step sensor's reading (its stamp is the step's), ``members`` the other sensors' readings
    gathered to it.  Every camera detection and registered cloud is a view; the driver's, when it has one, is
    the observation's own.  A cloud is registered by ICP (``icp``: rig cloud name → registration) from the
    step's first detection if it has one, else from ``prediction`` (the last estimate).  A contact sensor's
    points are a touch at the pose the URDF ``robot`` gives its mount at the step's joint reading
    (:func:`_contacts`)."""
    stamp = driver.stamp
    by = {(r.sensor, r.kind): r for r in (driver, *members)}
    views: list[View] = []
    for i, c in enumerate(rig.cameras):
        det = by.get((c.name, "detection"))
        if det is not None:
            views.append(View(i, det.W_T_F, det.record, None if c.extrinsic == "known" else c.extrinsic_sigma,
                              *_robust(c)))
    first = views[0] if views else None
    for j, c in enumerate(rig.clouds):
        cloud = by.get((c.name, "cloud"))
        if cloud is None:
            continue
        start = first.W_T_C.compose(first.detection.C_T_O) if first is not None else prediction
        if start is None:
            skipped.append(f"topic {cloud.topic} at {cloud.stamp:.9f} s: a cloud with neither a detection nor an "
                           "earlier estimate to start ICP from; the cloud is skipped")
            continue
        try:
            fit = icp[c.name].register(cloud.record.p_S, cloud.W_T_F.between(start), c.sigma, stamp=stamp)
        except MeasurementError as exc:
            if rig.policy.bad_measurement == "raise":
                raise MeasurementError(f"topic {cloud.topic} at {cloud.stamp:.9f} s: ICP: {exc}") from None
            skipped.append(f"topic {cloud.topic} at {cloud.stamp:.9f} s: ICP: {exc}")
            continue
        views.append(View(len(rig.cameras) + j, cloud.W_T_F, fit.as_detection(),
                          None if c.extrinsic == "known" else c.extrinsic_sigma, *_robust(c)))
    if not views:
        skipped.append(f"step at {stamp:.9f} s: no detection from any camera or cloud; the step is skipped")
        return None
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
    touches += _contacts(rig, robot, by, stamp, skipped)
    names = [c.name for c in (*rig.cameras, *rig.clouds)]  # a view's camera index → its sensor
    own = next((v for v in views if names[v.camera] == driver.sensor), views[0])
    main, *rest = [own] + [v for v in views if v is not own]
    return Observation(stamp, main.W_T_C, main.detection, tuple(touches), camera=main.camera,
                       camera_sigma=main.camera_sigma, views=tuple(rest), robust=main.robust,
                       robust_k=main.robust_k, gate=main.gate)


def _mount(pose6) -> gtsam.Pose3:
    """A rig's (x, y, z, rotation vector) as a pose."""
    return gtsam.Pose3(gtsam.Rot3.Expmap(np.asarray(pose6[3:], dtype=float)), np.asarray(pose6[:3], dtype=float))


def _contacts(rig: Rig, robot, by: dict, stamp: float, skipped: list[str]) -> list[Touch]:
    """The step's contact readings as touches: each link carrying a sensor is one pose variable at
    ``W_T_B · FK(q, link)`` with the joint noise carried to it (J Σq Jᵀ: the kinematic factor of the joint
    reading with q marginalised; the sensors on one link share it, so the reading is counted once), each
    sensor's points a tactile patch at its ``mount`` in that link."""
    if not rig.contacts:
        return []
    spec = rig.robot
    joints = by.get((spec.joints, "joints"))
    sigma = next(j.sigma for j in rig.joints if j.name == spec.joints)
    touches = []
    links = sorted({spec.tool_link if c.link == "tcp" else c.link for c in rig.contacts})  # one pose per link
    for c in rig.contacts:
        reading = by.get((c.name, "contact"))
        if reading is None:
            continue
        if joints is None:
            skipped.append(f"topic {c.topic} at {reading.stamp:.9f} s: no JointState of {spec.joints!r} within "
                           f"step_window of the step at {stamp:.9f} s; the contact is left out")
            continue
        order = {name: i for i, name in enumerate(joints.record.names)}
        missing = [n for n in robot.joint_names if n not in order]
        if missing:
            raise MeasurementError(f"topic {joints.topic} at {joints.stamp:.9f} s: joints {missing} of the URDF "
                                   f"robot are missing (has {list(joints.record.names)})")
        q = joints.record.q[[order[n] for n in robot.joint_names]]
        link, L_T_S = (spec.tool_link, _mount(spec.tcp).compose(_mount(c.mount))) if c.link == "tcp" else (
            c.link, _mount(c.mount))
        B_T_L, cov = robot.pose_covariance(q, np.full(robot.n_joints, sigma), link)
        W_T_B = joints.W_T_F if joints.W_T_F is not None else gtsam.Pose3()
        p_S = reading.record.p_S
        if len(p_S) < 3:
            continue  # fewer than 3 points in contact: nothing touched
        kernel = None if c.point_kernel == "none" else c.point_kernel
        touches.append(Touch(W_T_B.compose(B_T_L), cov, TactilePatch(p_S, c.sigma, c.name),
                             body=len(rig.tactile) + links.index(link), mount=L_T_S, point_kernel=kernel,
                             point_k=c.point_k))
    return touches


def _robust(spec) -> tuple[str | None, float, float | None]:
    """A pose sensor's (kernel, kernel width, gate) as a :class:`View` takes them."""
    return None if spec.kernel == "none" else spec.kernel, spec.kernel_k, spec.gate


def groups(reader: BagReader) -> Iterator[list[Reading]]:
    """The reader's stream in steps: the readings stamped within ``rig.step_window`` of each step's first one
    (a grasp rig's steps: events with the readings stamped with them)."""
    pending: list[Reading] = []
    for reading in reader:
        if pending and reading.stamp > pending[0].stamp + reader.rig.step_window:
            yield pending
            pending = []
        pending.append(reading)
    if pending:
        yield pending


class _Truth:
    """Ground-truth samples, interpolated on SE(3) at a step's stamp (rig ``ground_truth_tolerance``)."""

    def __init__(self, rig: Rig):
        self.tolerance = rig.ground_truth_tolerance
        self.samples: deque[tuple[float, gtsam.Pose3]] = deque()

    def add(self, reading: Reading) -> None:
        self.samples.append((reading.stamp, reading.record.pose))

    def at(self, t: float) -> tuple[gtsam.Pose3 | None, str]:
        """The true pose at ``t`` (None, and why, when no samples lie around it within the tolerance); samples
        before the one at or before ``t`` are dropped (steps come in stamp order)."""
        samples = self.samples
        while len(samples) >= 2 and samples[1][0] <= t:
            samples.popleft()
        if samples and samples[0][0] == t:
            return samples[0][1], ""
        if len(samples) < 2 or samples[0][0] > t:
            side = "before its first" if samples and samples[0][0] > t else "after its last"
            return None, (f"the step lies {side} ground-truth sample, which the truth is never extrapolated "
                          "beyond")
        (t0, T0), (t1, T1) = samples[0], samples[1]
        if t - t0 > self.tolerance or t1 - t > self.tolerance:
            return None, (f"the ground-truth samples around it ({t0:.9f} s, {t1:.9f} s) lie beyond the rig's "
                          f"ground_truth_tolerance {self.tolerance} s")
        return se3.interpolate(T0, T1, (t - t0) / (t1 - t0)), ""


def steps(reader: BagReader, skipped: list[str]) -> Iterator[tuple[Reading, list[Reading], gtsam.Pose3 | None]]:
    """A detection rig's stream in steps: (the step sensor's reading, the other sensors' readings gathered to
    it, the true pose at its stamp or None).

    A step is one reading of the rig's ``step_sensor`` (by default: of any camera or cloud, a reading of another
    one within ``step_window`` after it joining its step); every other reading a step uses (detections of other
    cameras, clouds, pad poses and images) joins the step reading nearest to it within ``step_window`` (per
    sensor the nearest one; the others are listed as skipped).  The truth is
    interpolated at the step's stamp (:class:`_Truth`), or refused under the ``missing_truth`` policy.  A step
    closes once the stream has passed every stamp that could still join it."""
    rig = reader.rig
    window = rig.step_window
    driving = {rig.step_sensor} if rig.step_sensor is not None else {s.name for s in (*rig.cameras, *rig.clouds)}
    name = rig.step_sensor or "camera or cloud"
    truth = _Truth(rig) if rig.ground_truth is not None else None
    wait = max(window, rig.ground_truth_tolerance if truth is not None else 0.0)
    drivers: deque[Reading] = deque()
    others: deque[Reading] = deque()
    unused: dict[str, int] = {}
    unmatched: dict[str, int] = {}

    def close(d: Reading, nxt: Reading | None):
        near: dict[tuple[str, str], Reading] = {}
        while others and others[0].stamp <= d.stamp + window:
            o = others[0]
            if nxt is not None and abs(o.stamp - nxt.stamp) < abs(o.stamp - d.stamp):
                break
            others.popleft()
            if abs(o.stamp - d.stamp) > window:
                if o.kind == "joints":  # a robot's joint states come far more often than the steps
                    unmatched[o.topic] = unmatched.get(o.topic, 0) + 1
                else:
                    skipped.append(f"topic {o.topic} at {o.stamp:.9f} s: no {name} reading within step_window "
                                   f"({window} s); the reading is skipped")
                continue
            key = (o.sensor, o.kind)
            if key in near:
                loser = o if abs(o.stamp - d.stamp) >= abs(near[key].stamp - d.stamp) else near[key]
                skipped.append(f"topic {loser.topic} at {loser.stamp:.9f} s: a second reading within step_window "
                               f"of the step at {d.stamp:.9f} s; the nearer one is used")
                if loser is o:
                    continue
            near[key] = o
        true = None
        if truth is not None:
            true, why = truth.at(d.stamp)
            if true is None:
                reader._defect(rig.policy.missing_truth, f"step at {d.stamp:.9f} s: no true pose on "
                                                         f"{rig.ground_truth}: {why}")
        return d, list(near.values()), true

    robot_joints = rig.robot.joints if rig.robot is not None and rig.robot.urdf is not None else None
    for r in reader:
        if r.kind == "ground_truth" and truth is not None:
            truth.add(r)
        elif r.kind == "joints" and r.sensor == robot_joints:
            others.append(r)
        elif r.kind in DRIVING and r.sensor in driving:
            if (rig.step_sensor is None and drivers and r.sensor != drivers[-1].sensor
                    and r.stamp - drivers[-1].stamp <= window):
                others.append(r)  # another pose sensor within the window: it joins the step
            else:
                drivers.append(r)
        elif r.kind in MEMBERS:
            others.append(r)
        else:
            unused[r.topic] = unused.get(r.topic, 0) + 1
        while drivers and r.stamp > drivers[0].stamp + (wait if len(drivers) > 1 else max(wait, 2 * window)):
            d = drivers.popleft()
            yield close(d, drivers[0] if drivers else None)
    while drivers:
        d = drivers.popleft()
        yield close(d, drivers[0] if drivers else None)
    skipped.extend(f"topic {o.topic} at {o.stamp:.9f} s: no {name} reading within step_window ({window} s); the "
                   "reading is skipped" for o in others if o.kind != "joints")
    skipped.extend(f"topic {topic}: {n} joint state(s) near no step (step_window {window} s) are not used"
                   for topic, n in unmatched.items())
    skipped.extend(f"topic {topic}: {n} message(s) read and validated; a detection rig makes no factor of them"
                   for topic, n in unused.items())


def observations(reader: BagReader, skipped: list[str], predict: Callable[[], gtsam.Pose3 | None] = lambda: None
                 ) -> Iterator[tuple[Observation, gtsam.Pose3 | None]]:
    """The reader's stream in steps (:func:`steps`) as observations; ``predict()`` gives the estimate a step's
    cloud registration starts from when the step has no detection."""
    from manipgraph.frontends.icp import IcpRegistration

    model = reader.rig.object_model() if reader.rig.clouds else None
    icp = {c.name: IcpRegistration(model, max_correspondence_distance=c.max_correspondence_distance)
           for c in reader.rig.clouds}
    robot = urdf_robot(reader.rig)
    for driver, members, truth in steps(reader, skipped):
        obs = _step_of(reader.rig, driver, members, skipped, predict(), icp, robot)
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
            _, obs = self.online.update(obs)
            self.seen.append(obs)
            last[0], cov = self.online.last()
            yield obs.stamp, last[0], cov, truth, obs

    def rejected(self) -> list[str]:
        return [r.message for r in self.online.rejected]

    def estimate(self):
        return self.online.tracker.estimate()

    def report(self):
        return self.estimate().report()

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

    def rejected(self) -> list[str]:
        return []

    def estimate(self):
        return self.tracker.tracker.estimate()

    def report(self):
        return self.estimate().report()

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
                    result.truth_steps.append(t)
                elif rig.ground_truth is not None and rig.grasps is not None:
                    result.skipped.append(f"step at {stamp:.9f} s: no true pose on {rig.ground_truth}; its errors "
                                          "are left out")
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
        result.rejected = run.rejected()
        for line in result.rejected:
            recording.event(f"rejected: {line}", level="WARN")
        result.messages = reader.messages_read
        if not result.stamps:
            what = rig.grasps.events if rig.grasps is not None else [c.topic for c in rig.cameras]
            raise MeasurementError(f"bag {bag}: no step (a detection, or a scan event) on {what}")
        result.online_estimate = run.estimate()
        frame = rig.world_frame
        n = len(result.stamps)
        tum.write_trajectory(out / "online.tum", result.stamps, result.online, frame=frame)
        tum.write_covariances(out / "online_cov.npz", result.stamps, online_cov, frame=frame)
        report = {"interrupted": result.interrupted, "steps": n, "messages": result.messages,
                  "skipped": result.skipped, "rejected": result.rejected, "online": _report_dict(run.report())}
        report["online"]["rejected"] += result.rejected
        if not result.interrupted:
            smoothed, keys = run.smooth()
            result.smoothed_estimate = smoothed
            result.smoothed = [smoothed.pose(k) for k in keys[:n]]
            if recording.enabled:
                _record_smoothed(recording, model, result.stamps, smoothed, keys[:n],
                                 dict(zip(result.truth_steps, result.truth)))
            tum.write_trajectory(out / "smoothed.tum", result.stamps, result.smoothed, frame=frame)
            tum.write_covariances(out / "smoothed_cov.npz", result.stamps,
                                  [smoothed.covariance(k) for k in keys[:n]], frame=frame)
            report["smoothed"] = _report_dict(smoothed.report())
        if result.truth:
            at = result.truth_steps
            tum.write_trajectory(out / "ground_truth.tum", [result.stamps[i] for i in at], result.truth, frame=frame)
            result.errors = {name: _errors(result.truth, [poses[i] for i in at])
                             for name, poses in (("online", result.online), ("smoothed", result.smoothed)) if poses}
            report["errors_over_steps"] = len(at)
            _write_json(out / "errors.json", result.errors)
        _write_json(out / "report.json", report)
    finally:
        recording.close()
    if result.interrupted:
        raise KeyboardInterrupt
    return result


def urdf_robot(rig: Rig):
    """The URDF robot a rig names (:class:`manipgraph.robots.model.RobotModel`), or None."""
    if rig.robot is None or rig.robot.urdf is None:
        return None
    path = rig.path(rig.robot.urdf)
    if not path.is_file():
        raise ConfigError(f"robot.urdf: no file {path}")
    return _urdf(str(path), rig.robot.tool_link)


@lru_cache(maxsize=4)
def _urdf(path: str, tool_link: str):
    from manipgraph.robots.model import RobotModel

    return RobotModel.from_urdf(path, tool_link=tool_link)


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
                     truth: dict[int, gtsam.Pose3]) -> None:
    """The batch solve of the whole sequence (object key ``keys[t]`` at step ``t``) on the recording's timeline,
    beside the online estimate."""
    for t, (stamp, key) in enumerate(zip(stamps, keys)):
        recording.step(t, stamp)
        W_T_O = smoothed.pose(key)
        recording.object_pose("smoothed/object", model, W_T_O, covariance=smoothed.covariance(key), color=SMOOTHED)
        if t in truth:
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
