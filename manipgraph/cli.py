"""The ``manipgraph`` command line: a thin typer layer over library functions.

Known errors (:class:`manipgraph.errors.ManipgraphError`) print as one line and
exit with status 1; anything else is a bug and prints its traceback.
"""

from __future__ import annotations

import sys

import typer

from manipgraph.errors import ManipgraphError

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
    record: bool = typer.Option(False, "--record", help="write a 3-D recording of every trial run: trial_<i>.rrd "
                                "beside trials.jsonl (view one with `manipgraph view`)"),
) -> None:
    """Run (or resume) a sweep of SCENARIO's trials; writes trials.jsonl, summary.json, figures; prints the table.

    Example: manipgraph run rubiks --trials 200 --workers 2 --out runs/rubiks-200
    """
    _sweep(scenario, trials, seed, out, set_, workers, scheduler, record)


@app.command()
def demo(
    workers: int = typer.Option(None, "--workers", "-j", help="local worker processes (default: all cores)"),
) -> None:
    """The main job on its default: `run rubiks` with the demo config (10 trials) into runs/rubiks-demo;
    the first trial is recorded (runs/rubiks-demo/trial_0.rrd, see `manipgraph view`).

    Example: manipgraph demo
    """
    _sweep("rubiks", None, 0, "runs/rubiks-demo", [], workers, None, {0})


@app.command()
def view(
    path: str = typer.Argument(..., help="a recording written by `run --record` (DIR/trial_<i>.rrd)"),
    port: int = typer.Option(None, "--port", help="HTTP port of the viewer page (default: a free port)"),
    open_browser: bool = typer.Option(False, "--open", help="also open the page in this machine's browser"),
) -> None:
    """Serve the recording PATH in rerun's web viewer on localhost and print its URL; Ctrl-C stops it.

    Example: manipgraph view runs/rubiks-demo/trial_0.rrd
    """
    from manipgraph.io.recording import serve

    with serve(path, web_port=port) as viewer:
        typer.echo(f"viewer: {viewer.url}  (Ctrl-C stops it)")
        if open_browser:
            import webbrowser

            webbrowser.open(viewer.url)
        viewer.wait()


def _sweep(scenario: str, trials: int | None, seed: int, out: str | None, sets: list[str], workers: int | None,
           scheduler: str | None, record: bool | set[int]) -> None:
    from manipgraph.console import console
    from manipgraph.scenarios import registry, report, runner

    sc = registry.get(scenario)
    result = runner.run_sweep(scenario, trials=sc.demo_trials if trials is None else trials,
                              out=out or f"runs/{scenario}", seed=seed, overrides=sets, workers=workers,
                              scheduler=scheduler, record=record)
    out_console = console()
    out_console.print(report.summary_table(sc, result.summary))
    out_console.print(f"{result.computed} trials run, {result.reused} reused from {result.out}; "
                  f"figures: {', '.join(str(p) for p in result.figures)}")


def main() -> None:
    """Console entry point: one-line messages for known errors."""
    try:
        app(standalone_mode=False)
    except ManipgraphError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(1)
    except typer.Abort:
        sys.exit(1)
    except Exception as exc:  # click usage errors carry their own exit code
        import click

        if isinstance(exc, click.ClickException):
            exc.show()
            sys.exit(exc.exit_code)
        raise
