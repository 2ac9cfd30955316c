"""Reading a rerun recording back in tests, with rerun's own reader."""

from __future__ import annotations


def read_rrd(path) -> dict[str, dict[str, list]]:
    """Every entity of a recording as ``{entity: {column: [values in row order]}}``, through rerun's RrdReader
    (time-indexed rows under their column names, static rows under ``"static:<column>"``)."""
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(path).stream():
        table = chunk.to_record_batch()
        cols = out.setdefault(chunk.entity_path, {})
        for name in table.schema.names:
            if name.startswith("rerun."):
                continue
            key = f"static:{name}" if chunk.is_static else name
            cols.setdefault(key, []).extend(table.column(name).to_pylist())
    return out
