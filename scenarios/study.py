"""A filter-vs-smoother study of any scenario: the same trials under each estimator kind, one table.

:func:`estimator_study` runs the scenario's sweep once per kind (``--set estimator.kind=KIND`` on top of the
user's overrides) into ``OUT/KIND`` — the same seeds, so every kind sees the same measurements — and
:func:`study_table` puts each kind's summary beside the others: the scenario's own columns and every method's
median wall time per trial.  Methods that do not use the estimator (the papers' baselines) repeat unchanged
from kind to kind, which shows the trials are the same.  A kind the scenario refuses, or whose trials raised,
gets a row with the reason instead (the study goes on).  ``manipgraph estimators SCENARIO`` is the command;
docs/estimators.md has a table it produced.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from manipgraph.errors import ConfigError, TrialError
from manipgraph.estimator_config import KINDS
from manipgraph.scenarios import harness, registry, runner


@dataclass(frozen=True)
class KindResult:
    """One kind's sweep: its summary (``summary.json``) and each method's median ms per trial, or why not."""

    kind: str
    summary: dict | None
    median_ms: dict[str, float]
    failure: str | None = None


def estimator_study(scenario: str, kinds: Sequence[str] = KINDS, *, trials: int, out: str | Path, seed: int = 0,
                    overrides: Iterable[str] = (), workers: int | None = None) -> list[KindResult]:
    """Each of ``kinds`` on the same ``trials`` of ``scenario`` (module docstring); resumable per kind."""
    unknown = [k for k in kinds if k not in KINDS]
    if unknown:
        raise ConfigError(f"--kinds: unknown {unknown}; the kinds are {', '.join(KINDS)}")
    overrides = list(overrides)
    out = Path(out)
    results = []
    for kind in kinds:
        try:
            sweep = runner.run_sweep(scenario, trials=trials, out=out / kind, seed=seed, workers=workers,
                                     overrides=[*overrides, f"estimator.kind={kind}"], progress=False)
        except (ConfigError, TrialError) as exc:
            results.append(KindResult(kind, None, {}, str(exc)))
            continue
        records = [json.loads(line)["result"] for line in (out / kind / runner.TRIALS_FILE).read_text().splitlines()]
        ms = {m: harness.median_ms(records, m) for m in sweep.summary["methods"]}
        results.append(KindResult(kind, sweep.summary, ms))
    return results


def study_table(scenario: str, results: Sequence[KindResult]):
    """A rich table: one row per kind and method, the scenario's columns and the median ms per trial."""
    from rich.table import Table

    sc = registry.get(scenario)
    trials = next((r.summary["trials"] for r in results if r.summary is not None), 0)
    table = Table(title=f"{sc.title} — estimator kinds on the same {trials} trials")
    table.add_column("estimator", no_wrap=True)
    table.add_column("method", no_wrap=True)
    columns = [c for c in sc.columns if c.metric != "median_ms"]
    for col in columns:
        table.add_column(col.header, justify="right")
    table.add_column("median ms / trial", justify="right")
    for r in results:
        if r.summary is None:
            table.add_row(r.kind, f"— {r.failure}", *([""] * (len(columns) + 1)))
            continue
        for method, metrics in r.summary["methods"].items():
            cells = []
            for col in columns:
                v = metrics.get(col.metric)
                missing = v is None or (isinstance(v, float) and math.isnan(v))
                cells.append("—" if missing else col.fmt.format(v * col.scale))
            table.add_row(r.kind, method, *cells, f"{r.median_ms[method]:.0f}")
    return table
