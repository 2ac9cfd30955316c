"""A recording through the tracking graph: iSAM2 message by message, then the batch smoother; files out.

:func:`track` reads a bag with :class:`~manipgraph.io.bag.BagReader` (streaming,
merged by stamp), gathers the readings of one header stamp into one step
(:func:`observations`), updates the iSAM2 tracker after each step (the online
estimate, as the robot would have had it) and, once the recording ends, solves
the whole sequence in batch (offline).  It writes into ``out``:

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
from manipgraph.records import TactilePatch
from manipgraph.tracking.graph import Observation, OnlineTracker, Touch, smooth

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


def _step_of(rig: Rig, readings: list[Reading], skipped: list[str]) -> tuple[Observation | None, gtsam.Pose3 | None]:
    """One step's readings → an :class:`Observation` (``None`` when it has no detection) and the true pose."""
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
    if not cams:
        skipped.append(f"step at {stamp:.9f} s: no detection from any camera; the step is skipped")
        return None, None
    if len(cams) > 1:
        raise MeasurementError(f"step at {stamp:.9f} s: detections from {len(cams)} cameras; one per step is tracked")
    index, det = cams[0]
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
    obs = Observation(stamp, det.W_T_F, det.record, tuple(touches), camera=index,
                      camera_sigma=rig.cameras[index].extrinsic_sigma)
    return obs, None if truth is None else truth.record.pose


def observations(reader: BagReader, skipped: list[str]) -> Iterator[tuple[Observation, gtsam.Pose3 | None]]:
    """Group the reader's stream into steps (``rig.step_window``) and yield them as observations."""
    pending: list[Reading] = []
    for reading in reader:
        if pending and reading.stamp < pending[0].stamp:
            raise MeasurementError(f"topic {reading.topic}: stamp {reading.stamp:.9f} s arrives after the step "
                                   f"at {pending[0].stamp:.9f} s; log each message at its header stamp")
        if pending and reading.stamp > pending[0].stamp + reader.rig.step_window:
            obs, truth = _step_of(reader.rig, pending, skipped)
            if obs is not None:
                yield obs, truth
            pending = []
        pending.append(reading)
    if pending:
        obs, truth = _step_of(reader.rig, pending, skipped)
        if obs is not None:
            yield obs, truth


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
    online = OnlineTracker(model, method=rig.solver.method, max_iterations=rig.solver.max_iterations,
                           initial_fit=rig.object.initial_fit)
    seen: list[Observation] = []
    online_cov: list[np.ndarray] = []
    recording = Recording(out / "track.rrd", name=Path(bag).name, plots=PLOTS) if record else NULL
    try:
        try:
            for obs, truth in observations(reader, result.skipped):
                estimate = online.update(obs)
                t = len(seen)
                seen.append(obs)
                result.stamps.append(obs.stamp)
                result.online.append(estimate.pose(X(t)))
                online_cov.append(estimate.covariance(X(t)))
                if truth is not None:
                    result.truth.append(truth)
                if recording.enabled:
                    _record_step(recording, model, t, obs, result.online[-1], online_cov[-1], truth)
                    recording.report("online", estimate.report())
                if progress is not None:
                    progress(reader.messages_read, reader.total)
        except KeyboardInterrupt:
            result.interrupted = True
        for line in reader.skipped + result.skipped:
            recording.event(f"skipped: {line}", level="WARN")
        result.skipped = reader.skipped + result.skipped
        result.messages = reader.messages_read
        if not seen:
            raise MeasurementError(f"bag {bag}: no step with a detection on {[c.topic for c in rig.cameras]}")
        frame = rig.world_frame
        tum.write_trajectory(out / "online.tum", result.stamps, result.online, frame=frame)
        tum.write_covariances(out / "online_cov.npz", result.stamps, online_cov, frame=frame)
        report = {"interrupted": result.interrupted, "steps": len(seen), "messages": result.messages,
                  "skipped": result.skipped, "online": _report_dict(online.tracker.estimate().report())}
        if not result.interrupted:
            smoothed = smooth(model, seen, method=rig.solver.method, max_iterations=rig.solver.max_iterations,
                              initial_fit=rig.object.initial_fit)
            result.smoothed = [smoothed.pose(X(t)) for t in range(len(seen))]
            if recording.enabled:
                _record_smoothed(recording, model, seen, smoothed, result.truth)
            tum.write_trajectory(out / "smoothed.tum", result.stamps, result.smoothed, frame=frame)
            tum.write_covariances(out / "smoothed_cov.npz", result.stamps,
                                  [smoothed.covariance(X(t)) for t in range(len(seen))], frame=frame)
            report["smoothed"] = _report_dict(smoothed.report())
        if len(result.truth) == len(seen):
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


def _record_step(recording: Recording, model, t: int, obs: Observation, W_T_O: gtsam.Pose3, cov: np.ndarray,
                 truth: gtsam.Pose3 | None) -> None:
    """Step ``t`` of the 3-D recording: the online estimate, the truth, the sensors and their errors."""
    recording.step(t, obs.stamp)
    recording.object_pose("online/object", model, W_T_O, covariance=cov)
    recording.frame(f"camera_{obs.camera}", obs.W_T_C, axis_length=0.05)
    for i, touch in enumerate(obs.touches):
        recording.frame(f"pad_{i}", touch.W_T_S, axis_length=0.02)
        W_T_P = touch.W_T_S.compose(touch.mount)
        recording.points(f"pad_{i}_patch", se3.transform_points(W_T_P, touch.patch.p_S), radius=0.0005)
    if truth is not None:
        recording.object_pose("truth/object", model, truth, color=GREY)
        recording.scalar("error/position", position_error(truth, W_T_O))
        recording.scalar("error/rotation", rotation_error(truth, W_T_O))


def _record_smoothed(recording: Recording, model, seen: list[Observation], smoothed, truth: list[gtsam.Pose3]) -> None:
    """The batch solve of the whole sequence on the recording's timeline, beside the online estimate."""
    for t, obs in enumerate(seen):
        recording.step(t, obs.stamp)
        W_T_O = smoothed.pose(X(t))
        recording.object_pose("smoothed/object", model, W_T_O, covariance=smoothed.covariance(X(t)), color=SMOOTHED)
        if len(truth) == len(seen):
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
