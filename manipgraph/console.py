"""The rich console every table goes through (CLI summaries, benchmarks)."""

from __future__ import annotations

from rich.console import Console

_PIPE_WIDTH = 160  # rich cuts non-terminal output at 80 columns, which truncates the summary tables in CI logs


def console(stderr: bool = False) -> Console:
    """A console of the terminal's width, or 160 columns when writing to a pipe or a log file."""
    out = Console(stderr=stderr)
    return out if out.is_terminal else Console(stderr=stderr, width=max(out.width, _PIPE_WIDTH))
