"""Sweep reports: ``summary.json``, PNG figures and the printed summary table.

``summary.json`` is ``{"scenario": name, "trials": N, "methods": {METHOD: {METRIC: value}}}``.
Figures are drawn with matplotlib's object-oriented API on an Agg canvas
created inside each plotting function: importing this module selects no
backend and opens no window.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from rich.table import Table

    from manipgraph.scenarios.registry import Scenario

SUMMARY_FILE = "summary.json"


def write_report(sc: Scenario, records: list[dict], out: Path) -> tuple[dict, list[Path]]:
    """Summarise ``records`` (lines of ``trials.jsonl``) into ``out/summary.json`` and the scenario's figures."""
    results = [r["result"] for r in records]
    summary = {"scenario": sc.name, "trials": len(records), "methods": _clean(sc.summarize(results))}
    path = Path(out) / SUMMARY_FILE
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n",
                   encoding="utf-8")
    os.replace(tmp, path)
    return summary, sc.figures(results, Path(out))


def summary_table(sc: Scenario, summary: dict) -> Table:
    """A rich table with one row per method and the scenario's columns (missing metrics shown as '—')."""
    from rich.table import Table

    table = Table(title=f"{sc.title} — {summary['trials']} trials")
    table.add_column("method", no_wrap=True)
    for col in sc.columns:
        table.add_column(col.header, justify="right")
    for method, metrics in summary["methods"].items():
        cells = []
        for col in sc.columns:
            v = metrics.get(col.metric)
            missing = v is None or (isinstance(v, float) and math.isnan(v))
            cells.append("—" if missing else col.fmt.format(v * col.scale))
        table.add_row(method, *cells)
    return table


def box_plot(path: Path, panels: Mapping[str, Sequence[Sequence[float]]], *, ylabel: str, xlabel: str = "trial",
             hline: float | None = None, hline_label: str = "") -> Path:
    """One panel per entry of ``panels`` (e.g. per method), one box per group in it (e.g. per trial)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.5 * len(panels), 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(panels), squeeze=False, sharey=True)[0]
    for ax, (name, data) in zip(axes, panels.items()):
        boxes = [np.asarray(g, dtype=float) for g in data]
        shown = [b if b.size else np.array([np.nan]) for b in boxes]
        ax.boxplot(shown, showfliers=True, widths=0.6)
        ax.set_xticks(range(1, len(shown) + 1), [str(i + 1) if len(shown) <= 20 or i % 20 == 19 else ""
                                                 for i in range(len(shown))])
        if hline is not None:
            ax.axhline(hline, color="tab:red", lw=1, ls="--", label=hline_label or None)
            if hline_label:
                ax.legend(loc="upper left", fontsize=8)
        ax.set_title(name)
        ax.set_xlabel(xlabel)
    axes[0].set_ylabel(ylabel)
    fig.savefig(path, dpi=110)
    return Path(path)


def histograms(path: Path, values: Mapping[str, Sequence[float]], *, bins: Sequence[float], title: str,
               xlabel: str, ylabel: str = "trials") -> Path:
    """One histogram per method on a shared axis (side-by-side bars)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    names = list(values)
    ax.hist([np.asarray(values[n], dtype=float) for n in names], bins=np.asarray(bins), label=names)
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    return Path(path)


def _clean(value):
    """Plain JSON values: numpy scalars → float/int, NaN → None, recursively."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return None if math.isnan(float(value)) else float(value)
    return value
