"""Time-scrubbable 3-D recordings of a trial or a tracked sequence, written with rerun and viewed in a browser.

A :class:`Recording` writes one ``.rrd`` file (the rerun SDK's log format,
https://rerun.io) while a trial runs: object meshes at the true and the
estimated pose with the estimate's 3σ position ellipsoid, gripper and sensor
frames, camera frusta with their depth image or mask, point sets (contacts,
tactile patches, clouds), proximity beams coloured by what the estimator made
of them, scalar time series (errors, NEES, χ² per factor family) and text
events (regrasp, rejection, iSAM2 rebuild and relinearisation).  Everything is logged on the ``step`` timeline (one tick
per manipulation step), and on a ``stamp`` timeline (seconds) where the
caller gives stamps, so the viewer's time slider scrubs through the sequence.

:class:`NullRecording` has the same methods and does nothing: code logs
unconditionally and a run without ``--record`` pays one no-op call per
logged item; where computing what is logged costs something itself (a
marginal covariance, forward kinematics), the caller checks ``enabled`` first.

:func:`serve` hosts rerun's own web viewer (bundled in the ``rerun-sdk``
wheel) for a recording on localhost, after :func:`verify` has checked the file; the page it serves
makes no request beyond this machine.

Entity layout (what a reader of the file finds):

* ``world/<name>`` — a pose (``Transform3D``) for objects, frames and cameras;
  ``world/<name>/mesh`` (static ``Mesh3D``), ``world/<name>/sigma3``
  (``Ellipsoids3D`` in the object frame; a true pose's ``mesh`` may be its creases, ``LineStrips3D``),
  ``world/<name>/image`` (``Pinhole``, ``DepthImage`` / ``SegmentationImage``); ``world/<name>`` for
  points and beams; ``world/<robot>/<link>`` — a robot's link mesh (static) at its pose;
* ``plots/<name>`` — ``Scalars``; ``events`` — ``TextLog``;
* from an estimator's report (:meth:`Recording.report`): ``plots/chi2/<estimator>/<family>``,
  ``plots/dof/<estimator>/<family>`` and ``plots/chi2_per_dof/<family>/<estimator>`` (what the views plot).

The layout (the blueprint) is written at :meth:`Recording.close`, from what was logged: the 3-D views the
caller declared (:meth:`Recording.view`) as tabs, a tab per camera image, the plot groups as tabs
(:func:`plot_views`) over the event log.

A name must not lie under a posed name (it would inherit that pose); names are
``/``-separated, e.g. ``graph_online/cube``.

``rerun`` is imported only when a :class:`Recording` is created or a viewer
served, so ``import manipgraph`` stays light.
"""

from __future__ import annotations

import ctypes
import importlib.util
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Sequence
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import IO

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from manipgraph import se3
from manipgraph.errors import ConfigError, ManipgraphError, MeasurementError
from manipgraph.objects.model import ObjectModel, as_points
from manipgraph.records import ProximityBeams

APPLICATION_ID = "manipgraph"
GREY = (160, 160, 160, 255)  # the true pose
BLUE = (40, 110, 230, 255)  # an estimate, unless the caller colours it
#: proximity beam kinds and their colours: a return used by the estimator, a no-return beam used as free space,
#: a no-return beam left out, a return left out (gated / rejected)
BEAM_COLORS = {"hit": (40, 200, 80, 255), "free": (60, 140, 255, 255), "none": (230, 60, 60, 255),
               "rejected": (250, 170, 0, 255)}
ROBOT = (200, 200, 210, 255)  # robots and grippers
SIGMA = 3.0  # the position ellipsoid's radius in standard deviations
#: plots/chi2_per_dof/<family>/<estimator>: a family's χ² over its dof (about 1 where it agrees with the rest)
CHI2_PER_DOF = "chi2_per_dof"
MAX_SERIES = 6  # series on one plot axis before a group is split into tabs
#: counters among an estimator report's ``solver`` facts that become an event when they grow: key → (text, level);
#: ``{new}`` is the growth since the last report of that estimator, ``{total}`` the count so far
SOLVER_EVENTS = {"rebuilds": ("iSAM2 rebuilt from the kept factors after a failed update ({total} so far)", "WARN"),
                 "relinearized_variables": ("iSAM2 relinearised {new} variable(s)", "INFO"),
                 "relinearized_factors": ("the tracker relinearised {new} Python factor(s)", "INFO")}
_ELLIPSOID_COLOR = (250, 200, 40, 255)


def _rerun():
    import rerun

    return rerun


def _name(name: str) -> str:
    if not isinstance(name, str) or not name.strip("/") or name != name.strip("/ "):
        raise ConfigError(f"recording entity name {name!r}: give a non-empty '/'-separated name such as "
                          "'graph_online/cube' (no leading or trailing '/' or blanks)")
    return name


def _matrix(value: ArrayLike, name: str, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise MeasurementError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise MeasurementError(f"{name}: contains NaN or inf")
    return arr


def _image(value: ArrayLike, name: str, shape: tuple[int, int]) -> np.ndarray:
    arr = np.asarray(value)
    if arr.shape != tuple(shape):
        raise MeasurementError(f"{name}: expected an image of shape {tuple(shape)} (rows, columns), got {arr.shape}")
    return arr


def _rgba(color: Sequence[int], n: int) -> np.ndarray:
    return np.tile(np.asarray(color, dtype=np.uint8), (n, 1))


def position_ellipsoid(cov_body: ArrayLike, sigma: float = SIGMA) -> tuple[np.ndarray, np.ndarray]:
    """Half-axes and orientation (quaternion x, y, z, w) in the body frame of the ``sigma``-σ ellipsoid of a pose's
    position, from its 6×6 body-frame covariance ([ω; v], right perturbation: the v block is in body axes)."""
    cov = _matrix(cov_body, "covariance", (6, 6))[se3.TRANS, se3.TRANS]
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    if w[0] <= 0.0:
        raise MeasurementError(f"covariance: position block not positive definite (eigenvalues {w.tolist()})")
    if np.linalg.det(V) < 0.0:
        V[:, 0] = -V[:, 0]
    q = gtsam.Rot3(V).toQuaternion()
    return sigma * np.sqrt(w), np.array([q.x(), q.y(), q.z(), q.w()])


class _Rows:
    """Rows of one archetype at one entity, buffered until the recording sends them as columns."""

    def __init__(self, archetype):
        self.archetype = archetype
        self.steps: list[int] = []
        self.stamps: list[float | None] = []
        self.counts: list[int] = []  # instances per row
        self.fields: dict[str, list] = {}

    def clear(self) -> None:
        self.steps, self.stamps, self.counts = [], [], []
        self.fields = {k: [] for k in self.fields}


class Recording:
    """A rerun recording written to ``path`` (see the module docstring for the layout).

    Time-varying data is buffered per entity and sent to the file as columns (``send_columns``) when
    :data:`FLUSH_ROWS` rows have gathered and at :meth:`close`: one archetype per row through
    ``RecordingStream.log`` costs about a millisecond of Python, which would add a sizeable fraction to a
    trial; the columnar path costs a few microseconds per row.  Meshes, frame axes and camera
    intrinsics are logged once, as static data; images are logged as they come.

    ``plots`` names the groups of scalars shown in their own time-series tab (``scalar("error/x", …)`` is in
    group ``error``; :func:`plot_views` splits a large one); without it every scalar shares one view.  χ² per
    dof from :meth:`report` always gets its own tab.  Use as a context manager, or call
    :meth:`close`: the file is complete only after it.
    """

    FLUSH_ROWS = 20_000
    enabled = True  # callers skip computing what only a recording shows when this is False (NullRecording)

    def __init__(self, path: str | Path, *, name: str = "trial", plots: Sequence[str] = ()):
        rr = _rerun()
        self._rr = rr
        self.path = Path(path)
        if self.path.suffix.lower() != ".rrd":
            raise ConfigError(f"recording path {self.path}: must end in .rrd (rerun's file format)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._rec = rr.RecordingStream(APPLICATION_ID)
        self._rec.set_log_time_enabled(False)
        self._rec.set_log_tick_enabled(False)
        self._plots = [_name(p) for p in plots]
        self._rec.save(self.path)  # the layout follows at close(), made from what was logged
        self._rec.send_recording_name(name)
        self._rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._static: set[str] = set()
        self._views: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {}  # title → (shown, hidden) names
        self._extent: dict[str, tuple[np.ndarray, float]] = {}  # object path → (first position, mesh radius)
        self._frame_extent: dict[str, tuple[np.ndarray, float]] = {}  # frame path → (first position, axis length)
        self._cameras: list[str] = []
        self._links: dict[str, list[str]] = {}  # robot path → its links with a mesh
        self._series_colors: dict[str, tuple[int, ...]] = {}
        self._active: str | None = None  # the view shown first
        self._focus: dict[str, tuple[str, ...]] = {}  # view title → the names its camera frames
        self._rows: dict[tuple[str, str], _Rows] = {}
        self._buffered = 0
        self._step, self._stamp = 0, None
        self._counts: dict[tuple[str, str], int] = {}  # (estimator, counter) → value at its last report
        self._open = True

    # ---------------------------------------------------------------- time
    def step(self, index: int, t: float | None = None) -> None:
        """Everything logged from now on belongs to step ``index`` (and to stamp ``t`` seconds, if given)."""
        self._step, self._stamp = int(index), None if t is None else float(t)
        self._rec.set_time("step", sequence=self._step)
        if t is not None:
            self._rec.set_time("stamp", duration=self._stamp)

    # ---------------------------------------------------------------- geometry
    def object_pose(self, name: str, model: ObjectModel, W_T_O: gtsam.Pose3, covariance: ArrayLike | None = None,
                    color: Sequence[int] = BLUE, outline: bool = False) -> None:
        """``model``'s mesh at ``W_T_O``; with ``covariance`` (6×6 body frame) its 3σ position ellipsoid.
        ``outline`` draws the mesh's edges (its creases) instead of its faces: a true pose drawn so shows
        through the solid estimate that overlaps it."""
        path = f"world/{_name(name)}"
        if path not in self._static:
            mesh = model.mesh
            if outline:
                self._rec.log(f"{path}/mesh", self._rr.LineStrips3D(
                    np.asarray(mesh.vertices, dtype=np.float32)[creases(mesh)], colors=color, radii=0.0004),
                    static=True)
            else:
                self._rec.log(f"{path}/mesh", self._rr.Mesh3D(
                    vertex_positions=np.asarray(mesh.vertices, dtype=np.float32),
                    triangle_indices=np.asarray(mesh.faces, dtype=np.uint32),
                    vertex_normals=np.asarray(mesh.vertex_normals, dtype=np.float32), albedo_factor=color),
                    static=True)
            self._static.add(path)
            self._extent[path] = (W_T_O.translation(), float(np.max(np.linalg.norm(mesh.vertices, axis=1))))
        self._pose(path, W_T_O)
        if covariance is not None:
            half, quat = position_ellipsoid(covariance)
            self._buffer(f"{path}/sigma3", self._rr.Ellipsoids3D, 1, half_sizes=half[None], quaternions=quat[None],
                         colors=_rgba(_ELLIPSOID_COLOR, 1), line_radii=np.full(1, 0.0003))

    def robot(self, name: str, model, q: ArrayLike, W_T_B: gtsam.Pose3, color: Sequence[int] = ROBOT) -> None:
        """A robot or gripper drawn from its URDF: every link with visual geometry as its mesh, at joint values
        ``q`` with the model's root link at ``W_T_B`` (``model``: a :class:`manipgraph.robots.model.RobotModel`,
        or anything with its ``links``, ``visual_mesh`` and ``fk_links``)."""
        root = f"world/{_name(name)}"
        if root not in self._static:
            self._links[root] = []
            for link in model.links:
                try:
                    mesh = model.visual_mesh(link)
                except ManipgraphError:  # a link without <visual> geometry
                    continue
                self._rec.log(f"{root}/{link}", self._rr.Mesh3D(
                    vertex_positions=np.asarray(mesh.vertices, dtype=np.float32),
                    triangle_indices=np.asarray(mesh.faces, dtype=np.uint32),
                    vertex_normals=np.asarray(mesh.vertex_normals, dtype=np.float32), albedo_factor=color),
                    static=True)
                self._links[root].append(link)
            self._static.add(root)
        links = self._links[root]
        if not links:
            return
        B_T_L = model.fk_links(q, links)
        W = W_T_B.matrix()
        for link in links:
            M = W @ np.asarray(B_T_L[link]).reshape(4, 4)
            self._buffer(f"{root}/{link}", self._rr.Transform3D, 1, translation=M[None, :3, 3], mat3x3=M[None, :3, :3])

    def clear(self, name: str) -> None:
        """From this step on, ``world/<name>`` and everything under it is gone (a method whose run ended)."""
        self._rec.log(f"world/{_name(name)}", self._rr.Clear(recursive=True))

    def frame(self, name: str, W_T_F: gtsam.Pose3, axis_length: float = 0.03) -> None:
        """A coordinate frame (gripper, sensor) drawn as its axes, ``axis_length`` metres long."""
        path = f"world/{_name(name)}"
        if path not in self._static:
            self._rec.log(path, self._rr.TransformAxes3D(float(axis_length)), static=True)
            self._static.add(path)
            self._frame_extent[path] = (W_T_F.translation(), float(axis_length))
        self._pose(path, W_T_F)

    def camera(self, name: str, W_T_C: gtsam.Pose3, K: ArrayLike, shape: tuple[int, int],
               depth: ArrayLike | None = None, mask: ArrayLike | None = None) -> None:
        """A pinhole camera (OpenCV axes: x right, y down, z forward) of intrinsics ``K`` and image ``shape``
        (rows, columns) at ``W_T_C``, with its depth image (metres) or its object mask."""
        path = f"world/{_name(name)}"
        rows, cols = (int(s) for s in shape)
        if path not in self._static:
            self._rec.log(f"{path}/image", self._rr.Pinhole(image_from_camera=_matrix(K, "K", (3, 3)),
                                                            resolution=[cols, rows], image_plane_distance=0.05),
                          static=True)
            self._static.add(path)
            self._cameras.append(path)
        self._pose(path, W_T_C)
        if depth is not None:
            self._rec.log(f"{path}/image", self._rr.DepthImage(
                np.asarray(_image(depth, "depth", (rows, cols)), dtype=np.float32), meter=1.0))
        if mask is not None:
            self._rec.log(f"{path}/image", self._rr.SegmentationImage(
                np.asarray(_image(mask, "mask", (rows, cols)), dtype=np.uint8)))

    def points(self, name: str, p_W: ArrayLike, colors: ArrayLike | None = None, radius: float = 0.001) -> None:
        """Points in the world frame (contacts, tactile patch points, a depth cloud); ``colors`` RGBA per point."""
        p = as_points(p_W, "p_W")
        rgba = _rgba(BLUE, len(p)) if colors is None else _matrix(colors, "colors", (len(p), 4)).astype(np.uint8)
        self._buffer(f"world/{_name(name)}", self._rr.Points3D, len(p), positions=p, colors=rgba,
                     radii=np.full(len(p), float(radius)))

    def beams(self, name: str, origins_W: ArrayLike, ends_W: ArrayLike, kinds: Sequence[str]) -> None:
        """Line segments from ``origins_W`` to ``ends_W``, coloured by kind (a key of :data:`BEAM_COLORS`)."""
        o, e = as_points(origins_W, "origins_W"), as_points(ends_W, "ends_W")
        if len(kinds) != len(o) or len(e) != len(o):
            raise MeasurementError(f"beams {name!r}: {len(o)} origins, {len(e)} ends and {len(kinds)} kinds; "
                                   "give one of each per beam")
        unknown = set(kinds) - set(BEAM_COLORS)
        if unknown:
            raise ConfigError(f"beams {name!r}: unknown kind(s) {sorted(unknown)}; known: {', '.join(BEAM_COLORS)}")
        self._buffer(f"world/{_name(name)}", self._rr.LineStrips3D, len(o), strips=np.stack([o, e], axis=1),
                     colors=np.array([BEAM_COLORS[k] for k in kinds], dtype=np.uint8).reshape(-1, 4),
                     radii=np.full(len(o), 0.0004))

    def proximity(self, name: str, W_T_S: gtsam.Pose3, beams: ProximityBeams,
                  used: ArrayLike | None = None) -> None:
        """A proximity / ToF reading from a sensor at ``W_T_S``: a returned beam ends at its range, one without a
        return at ``max_range``; ``used`` (per beam; default all) says which ones the estimator kept."""
        keep = np.ones(len(beams.range), dtype=bool) if used is None else np.asarray(used, dtype=bool)
        if keep.shape != beams.range.shape:
            raise MeasurementError(f"used: expected shape {beams.range.shape} (one flag per beam), got {keep.shape}")
        length = np.where(beams.returned, beams.range, beams.max_range)
        origins = se3.transform_points(W_T_S, beams.origin_S)
        ends = se3.transform_points(W_T_S, beams.origin_S + length[:, None] * beams.direction_S)
        kinds = np.where(beams.returned, np.where(keep, "hit", "rejected"), np.where(keep, "free", "none"))
        self.beams(name, origins, ends, kinds.tolist())

    # ---------------------------------------------------------------- layout
    def view(self, title: str, show: Sequence[str] | None = None, hide: Sequence[str] = (),
             active: bool = False, focus: Sequence[str] | None = None) -> None:
        """A 3-D view of its own, titled ``title`` (a ``/`` in it nests the view in tabs: ``"mug/line"``), showing
        the entities ``show`` (names as given to the other methods, each with everything under it; None: the
        whole world) less ``hide``; ``active``: the view the viewer opens on (default: the first one).  Its
        camera frames the first poses of the objects it shows, or of ``focus`` (objects and frames, by name).
        Without any view the recording shows the whole world in one."""
        shown = None if show is None else tuple(_name(n) for n in show)
        self._views[_name(title)] = (shown, tuple(_name(n) for n in hide))
        if focus is not None:
            self._focus[_name(title)] = tuple(_name(n) for n in focus)
        if active:
            self._active = title

    # ---------------------------------------------------------------- plots and events
    def scalar(self, name: str, value: float, color: Sequence[int] | None = None) -> None:
        """One sample of the time series ``plots/<name>``; ``color`` (RGBA, given once) draws the series in the
        colour of what it measures in the 3-D views."""
        path = f"plots/{_name(name)}"
        if color is not None:
            self._series_colors[path] = tuple(int(c) for c in color)
        self._buffer(path, self._rr.Scalars, 1, scalars=np.array([float(value)]))

    def event(self, text: str, level: str = "INFO") -> None:
        """A text entry in the event log (regrasp, rejection, rebuild, failure)."""
        self._buffer("events", self._rr.TextLog, 1, text=[str(text)], level=[str(level)])

    def report(self, name: str, report) -> None:
        """Estimator ``name``'s report at this step (a :class:`manipgraph.estimators.estimate.Report`, read through
        its ``residuals``, ``solver`` and ``rejected``): per factor family its whitened χ² and degrees of freedom
        (``chi2/<name>/<family>``, ``dof/<name>/<family>``: a family whose χ² stands far above its dof is the
        sensor that disagrees with the rest), an event for each :data:`SOLVER_EVENTS` counter that has grown since
        the last report of ``name`` (an iSAM2 rebuild, relinearisations) and one per factor rejected since."""
        name = _name(name)
        for family, r in sorted(report.residuals.items()):
            self.scalar(f"chi2/{name}/{family}", r.chi2)
            self.scalar(f"dof/{name}/{family}", r.dof)
            if r.dof > 0:
                self.scalar(f"{CHI2_PER_DOF}/{family}/{name}", r.chi2 / r.dof)
        for key, (text, level) in SOLVER_EVENTS.items():
            total = report.solver.get(key)
            if total is None:
                continue
            seen = self._counts.get((name, key), 0)
            if total > seen:
                self.event(f"{name}: " + text.format(new=total - seen, total=total), level)
            self._counts[(name, key)] = total
        seen = self._counts.get((name, "rejected"), 0)
        for rejection in report.rejected[seen:]:
            self.event(f"{name}: {rejection.message}", "WARN")
        self._counts[(name, "rejected")] = max(seen, len(report.rejected))

    # ---------------------------------------------------------------- file
    def flush(self) -> None:
        """Send every buffered row to the file."""
        rr = self._rr
        for (path, _), rows in self._rows.items():
            if not rows.steps:
                continue
            indexes = [rr.TimeColumn("step", sequence=rows.steps)]
            if all(s is not None for s in rows.stamps):
                indexes.append(rr.TimeColumn("stamp", duration=rows.stamps))
            fields = {k: np.concatenate(v) if isinstance(v[0], np.ndarray) else [x for batch in v for x in batch]
                      for k, v in rows.fields.items()}
            columns = rows.archetype.columns(**fields).partition(rows.counts)
            self._rec.send_columns(path, indexes=indexes, columns=columns)
            rows.clear()
        self._buffered = 0

    def close(self) -> None:
        """Send everything to the file, then the layout made from what was logged, and close it (idempotent)."""
        if self._open:
            series = list(dict.fromkeys(path for (path, kind) in self._rows if kind == "Scalars"))  # as logged
            for path in series:  # a series of one step is still seen: a marker at every sample
                color = self._series_colors.get(path)
                self._rec.log(path, self._rr.SeriesLines(widths=1.5, colors=color),
                              self._rr.SeriesPoints(marker_sizes=2.5, colors=color), static=True)
            self.flush()
            self._rec.send_blueprint(self._blueprint([p.removeprefix("plots/") for p in series]))
            self._rec.flush()
            self._rec.disconnect()
            self._open = False

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False

    def _blueprint(self, series: list[str]):
        """The layout: the 3-D views (as tabs, with a tab per camera image) beside the plots (a tab per plot group,
        :func:`plot_views`) over the event log; the time panel open."""
        rrb = self._rr.blueprint
        views = self._views or {"scene": (None, ())}
        tabs: dict = {}
        for title, (shown, hidden) in views.items():
            parts = title.split("/")
            node = tabs
            for part in parts[:-1]:
                node = node.setdefault(part, {})
            contents = (["+ world/**"] if shown is None else [f"+ world/{n}/**" for n in shown]) + \
                [f"- world/{n}/**" for n in hidden]
            focus = self._focus.get(title)
            node[parts[-1]] = rrb.Spatial3DView(origin="world", contents=contents, name=parts[-1],
                                                eye_controls=self._eye(shown, hidden) if focus is None
                                                else self._eye(focus, (), frames=True))
        for path in self._cameras:
            tabs[f"{path.removeprefix('world/')} image"] = rrb.Spatial2DView(
                origin=f"{path}/image", name=f"{path.removeprefix('world/')} image")
        plots = plot_views(rrb, series, self._plots)
        right = [rrb.Tabs(*plots, name="plots")] if plots else []
        return rrb.Blueprint(
            rrb.Horizontal(_tabs(rrb, tabs, "scene", self._active),
                           rrb.Vertical(*right, rrb.TextLogView(origin="events", name="events"),
                                        row_shares=[3, 1] if right else None),
                           column_shares=[3, 2]),
            rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
            rrb.TimePanel(state="expanded"))

    def _eye(self, shown: tuple[str, ...] | None, hidden: tuple[str, ...], frames: bool = False):
        """A camera looking at the objects (``frames``: and the frames) among ``shown`` less ``hidden`` (at their
        first poses), from the front-left and above, far enough for all of them to fit; None where there is
        none."""
        def inside(path: str) -> bool:
            name = path.removeprefix("world/")
            under = lambda n: name == n or name.startswith(f"{n}/")  # noqa: E731
            return (shown is None or any(under(n) for n in shown)) and not any(under(n) for n in hidden)

        extents = {**self._extent, **self._frame_extent} if frames else self._extent
        objects = [v for p, v in extents.items() if inside(p)]
        if not objects:
            return None
        centres = np.array([c for c, _ in objects])
        target = centres.mean(axis=0)
        reach = max(float(np.linalg.norm(c - target)) + r for c, r in objects)
        eye = target + 5.0 * max(reach, 0.02) * np.array([0.75, -0.5, 0.45]) / np.linalg.norm([0.75, -0.5, 0.45])
        return self._rr.blueprint.EyeControls3D(position=eye, look_target=target, eye_up=(0.0, 0.0, 1.0))

    def _pose(self, path: str, W_T_X: gtsam.Pose3) -> None:
        M = W_T_X.matrix()
        self._buffer(path, self._rr.Transform3D, 1, translation=M[None, :3, 3], mat3x3=M[None, :3, :3])

    def _buffer(self, path: str, archetype, count: int, **fields) -> None:
        """One row of ``archetype`` at ``path`` and the current step: ``count`` instances, each field's value an
        array (or list) of ``count`` entries; a field must be given on every row of its entity."""
        rows = self._rows.get((path, archetype.__name__))
        if rows is None:
            rows = self._rows[(path, archetype.__name__)] = _Rows(archetype)
        rows.steps.append(self._step)
        rows.stamps.append(self._stamp)
        rows.counts.append(int(count))
        for k, v in fields.items():
            rows.fields.setdefault(k, []).append(v)
        self._buffered += 1
        if self._buffered >= self.FLUSH_ROWS:
            self.flush()


class NullRecording:
    """The recording that is off: every method of :class:`Recording`, doing nothing."""

    path = None
    enabled = False

    def step(self, index: int, t: float | None = None) -> None:
        pass

    def object_pose(self, name: str, model: ObjectModel, W_T_O: gtsam.Pose3, covariance: ArrayLike | None = None,
                    color: Sequence[int] = BLUE, outline: bool = False) -> None:
        pass

    def robot(self, name: str, model, q: ArrayLike, W_T_B: gtsam.Pose3, color: Sequence[int] = ROBOT) -> None:
        pass

    def clear(self, name: str) -> None:
        pass

    def view(self, title: str, show: Sequence[str] | None = None, hide: Sequence[str] = (),
             active: bool = False, focus: Sequence[str] | None = None) -> None:
        pass

    def frame(self, name: str, W_T_F: gtsam.Pose3, axis_length: float = 0.03) -> None:
        pass

    def camera(self, name: str, W_T_C: gtsam.Pose3, K: ArrayLike, shape: tuple[int, int],
               depth: ArrayLike | None = None, mask: ArrayLike | None = None) -> None:
        pass

    def points(self, name: str, p_W: ArrayLike, colors: ArrayLike | None = None, radius: float = 0.001) -> None:
        pass

    def beams(self, name: str, origins_W: ArrayLike, ends_W: ArrayLike, kinds: Sequence[str]) -> None:
        pass

    def proximity(self, name: str, W_T_S: gtsam.Pose3, beams: ProximityBeams,
                  used: ArrayLike | None = None) -> None:
        pass

    def scalar(self, name: str, value: float, color: Sequence[int] | None = None) -> None:
        pass

    def event(self, text: str, level: str = "INFO") -> None:
        pass

    def report(self, name: str, report) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> NullRecording:
        return self

    def __exit__(self, *exc) -> bool:
        return False


NULL = NullRecording()


def creases(mesh, angle: float = np.radians(20.0)) -> np.ndarray:
    """Vertex index pairs (n, 2) of ``mesh``'s creases: edges whose two faces meet at more than ``angle``, and
    edges of one face only (an open mesh's border) — a cube's 12 edges, a cylinder's two rims."""
    sharp = mesh.face_adjacency_edges[mesh.face_adjacency_angles > angle]
    edges = np.sort(mesh.edges_sorted, axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    return np.concatenate([sharp, unique[counts == 1]]).reshape(-1, 2)


def plot_views(rrb, series: list[str], groups: Sequence[str]) -> list:
    """Time-series views of the scalar ``series`` (names under ``plots/``, in the order their tabs take): one per
    group of ``groups`` (the first name component; every series in one group when ``groups`` is empty) that
    holds any, χ² per dof as a view per factor family (a sensor at a time), and a group of more than
    :data:`MAX_SERIES` series, or of series the legend would give one name (it shows the last name component),
    split on its next name component into tabs, so each axis holds a few comparable series that the legend
    tells apart."""
    def split(prefix: str, names: list[str], title: str, force: bool = False):
        depth = prefix.count("/") + 1
        nexts = list(dict.fromkeys(n.split("/")[depth] for n in names if n.count("/") > depth))  # as logged
        leaves = [n.rsplit("/", 1)[-1] for n in names]  # what the legend calls each series
        if (len(names) <= MAX_SERIES and len(set(leaves)) == len(leaves) and not force) or not nexts:
            return rrb.TimeSeriesView(origin=f"plots/{prefix}", name=title,
                                      plot_legend=rrb.PlotLegend(corner="LeftTop"))
        return rrb.Tabs(*(split(f"{prefix}/{n}", [m for m in names if m.startswith(f"{prefix}/{n}/")], n)
                          for n in nexts), name=title)

    out = []
    wanted = [g for g in groups if g not in ("chi2", "dof")] if groups else ["."]
    for group in wanted:
        if group == ".":
            names = [n for n in series if n.split("/")[0] not in ("chi2", "dof", CHI2_PER_DOF)]
            if names:
                out.append(rrb.TimeSeriesView(origin="plots", contents=[f"+ plots/{n}" for n in names],
                                              name="plots", plot_legend=rrb.PlotLegend(corner="LeftTop")))
            continue
        names = [n for n in series if n.startswith(f"{group}/")]
        if names:
            out.append(split(group, names, group))
    names = [n for n in series if n.startswith(f"{CHI2_PER_DOF}/")]
    if names:
        out.append(split(CHI2_PER_DOF, names, "χ²/dof", force=True))
    return out


def _tabs(rrb, node: dict, name: str, active: str | None = None):
    """Nested tabs of a tree of views (one view alone is not put in tabs); ``active``: the title (``a/b``) of the
    view each level opens on."""
    first, _, rest = (active or "").partition("/")
    items = [_tabs(rrb, v, k, rest if k == first else None) if isinstance(v, dict) else v for k, v in node.items()]
    if len(items) == 1 and not isinstance(next(iter(node.values())), dict):
        return items[0]
    return rrb.Tabs(*items, name=name, active_tab=list(node).index(first) if first in node else None)


# -------------------------------------------------------------------------------------------------- viewing
#: what every recording file starts with (rerun's stream header)
RRD_MAGIC = b"RRF2"
#: run before the viewer's own script: the page's fetch, XHR and beacons reach only this machine
#: (the viewer would otherwise ask for telemetry, an examples manifest and the latest release on every load)
_LOCAL_ONLY = """<script>(() => {
  const local = (u) => {
    try {
      const h = new URL(u instanceof Request ? u.url : String(u), location.href).hostname;
      return h === location.hostname || h === "localhost" || h === "127.0.0.1" || h === "[::1]";
    } catch (e) { return false; }
  };
  const refuse = (u) => new TypeError("manipgraph view is offline: not fetching " + (u instanceof Request ? u.url : u));
  const fetch0 = window.fetch.bind(window);
  window.fetch = (input, init) => local(input) ? fetch0(input, init) : Promise.reject(refuse(input));
  const open0 = XMLHttpRequest.prototype.open;
  XMLHttpRequest.prototype.open = function (method, url, ...rest) {
    if (!local(url)) { throw refuse(url); }
    return open0.call(this, method, url, ...rest);
  };
  const beacon0 = navigator.sendBeacon && navigator.sendBeacon.bind(navigator);
  navigator.sendBeacon = (url, data) => local(url) && beacon0 ? beacon0(url, data) : false;
})();</script>"""
_REMOTE_LINK = re.compile(rb"<link\b[^>]*https?://[^>]*>", re.IGNORECASE)  # the web font's stylesheet and preconnects
_EMPTY_MANIFEST = "examples_manifest.json"  # served as [] (the welcome screen's examples)


@dataclass
class Viewer:
    """A running web viewer: the rerun child process and the page server in front of it; :meth:`close` stops
    both."""

    url: str
    process: subprocess.Popen
    log: IO[bytes]  # the viewer's own output
    page: ThreadingHTTPServer | None = None

    def wait(self) -> None:
        """Block until the viewer exits or the user presses Ctrl-C."""
        try:
            self.process.wait()
        except KeyboardInterrupt:
            pass

    def close(self) -> None:
        if self.page is not None:
            self.page.shutdown()
            self.page.server_close()
            self.page = None
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.log.close()

    def __enter__(self) -> Viewer:
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False


def viewer_binary() -> Path:
    """The rerun viewer executable shipped in the ``rerun-sdk`` wheel (it also serves the web viewer)."""
    spec = importlib.util.find_spec("rerun_cli")
    binary = Path(next(iter(spec.submodule_search_locations))) / "rerun" if spec else None
    if binary is None or not binary.is_file():
        raise ConfigError("the rerun viewer binary is missing: install rerun-sdk (pip install rerun-sdk)")
    return binary


def verify(path: str | Path) -> Path:
    """``path`` if it is a complete rerun recording, else a :class:`ConfigError` of one line saying what is wrong
    (no such file, a folder, not ``.rrd``, empty, not a recording, truncated or corrupt: rerun's own
    ``rrd verify``, which must also count the file as verified)."""
    path = Path(path)
    hint = "write one with `manipgraph run SCENARIO --record`"
    if not path.exists():
        raise ConfigError(f"{path}: no such file ({hint})")
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder; give a recording in it (DIR/trial_<i>.rrd)")
    if path.suffix.lower() != ".rrd":
        raise ConfigError(f"{path}: not an .rrd file (a rerun recording; {hint})")
    try:
        with open(path, "rb") as f:
            head = f.read(len(RRD_MAGIC))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read ({exc.strerror})") from None
    if not head:
        raise ConfigError(f"{path}: empty file (0 bytes), not a recording ({hint})")
    if head != RRD_MAGIC:
        raise ConfigError(f"{path}: not a rerun recording (it does not start with rerun's header; {hint})")
    done = subprocess.run([str(viewer_binary()), "rrd", "verify", str(path)], capture_output=True, text=True,
                          stdin=subprocess.DEVNULL, timeout=600)
    said = " ".join(f"{done.stdout} {done.stderr}".split())
    if done.returncode != 0 or "1 file verified without error" not in said:
        reason = said.replace(f'"{path}": ', "").replace(f"{path}: ", "")[:300] or f"exit status {done.returncode}"
        raise ConfigError(f"{path}: truncated or corrupt recording (rerun rrd verify: {reason}); record it again")
    return path


def serve(path: str | Path, *, host: str = "127.0.0.1", web_port: int | None = None, grpc_port: int | None = None,
          timeout: float = 60.0) -> Viewer:
    """Serve recording ``path`` (checked by :func:`verify` first) in rerun's bundled web viewer on ``host``;
    returns once the page answers.

    The viewer binary hosts the recording over gRPC (``grpc_port``) and the viewer's files over HTTP on a
    private port; a page server on ``web_port`` hands them to the browser, with the viewer's page changed so
    that nothing it runs reaches beyond this machine (no telemetry, no release check, no examples manifest,
    no web font).  Both ports default to free ones.  Open :attr:`Viewer.url` in a browser."""
    path = verify(path)
    files_port = _free_port(host)
    web_port, grpc_port = web_port or _free_port(host), grpc_port or _free_port(host)
    cmd = [str(viewer_binary()), "--serve-web", "--bind", host, "--port", str(grpc_port),
           "--web-viewer-port", str(files_port), "--hide-welcome-screen", str(path)]
    log = tempfile.TemporaryFile()  # not a pipe: a viewer that runs for hours must never block on a full one
    process = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                               env={**os.environ, "RUST_LOG": "warn"}, preexec_fn=_die_with_parent)
    source = urllib.parse.quote(f"rerun+http://{host}:{grpc_port}/proxy", safe="")
    manifest = urllib.parse.quote(f"http://{host}:{web_port}/{_EMPTY_MANIFEST}", safe="")
    viewer = Viewer(f"http://{host}:{web_port}/?url={source}&manifest_url={manifest}&hide_welcome_screen",
                    process, log)
    files = f"http://{host}:{files_port}"
    deadline = time.monotonic() + timeout
    while True:
        if process.poll() is not None:
            log.seek(0)
            output = " ".join(log.read().decode(errors="replace").split())[-500:]
            log.close()
            raise ConfigError(f"the rerun viewer exited ({process.returncode}) serving {path}: {output}")
        if _answers(f"{files}/") and _listening(host, grpc_port):
            break
        if time.monotonic() > deadline:
            viewer.close()
            raise ConfigError(f"the rerun viewer did not answer on {host}:{files_port} within {timeout:.0f} s")
        time.sleep(0.1)
    try:
        viewer.page = ThreadingHTTPServer((host, web_port), _page_handler(files))
    except OSError as exc:
        viewer.close()
        raise ConfigError(f"--port {web_port}: cannot serve the viewer there ({exc.strerror}); choose another "
                          "port or leave --port out") from None
    viewer.page.daemon_threads = True
    threading.Thread(target=viewer.page.serve_forever, name="manipgraph-viewer-page", daemon=True).start()
    return viewer


def offline_page(html: bytes) -> bytes:
    """The viewer's ``index.html`` with its links to other hosts (the web font) removed and :data:`_LOCAL_ONLY`
    run first."""
    html = _REMOTE_LINK.sub(b"", html)
    head = re.search(rb"<head[^>]*>", html, re.IGNORECASE)
    at = head.end() if head else 0
    return html[:at] + _LOCAL_ONLY.encode() + html[at:]


def _page_handler(files: str) -> type[BaseHTTPRequestHandler]:
    """Request handler of the page server: the viewer's files from ``files`` (read once, kept), the page made
    offline, an empty examples manifest."""
    cache: dict[str, tuple[str, bytes]] = {}
    lock = threading.Lock()

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 (the http.server API)
            name = urllib.parse.urlsplit(self.path).path.lstrip("/") or "index.html"
            if name == _EMPTY_MANIFEST:
                return self._send("application/json", b"[]")
            with lock:
                if name not in cache:
                    try:
                        with urllib.request.urlopen(f"{files}/{urllib.parse.quote(name)}", timeout=60) as r:
                            body, ctype = r.read(), r.headers.get("Content-Type", "application/octet-stream")
                    except urllib.error.HTTPError as exc:
                        return self.send_error(exc.code)
                    except (urllib.error.URLError, OSError):
                        return self.send_error(502, "the rerun viewer stopped")
                    cache[name] = (ctype, offline_page(body) if name == "index.html" else body)
                ctype, body = cache[name]
            self._send(ctype, body)

        def _send(self, ctype: str, body: bytes) -> None:
            self.send_response(200)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format: str, *args) -> None:  # noqa: A002 (the http.server API)
            pass

    return Handler


def _die_with_parent() -> None:
    """In the viewer's process, before it starts: end when the process that served it ends, however it ends
    (Linux ``prctl(PR_SET_PDEATHSIG, SIGTERM)``; elsewhere :meth:`Viewer.close` is the only way)."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _answers(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=1.0) as r:
            return r.status == 200
    except (urllib.error.URLError, OSError):
        return False


def _listening(host: str, port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(1.0)
        return s.connect_ex((host, port)) == 0
