"""What a 3-D recording (``manipgraph run --record``) costs a trial, against the same trial unrecorded.

Rows:

* a default rubiks trial (all four methods) and a default transparent trial (four methods from nine
  starts, the tbot scene) through the sweep's worker entry point
  (:func:`manipgraph.scenarios.runner.run_trial`) writing ``trial_<i>.rrd``, against the same trial
  without a recording: the process's CPU time (every thread, rerun's writer included), which a busy
  shared machine disturbs far less than wall time; runs interleaved (plain, recorded, plain, …), medians
  compared; rerun is imported by a warm-up run first.  ``ratio`` = plain / recorded: the recording adds
  ``1/ratio − 1`` to the trial.
* recording off: what the trial pays for the recording hooks when it does not record — one
  ``record.enabled`` test per grasp event and method (the null recorder) — against the trial's time.
* the one-time import of rerun-sdk in a fresh process (paid by the first recorded trial of a worker),
  against one plain trial.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

from benchmarks._timing import row
from manipgraph.scenarios.harness import Trial
from manipgraph.scenarios.rubiks.config import RubiksConfig
from manipgraph.scenarios.runner import run_trial
from manipgraph.scenarios.transparent.config import TransparentConfig

SEED = 1
REPEATS = 5


def cpu_times(scenario: str, data: dict, rrd: str, repeats: int) -> tuple[float, float]:
    """Median CPU seconds of the trial ``(scenario, data, SEED)`` unrecorded and recorded to ``rrd``,
    interleaved; the caller has run it once (imports, caches)."""
    plain, recorded = [], []
    for _ in range(repeats):
        t0 = time.process_time()
        run_trial(scenario, data, SEED)
        plain.append(time.process_time() - t0)
        t0 = time.process_time()
        run_trial(scenario, data, SEED, rrd)
        recorded.append(time.process_time() - t0)
    return float(np.median(plain)), float(np.median(recorded))


def run(quick: bool = False) -> list[dict]:
    config = RubiksConfig(min_turns=2, max_turns=3) if quick else RubiksConfig()
    data = config.model_dump(mode="json")
    glass = (TransparentConfig(methods=("icp", "graph"), noise={"rotations": [0.35]}) if quick
             else TransparentConfig()).model_dump(mode="json")
    repeats = 1 if quick else REPEATS
    with tempfile.TemporaryDirectory() as tmp:
        rrd = str(Path(tmp) / "trial_0.rrd")
        result = run_trial("rubiks", data, SEED, rrd)  # warm-up: imports, the cell's IK, numba, rerun
        t_plain, t_rec = cpu_times("rubiks", data, rrd, repeats)
        size = Path(rrd).stat().st_size
        run_trial("transparent", glass, SEED, rrd)
        g_plain, g_rec = cpu_times("transparent", glass, rrd, repeats)
        g_size = Path(rrd).stat().st_size
    events = sum(m["events"] for name, m in result["methods"].items() if name != "graph_batch")
    guard = min(timeit.repeat("trial.record.enabled", globals={"trial": Trial(config, SEED)}, number=10_000,
                              repeat=5)) / 10_000 * events
    imported = subprocess.run([sys.executable, "-c", "import time; t = time.perf_counter(); import rerun; "
                               "print(time.perf_counter() - t)"], capture_output=True, text=True, check=True)
    label = "short" if quick else "default"
    return [
        row(f"rubiks {label} trial recorded to .rrd, CPU time ({events} events, {size / 1e3:.0f} kB)", 1e3 * t_rec,
            "ms", "the same trial, not recorded", 1e3 * t_plain, lower_is_better=True),
        row(f"transparent {label} trial recorded to .rrd, CPU time ({g_size / 1e3:.0f} kB)", 1e3 * g_rec,
            "ms", "the same trial, not recorded", 1e3 * g_plain, lower_is_better=True),
        row(f"rubiks {label} trial, recording off: the hooks' cost ({events} null-recorder tests)", 1e3 * guard, "ms",
            "the trial", 1e3 * t_plain, lower_is_better=True),
        row("rerun-sdk import, once per worker process", 1e3 * float(imported.stdout.strip().splitlines()[-1]), "ms",
            "one plain trial", 1e3 * t_plain, lower_is_better=True),
    ]
