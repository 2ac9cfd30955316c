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
    from rich.console import Console
    from rich.table import Table

    from manipgraph import objects as catalogue_module

    table = Table(title="manipgraph object catalogue")
    for column in ("name", "extent x×y×z (mm)", "symmetry"):
        table.add_column(column)
    for name, extent, symmetry in catalogue_module.catalogue():
        table.add_row(name, " × ".join(f"{1000 * e:.1f}" for e in extent), symmetry)
    Console().print(table)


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
