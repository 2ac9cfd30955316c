"""The ``manipgraph`` command line: a thin typer layer over library functions.

The error path, one place for every command:

* known errors (:class:`manipgraph.errors.ManipgraphError`) print as one line and exit with status 1;
* usage errors (a mistyped option, a non-integer value, a missing argument) print click's usage message and
  exit with its status (2) — typer raises its own vendored copies of click's exceptions, so both are caught;
* an interrupt (Ctrl-C) prints ``interrupted: N trials saved; re-run to resume`` and exits with 130 (128 +
  SIGINT, as a shell reports it), so ``manipgraph run … && next`` stops;
* anything else is a bug and prints its traceback.
"""

from __future__ import annotations

import sys

import typer

from manipgraph.errors import Interrupted, ManipgraphError

app = typer.Typer(
    name="manipgraph",
    help="Probabilistic state estimation for robotic manipulation (GTSAM pose graphs).\n\n"
         "Examples:\n\n"
         "  manipgraph objects                      # the built-in object catalogue\n\n"
         "  manipgraph demo                         # the main job on its embedded default",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.command()
def objects() -> None:
    """List the built-in object models with their size (mm) and symmetry.

    Example: manipgraph objects
    """
    from rich.table import Table

    from manipgraph import objects as catalogue_module
    from manipgraph.console import console

    table = Table(title="manipgraph object catalogue")
    for column in ("name", "extent x×y×z (mm)", "symmetry"):
        table.add_column(column)
    for name, extent, symmetry in catalogue_module.catalogue():
        table.add_row(name, " × ".join(f"{1000 * e:.1f}" for e in extent), symmetry)
    console().print(table)


@app.command()
def run(
    scenario: str = typer.Argument(..., help="scenario name (e.g. rubiks)"),
    trials: int = typer.Option(None, "--trials", "-n", help="number of trials (default: the scenario's demo count)"),
    seed: int = typer.Option(0, "--seed", help="sweep seed: trial i uses a seed derived from (seed, i)"),
    out: str = typer.Option(None, "--out", "-o", help="output folder (default runs/SCENARIO); re-run to resume"),
    set_: list[str] = typer.Option([], "--set", help="override a config key: --set errors.tof_sigma=0.002"),
    workers: int = typer.Option(None, "--workers", "-j", help="local worker processes (default: all cores)"),
    scheduler: str = typer.Option(None, "--scheduler", help="Dask scheduler address (tcp://host:8786)"),
) -> None:
    """Run (or resume) a sweep of SCENARIO's trials; writes trials.jsonl, summary.json, figures; prints the table.

    Example: manipgraph run rubiks --trials 200 --workers 2 --out runs/rubiks-200
    """
    _sweep(scenario, trials, seed, out, set_, workers, scheduler)


@app.command()
def demo(
    workers: int = typer.Option(None, "--workers", "-j", help="local worker processes (default: all cores)"),
) -> None:
    """The main job on its default: `run rubiks` with the demo config (10 trials) into runs/rubiks-demo.

    Example: manipgraph demo
    """
    _sweep("rubiks", None, 0, "runs/rubiks-demo", [], workers, None)


def _sweep(scenario: str, trials: int | None, seed: int, out: str | None, sets: list[str], workers: int | None,
           scheduler: str | None) -> None:
    from manipgraph.console import console
    from manipgraph.scenarios import registry, report, runner

    sc = registry.get(scenario)
    result = runner.run_sweep(scenario, trials=sc.demo_trials if trials is None else trials,
                              out=out or f"runs/{scenario}", seed=seed, overrides=sets, workers=workers,
                              scheduler=scheduler)
    out_console = console()
    out_console.print(report.summary_table(sc, result.summary))
    out_console.print(f"{result.computed} trials run, {result.reused} reused from {result.out}; "
                  f"figures: {', '.join(str(p) for p in result.figures)}")


def main() -> None:
    """Console entry point: one-line messages for known errors, click's usage messages, exit 130 on interrupt."""
    try:
        status = app(standalone_mode=False)  # typer returns 130 for a Ctrl-C it caught (an int, not an exception)
    except Interrupted as exc:
        typer.echo(str(exc), err=True)
        sys.exit(130)
    except ManipgraphError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(1)
    except _CLICK_ERRORS as exc:  # usage errors carry their own message and exit code
        exc.show()
        sys.exit(exc.exit_code)
    except typer.Abort:  # end of input at a prompt
        sys.exit(1)
    if isinstance(status, int) and status:
        if status == 130:
            typer.echo("interrupted", err=True)
        sys.exit(status)


def _click_errors() -> tuple[type[Exception], ...]:
    """click's ClickException and typer's vendored copy of it (typer ≥ 0.16 raises the copy)."""
    import click

    vendored = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")
    return (click.ClickException, vendored)


_CLICK_ERRORS = _click_errors()
