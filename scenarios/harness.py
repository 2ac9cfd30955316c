"""The trial machinery every scenario shares: random streams, cached models, methods, summaries, figures.

A scenario keeps only its world (what is simulated), its methods (what is
estimated) and its summary and figures (what is reported); this module gives
every one of them the same shape:

* :class:`Trial` — one trial ``(config, seed)``, its independent random
  streams: ``trial.rng(PURPOSE, index…)`` is the same generator for every method,
  so methods compared on a trial see the same draws, and its 3-D recorder
  ``trial.record`` (:mod:`manipgraph.io.recording`; the null recorder unless the
  runner records the trial).
* :func:`raycaster` — an object model's ray caster, built once per process (a worker runs many
  trials; the models themselves are cached by :func:`manipgraph.objects.get`).
* :class:`Method` — the call shape of every method of every scenario: a
  zero-argument callable returning a JSON-safe record; :func:`run_methods` runs
  the configured ones in config order and adds the one timing key ``"ms"``.
* :func:`methods_present`, :func:`method_records`, :func:`values`,
  :func:`median_ms` — summary helpers over the trials' results, methods taken
  from the configuration's order, not from a hard-coded tuple.
* :func:`figure` — a matplotlib figure on an Agg canvas (no backend selected, no
  window), saved on exit.
"""

from __future__ import annotations

import time
import zlib
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from manipgraph.errors import ConfigError
from manipgraph.io.recording import NULL, NullRecording, Recording
from manipgraph.objects import ObjectModel
from manipgraph.sim.raycast import Raycaster

Record = dict[str, Any]
MS = "ms"


class Method(Protocol):
    """One method of a scenario, bound to a trial's data: called once, returns its JSON-safe record."""

    def __call__(self) -> Mapping[str, Any]: ...


class Trial:
    """One reproducible trial: the scenario's config, its seed and its named random streams."""

    def __init__(self, config: Any, seed: int, record: Recording | NullRecording | None = None):
        self.config = config
        self.seed = int(seed)
        # the trial's 3-D recorder; the null recorder (record.enabled False) when not recording
        self.record = NULL if record is None else record

    def rng(self, *stream: int | str) -> np.random.Generator:
        """The random stream named by ``stream`` (ints, or strings hashed to ints) in this trial.

        ``trial.rng(PURPOSE, k)`` is ``default_rng([seed, PURPOSE, k])``: independent of every other
        stream and of the order in which streams are drawn, and the same for every method."""
        ids = [zlib.crc32(s.encode()) if isinstance(s, str) else int(s) for s in stream]
        return np.random.default_rng([self.seed, *ids])


_RAYCASTERS: dict[int, tuple[ObjectModel, Raycaster]] = {}


def raycaster(obj: ObjectModel) -> Raycaster:
    """The ray caster of ``obj``, built once per process (the model is kept alive with it)."""
    hit = _RAYCASTERS.get(id(obj))
    if hit is None or hit[0] is not obj:
        hit = _RAYCASTERS[id(obj)] = (obj, Raycaster(obj))
    return hit[1]


def run_methods(names: Sequence[str], methods: Mapping[str, Method]) -> dict[str, Record]:
    """Run the configured ``names`` in order; each method's record with its wall time ``"ms"`` added."""
    unknown = [n for n in names if n not in methods]
    if unknown:
        raise ConfigError(f"methods {unknown} are not implemented by this scenario; known: {sorted(methods)}")
    out = {}
    for name in names:
        t0 = time.perf_counter()
        record = dict(methods[name]())
        record[MS] = round(1e3 * (time.perf_counter() - t0), 3)
        out[name] = record
    return out


def timeless(result: Record) -> Record:
    """A trial's result without the methods' wall times (``ms`` and every ``*_ms`` field of a method's
    record): what must be equal when a trial is re-run."""
    return {**result, "methods": {m: {k: v for k, v in rec.items() if k != MS and not k.endswith("_ms")}
                                  for m, rec in result["methods"].items()}}


def methods_present(results: Sequence[Record], order: Sequence[str]) -> list[str]:
    """The methods of ``order`` (a config's method list or a scenario's full list) that appear in ``results``."""
    return [m for m in order if any(m in r["methods"] for r in results)]


def method_records(results: Sequence[Record], method: str) -> list[Record]:
    """Every trial's record of ``method`` (trials that did not run it are skipped)."""
    return [r["methods"][method] for r in results if method in r["methods"]]


def values(results: Sequence[Record], method: str, key: str) -> np.ndarray:
    """``key`` of ``method`` over the trials, as a float array (one row per trial)."""
    return np.asarray([rec[key] for rec in method_records(results, method)], dtype=float)


def median_ms(results: Sequence[Record], method: str) -> float:
    """Median wall time of ``method`` per trial (ms)."""
    ms = values(results, method, MS)
    return float(np.median(ms)) if ms.size else float("nan")


@contextmanager
def figure(path: Path, rows: int = 1, cols: int = 1, *, figsize: tuple[float, float] = (6.5, 4.0),
           dpi: int = 110, **subplots) -> Iterator[tuple[Any, np.ndarray]]:
    """``with figure(path, 2, 3) as (fig, axes):`` — axes as an array of shape (rows, cols), saved to ``path``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.asarray(fig.subplots(rows, cols, squeeze=False, **subplots))
    yield fig, axes
    fig.savefig(path, dpi=dpi)

