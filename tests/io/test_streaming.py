"""The reader streams: its peak memory on a recording ten times longer stays within 1.5× (a reader that kept
the messages would grow ~10×)."""

import tracemalloc
from pathlib import Path

from manipgraph.io import rig as rig_file
from manipgraph.io.bag import BagReader, BagWriter
from manipgraph.scenarios.can import export, world
from manipgraph.scenarios.can.config import CanConfig

RIG = Path(__file__).resolve().parents[2] / "examples" / "rigs" / "can.yaml"


def _recording(path, steps):
    config = CanConfig()
    setup, obs = export.simulate(config, 5)
    with BagWriter(path) as bag:
        bag.transforms(export.WORLD_FRAME, {export.CAMERA_FRAME: world.W_T_C})
        for t in range(steps):
            export.write_trial(bag, config, setup, obs, t * export.DT)
    return path


def _peak(path):
    reader = BagReader(path, rig_file.load(RIG))
    tracemalloc.start()
    n = sum(1 for _ in reader)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return n, peak


def test_reader_memory_does_not_grow_with_the_recording(tmp_path):
    short, long = _recording(tmp_path / "short", 30), _recording(tmp_path / "long", 300)
    n_short, peak_short = _peak(short)
    n_long, peak_long = _peak(long)
    assert (n_short, n_long) == (30 * 4, 300 * 4)
    assert peak_long < 1.5 * peak_short
