"""Streaming through recordings: messages per second through the bag reader and through ``track``, and the
reader's peak memory on a short against a ten-times-longer recording.

The recording is the ``can`` scenario's export (``scenarios/can/export.py``): per step the head camera's
detection, the GelSight pad's pose and its 60 × 80 64FC1 depth image, and the true pose (4 messages, ~39 kB).
To keep the benchmark within minutes on a small machine each step repeats one rendered trial at its own stamp
(ray casting a trial costs ~0.3 s and is the simulator's cost, not the reader's).

* reader: ``BagReader`` over ``SHORT`` and ``LONG`` steps — messages/s, the best of ``PASSES`` passes
  alternated with as many of the baseline (rosbags' own ``AnyReader`` deserialising every message of the same
  bag), and Python peak memory (tracemalloc) at both lengths; the
  ratio long/short must stay ≤ 1.5 (streaming: memory does not grow with the bag's length).
* track: ``track`` (the online tracker per step, then the batch smoother) over ``TRACK`` steps, messages/s
  against the reader alone on the same bag; its peak memory at ``TRACK / 2`` and ``TRACK`` steps is the estimator's own
  state, which grows with the graph (Python allocations only: GTSAM's C++ memory is not traced).
* long track: ``track`` over ``LONG`` steps of a detection recording (:mod:`manipgraph.sim.detections`: one
  camera's detections of a moving object and the truth, 2 messages a step) with the constant-pose motion model,
  so the online graph is one chain over the whole recording: messages/s against the reader alone on the same
  bag, and the time per step against the same recording cut to ``SHORT`` steps (how the estimator's cost
  grows with the graph), with the camera's extrinsic estimated (one variable every step is tied to) and known
  (a constant).
* flat track: ``track`` of the detection recording with the camera's extrinsic estimated at ``HUGE`` steps
  (outside ``--quick``) against ``SHORT``: the median time per step (between two ``progress`` calls: reading,
  grouping and the online update, the cost a user feels per step) over all steps and over the last ``SHORT``
  ones; and the online tracker's camera extrinsic at the end against the batch solution's, in the batch
  marginal σ of each of its six components (the row holds both camera errors against the truth).
"""

from __future__ import annotations

import shutil
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
from gtsam.symbol_shorthand import C

from benchmarks._timing import row
from manipgraph import se3
from manipgraph.io import rig as rig_file
from manipgraph.io.bag import BagReader, BagWriter
from manipgraph.scenarios.can import export, world
from manipgraph.scenarios.can.config import CanConfig
from manipgraph.sim import detections
from manipgraph.tracking.pipeline import track

ROOT = Path(__file__).resolve().parents[1]
SHORT, LONG, TRACK, HUGE = 500, 5000, 100, 50000
PASSES = 3
SEED = 7
MS = 1e3


def _recording(path: Path, steps: int) -> Path:
    config = CanConfig()
    setup, obs = export.simulate(config, SEED)
    with BagWriter(path) as bag:
        bag.transforms(export.WORLD_FRAME, {export.CAMERA_FRAME: world.W_T_C})
        for t in range(steps):
            export.write_trial(bag, config, setup, obs, t * export.DT)
    return path


def _read(path: Path, rig) -> tuple[int, float]:
    """(messages, seconds) of one pass of the reader."""
    t0 = time.perf_counter()
    reader = BagReader(path, rig)
    for _ in reader:
        pass
    return reader.messages_read, time.perf_counter() - t0


def _peak(fn) -> float:
    """Python peak memory (MB) while ``fn()`` runs (a separate pass: tracemalloc slows Python several-fold)."""
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    return peak


def _rosbags(path: Path) -> tuple[int, float]:
    from rosbags.highlevel import AnyReader

    t0 = time.perf_counter()
    n = 0
    with AnyReader([path]) as reader:
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            n += 1
    return n, time.perf_counter() - t0


def run(quick: bool = False) -> list[dict]:
    short, long, n_track, huge = (5, 50, 4, 50) if quick else (SHORT, LONG, TRACK, HUGE)
    rig = rig_file.load(ROOT / "examples" / "rigs" / "can.yaml")
    tmp = Path(tempfile.mkdtemp(prefix="bench_io_"))
    try:
        rows = []
        bags = {n: _recording(tmp / f"can{n}", n) for n in (short, long, n_track // 2, n_track)}
        _read(bags[short], rig)  # warm-up: imports, typestore
        peaks = {}
        for n in (short, long):
            rates = {"reader": [], "rosbags": []}
            for _ in range(PASSES):  # alternated, best of each: the two see the same load on a shared machine
                passes = (("reader", lambda n=n: _read(bags[n], rig)), ("rosbags", lambda n=n: _rosbags(bags[n])))
                for name, fn in passes:
                    messages, seconds = fn()
                    rates[name].append(messages / seconds)
            rows.append(row(f"io: BagReader over {n} steps ({messages} messages, best of {PASSES})",
                            max(rates["reader"]), "msg/s", "rosbags AnyReader + deserialize, same bag",
                            max(rates["rosbags"]), lower_is_better=False))
            peaks[n] = _peak(lambda n=n: _read(bags[n], rig))
        rows.append(row(f"io: BagReader peak memory at {long} steps", peaks[long], "MB",
                        f"same at {short} steps (streaming: ratio ≥ 1/1.5)", peaks[short], lower_is_better=True))
        t0 = time.perf_counter()
        result = track(bags[n_track], rig, tmp / "out")
        seconds = time.perf_counter() - t0
        read_messages, read_seconds = _read(bags[n_track], rig)
        rows.append(row(f"io: track over {n_track} steps (online + batch)", result.messages / seconds, "msg/s",
                        "BagReader alone, same bag", read_messages / read_seconds, lower_is_better=False))
        track_peaks = {n: _peak(lambda n=n: track(bags[n], rig, tmp / f"out{n}")) for n in (n_track // 2, n_track)}
        rows.append(row(f"io: track peak memory (Python) at {n_track} steps", track_peaks[n_track], "MB",
                        f"same at {n_track // 2} steps (estimator state grows with the graph)",
                        track_peaks[n_track // 2], lower_is_better=True))
        rows += _long_track(tmp, short, long)
        rows += flat_track(tmp, short, huge)
        return rows
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _long_track(tmp: Path, short: int, long: int) -> list[dict]:
    """The long-track rows (module docstring), with the camera extrinsic estimated (one variable over the
    recording) and known (a constant)."""
    per_step, rates = {}, {}
    for extrinsic in ("estimated", "known"):
        data = detections.rig_data(motion={"model": "constant_pose"})
        rig = rig_file.parse({**data, "cameras": [{**data["cameras"][0], "extrinsic": extrinsic}]})
        for n in (short, long):
            bag = tmp / f"detections{n}"
            if not bag.exists():
                detections.write(bag, n)
            t0 = time.perf_counter()
            result = track(bag, rig, tmp / f"detections{n}_{extrinsic}")
            seconds = time.perf_counter() - t0
            per_step[extrinsic, n] = 1e3 * seconds / len(result.stamps)
            read_messages, read_seconds = _read(bag, rig)
            rates[extrinsic, n] = (result.messages / seconds, read_messages / read_seconds)
    rows = []
    for extrinsic in ("estimated", "known"):
        rows += [row(f"io: track over {long} steps (detections, constant-pose chain, extrinsic {extrinsic}; online + "
                     "batch)", rates[extrinsic, long][0], "msg/s", "BagReader alone, same bag",
                     rates[extrinsic, long][1], lower_is_better=False),
                 row(f"io: track time per step at {long} steps (extrinsic {extrinsic})", per_step[extrinsic, long],
                     "ms", f"same at {short} steps (the graph grows with the recording)", per_step[extrinsic, short],
                     lower_is_better=True)]
    return rows


def _timed_track(bag: Path, rig, out: Path):
    """``track`` with the wall time of each step (seconds between consecutive ``progress`` calls)."""
    marks: list[float] = []
    result = track(bag, rig, out, progress=lambda done, total: marks.append(time.perf_counter()))
    return result, np.diff(marks)


def flat_track(tmp: Path, short: int, huge: int) -> list[dict]:
    """The flat-track rows (module docstring)."""
    rig = rig_file.parse(detections.rig_data(motion={"model": "constant_pose"}))
    per_step, results = {}, {}
    for n in (short, huge):
        bag = tmp / f"detections{n}"
        if not bag.exists():
            detections.write(bag, n)
        results[n], per_step[n] = _timed_track(bag, rig, tmp / f"flat{n}")
    base = MS * float(np.median(per_step[short]))
    rows = [row(f"io: track per-step median over {huge} detection steps (extrinsic estimated)",
                MS * float(np.median(per_step[huge])), "ms", f"same over {short} steps", base, lower_is_better=True),
            row(f"io: track per-step median over the last {short} of {huge} detection steps (extrinsic estimated)",
                MS * float(np.median(per_step[huge][-short:])), "ms", f"same over {short} steps", base,
                lower_is_better=True)]
    result = results[huge]
    online, batch = result.online_estimate.pose(C(0)), result.smoothed_estimate.pose(C(0))
    sigma = np.sqrt(np.diag(result.smoothed_estimate.covariance(C(0))))
    gap = float(np.max(np.abs(se3.local(batch, online)) / sigma))
    rows.append(row(f"io: track camera extrinsic after {huge} detection steps, online against batch", gap, "σ",
                    "bound: the batch solution's marginal σ", 1.0, lower_is_better=True)
                | {"online_error": np.abs(se3.local(detections.W_T_C, online)).tolist(),
                   "batch_error": np.abs(se3.local(detections.W_T_C, batch)).tolist(), "batch_sigma": sigma.tolist()})
    return rows
