"""The scenarios ``manipgraph run`` knows, looked up lazily by name.

A :class:`Scenario` is plain data and functions on plain data, so any worker
process (local pool or Dask) rebuilds a trial from ``(name, config, seed)``:

* ``run_trial(config, seed) -> dict`` — one reproducible trial, JSON-safe result;
* ``summarize(results) -> {method: {metric: value}}`` — the numbers of ``summary.json``;
* ``figures(results, out_dir) -> [Path]`` — PNG figures;
* ``columns`` — how the printed summary table shows the metrics.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from manipgraph.errors import ConfigError
from manipgraph.scenarios.config import ScenarioConfig

# name → "module:attribute" of its Scenario object (imported only when asked for).
_SCENARIOS = {
    "rubiks": "manipgraph.scenarios.rubiks.scenario:SCENARIO",
    "can": "manipgraph.scenarios.can.scenario:SCENARIO",
    "calibration": "manipgraph.scenarios.calibration.scenario:SCENARIO",
    "inhand": "manipgraph.scenarios.inhand.scenario:SCENARIO",
    "pretouch": "manipgraph.scenarios.pretouch.scenario:SCENARIO",
}


@dataclass(frozen=True)
class Column:
    """One column of the printed summary table: ``value * scale`` formatted with ``fmt``."""

    metric: str
    header: str
    scale: float = 1.0
    fmt: str = "{:.3g}"


@dataclass(frozen=True)
class Scenario:
    name: str
    title: str
    config_cls: type[ScenarioConfig]
    run_trial: Callable[[Any, int], dict]
    summarize: Callable[[list[dict]], dict[str, dict[str, float]]]
    figures: Callable[[list[dict], Path], list[Path]]
    columns: tuple[Column, ...]
    demo_trials: int = 10


def names() -> list[str]:
    return sorted(_SCENARIOS)


def get(name: str) -> Scenario:
    """The scenario registered as ``name``; an unknown name is a ConfigError listing the known ones."""
    if name not in _SCENARIOS:
        raise ConfigError(f"unknown scenario '{name}'; known scenarios: {', '.join(names())}")
    module, _, attr = _SCENARIOS[name].partition(":")
    return getattr(importlib.import_module(module), attr)
