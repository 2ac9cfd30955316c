"""Run the benchmarks: ``python -m benchmarks [--quick] [--only SUBSTRING] [--json PATH]``.

Every ``benchmarks/bench_*.py`` module exposes ``run() -> list[dict]``; each row
holds ``name, value, unit, baseline, baseline_value, ratio`` — a figure and the
baseline it was measured against in the same run (``ratio`` > 1: better than the
baseline).  A module that raises is reported and the others still run; the exit
status is then 1.  ``--quick`` calls ``run(quick=True)``: every module once with tiny sizes, a smoke
test that every benchmark can start (``.ci/run`` runs it; its numbers mean nothing).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
import traceback
from pathlib import Path

from rich.console import Console
from rich.table import Table

from manipgraph.console import console as make_console

KEYS = ("name", "value", "unit", "baseline", "baseline_value", "ratio")


def discover(only: str | None = None) -> list[str]:
    """Module names ``benchmarks.bench_*`` (sorted), those containing ``only`` if given."""
    names = sorted(p.stem for p in Path(__file__).parent.glob("bench_*.py"))
    return [f"benchmarks.{n}" for n in names if only is None or only in n]


def run_module(module_name: str, quick: bool = False) -> list[dict]:
    rows = importlib.import_module(module_name).run(quick=quick)
    for i, row in enumerate(rows):
        missing = [k for k in KEYS if k not in row]
        if missing:
            raise ValueError(f"{module_name}.run() row {i} lacks keys {missing}; every row needs {list(KEYS)}")
    return [{**row, "module": module_name} for row in rows]


def render(rows: list[dict], console: Console) -> None:
    table = Table(title="manipgraph benchmarks")
    for col, justify in (("name", "left"), ("value", "right"), ("unit", "left"), ("baseline", "left"),
                         ("baseline value", "right"), ("ratio", "right")):
        table.add_column(col, justify=justify)
    for r in rows:
        table.add_row(str(r["name"]), _fmt(r["value"]), str(r["unit"]), str(r["baseline"]),
                      _fmt(r["baseline_value"]), _fmt(r["ratio"], ratio=True))
    console.print(table)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    parser.add_argument("--only", metavar="SUBSTRING", help="run only modules whose name contains SUBSTRING")
    parser.add_argument("--json", metavar="PATH", type=Path, help="also write the rows to PATH as JSON")
    parser.add_argument("--quick", action="store_true", help="every module once with tiny sizes (a smoke test)")
    args = parser.parse_args(argv)
    console = make_console()
    modules = discover(args.only)
    if not modules:
        console.print(f"no benchmark module matches {args.only!r}")
        return 1
    rows, failed = [], []
    for name in modules:
        start = time.perf_counter()
        try:
            rows.extend(run_module(name, args.quick))
        except Exception:  # report and keep going: one broken module must not hide the others
            failed.append(name)
            console.print(f"[red]{name} failed[/red]\n{traceback.format_exc()}")
        console.print(f"{name}: {time.perf_counter() - start:.1f} s")
    render(rows, console)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2, default=float))
        console.print(f"wrote {len(rows)} rows to {args.json}")
    return 1 if failed else 0


def _fmt(x, ratio: bool = False) -> str:
    if x is None:
        return "—"
    if isinstance(x, (int, float)):
        return f"×{x:.3g}" if ratio else f"{x:.4g}"
    return str(x)


if __name__ == "__main__":
    sys.exit(main())
