"""The sensor ablation of the in-hand RGB+GelSight paper's Fig. 11, as bars: success per sensor set and method.

Each sensor set is one sweep (``manipgraph run inhand --set matcher.sensors=SET``); this reads their
``summary.json`` files and draws, per set in the paper's order, one bar per method (the share of cases
within 15 mm / 15°) with the median Δp and Δω written over it::

    python -m manipgraph.scenarios.inhand.ablation --out docs/img/inhand_ablation.png \\
        GS12+Cam12=runs/inhand-abl-GS12+Cam12 Cam12=runs/inhand-abl-Cam12 ...
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from manipgraph.errors import ConfigError
from manipgraph.scenarios import harness
from manipgraph.scenarios.inhand.config import METHODS, SENSOR_SETS


def read(runs: Mapping[str, str | Path]) -> dict[str, dict]:
    """``{sensor set: summary}`` from ``{sensor set: run folder}`` (its ``summary.json``)."""
    out = {}
    for name, folder in runs.items():
        if name not in SENSOR_SETS:
            raise ConfigError(f"ablation: unknown sensor set {name!r} (one of {', '.join(SENSOR_SETS)})")
        path = Path(folder) / "summary.json"
        if not path.is_file():
            raise ConfigError(f"ablation: {name}: no summary.json in {folder}")
        out[name] = json.loads(path.read_text())["methods"]
    return out


def figure(summaries: Mapping[str, Mapping], path: str | Path) -> Path:
    """Bars of ``success_rate`` per sensor set (the paper's order) and method, labelled with the trial count and
    the median errors."""
    sets = [s for s in SENSOR_SETS if s in summaries]
    methods = [m for m in METHODS if any(m in summaries[s] for s in sets)]
    width = 0.8 / max(len(methods), 1)
    path = Path(path)
    with harness.figure(path, figsize=(1.9 * len(sets) + 2.0, 4.2)) as (fig, axes):
        ax = axes[0, 0]
        for j, m in enumerate(methods):
            x = np.arange(len(sets)) + (j - (len(methods) - 1) / 2) * width
            rows = [summaries[s].get(m) for s in sets]
            y = [100.0 * r["success_rate"] if r else np.nan for r in rows]
            ax.bar(x, y, width, label=m)
            for xi, yi, r in zip(x, y, rows):
                if r:
                    ax.text(xi, yi + 1, f"{r['median_position_error_m'] * 1e3:.1f} mm\n"
                            f"{np.degrees(r['median_rotation_error_rad']):.1f}°\nn={r['trials']}",
                            ha="center", va="bottom", fontsize=6, bbox={"fc": "white", "ec": "none", "pad": 0.5})
        ax.axhline(100 * 32 / 45, color="k", ls="--", lw=0.8, zorder=0, label="paper, all sensors (32/45)")
        ax.set_xticks(np.arange(len(sets)), sets)
        ax.set(ylabel="within 15 mm / 15° (%)", ylim=(0, 125), title="sensor ablation (the paper's Fig. 11)")
        ax.legend(fontsize=7, loc="upper right")
    return path


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="the figure (png)")
    parser.add_argument("runs", nargs="+", help="SET=FOLDER: a sensor set and the run folder of its sweep")
    args = parser.parse_args(argv)
    pairs = [r.split("=", 1) for r in args.runs]
    if any(len(p) != 2 for p in pairs):
        raise ConfigError("ablation: each run is SET=FOLDER")
    return figure(read(dict(pairs)), args.out)


if __name__ == "__main__":
    print(main())
