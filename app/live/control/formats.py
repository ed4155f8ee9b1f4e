"""The session log's formats (app/live/control/log.py): CSV, Parquet and JSON of every recorded step, and its events.

Each reads the whole session back (its Parquet parts and the journal being written) and renders it with Arrow's
C++ writers in pieces of ``PIECE_ROWS`` rows, two pieces at a time (Arrow releases the interpreter lock), so an
hour of steps exports in a few seconds and no piece holds the control thread for long.

- CSV: ``# key: <json>`` metadata lines (``units`` gives every column's unit), the header, one row per step
  (flags as 0/1), as ctr_core/logschema.py describes; ``logschema.read_csv`` reads it back.
- JSON: ``{"metadata": {...}, "columns": [...], "data": {column: [values...]}}`` (columnar; NaN and ±inf as null).
- Parquet: one file, the session's metadata as JSON under the schema key ``ctr_teleop``.

CSV and Parquet are read and written ten minutes at a time (their memory does not grow with the session); JSON
(columnar) and MCAP (chunk indexes) are built from the whole session's table.
MCAP, the fourth export, is written with the Foxglove message builders: app/live/foxglove/mcapfile.py.
"""

from __future__ import annotations

import collections
import io
import json
from concurrent.futures import ThreadPoolExecutor

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pcsv

from app.live.control.log import SessionLog, parquet_writer
from ctr_core import logschema

PIECE_ROWS = 50_000


def _plain(table: pa.Table) -> pa.Table:
    """Flags as 0/1 and text as plain strings: what the CSV and JSON writers print."""
    cols = []
    for f in table.schema:
        col = table.column(f.name)
        if pa.types.is_boolean(f.type):
            col = col.cast(pa.uint8())
        elif pa.types.is_dictionary(f.type):
            col = col.cast(pa.string())
        cols.append(col)
    return pa.Table.from_arrays(cols, names=table.column_names)


def _pieces(n_rows: int):
    return [(a, min(PIECE_ROWS, n_rows - a)) for a in range(0, n_rows, PIECE_ROWS)]


def _in_order(fn, items, ahead: int = 2):
    """fn over items on two threads, yielded in order, at most ``ahead`` results waiting (a slow reader must not
    make the whole export wait in memory: Executor.map would start every item at once)."""
    items = list(items)
    with ThreadPoolExecutor(2, thread_name_prefix="ctr-export") as pool:
        running = collections.deque(pool.submit(fn, it) for it in items[:ahead])
        for it in items[ahead:]:
            done = running.popleft().result()
            running.append(pool.submit(fn, it))
            yield done
        while running:
            yield running.popleft().result()
    pa.default_memory_pool().release_unused()  # an export's buffers go back to the system, not to a cache


def iter_csv(log: SessionLog):
    """The CSV export in pieces of bytes, read and written ten minutes at a time."""
    yield logschema.header_lines(log.metadata, log.n).encode()
    for table in log.iter_tables():
        table = _plain(table)

        def render(piece, table=table):
            out = io.BytesIO()
            pcsv.write_csv(table.slice(*piece), out, pcsv.WriteOptions(include_header=False))
            return out.getvalue()

        yield from _in_order(render, _pieces(table.num_rows))


def _json_values(col: pa.ChunkedArray) -> bytes:
    if pa.types.is_string(col.type):
        return json.dumps(col.to_pylist()).encode()
    if col.num_chunks == 0 or len(col) == 0:
        return b"[]"
    if col.null_count and pa.types.is_floating(col.type):  # a null would be an empty CSV field: JSON needs null
        col = pc.fill_null(col, float("nan"))
    out = io.BytesIO()
    out.write(b"[")
    # one value per "line", the lines ending in commas: a JSON array's body straight from Arrow's writer
    pcsv.write_csv(pa.table({"v": col}), out, pcsv.WriteOptions(include_header=False, delimiter=";", eol=","))
    text = out.getbuffer()
    text[-1:] = b"]"
    text = bytes(text)
    if pa.types.is_floating(col.type) and not pc.all(pc.is_finite(col)).as_py():
        text = text.replace(b"-inf", b"null").replace(b"inf", b"null").replace(b"nan", b"null")
    return text


def iter_json(log: SessionLog):
    """The JSON export in pieces of bytes (one column per piece)."""
    table = _plain(log.table())
    head = {"metadata": log.metadata, "columns": table.column_names, "rows": table.num_rows}
    yield (json.dumps(head, allow_nan=False)[:-1] + ', "data": {').encode()
    names = table.column_names

    def render(i):
        return (b"," if i else b"") + json.dumps(names[i]).encode() + b": " + _json_values(table.column(i))

    yield from _in_order(render, range(len(names)))
    yield b"}}"


def parquet_bytes(log: SessionLog) -> bytes:
    """One Parquet file of the session, written ten minutes (a row group) at a time."""
    meta = {**(log.schema.metadata or {}), b"ctr_teleop": json.dumps(log.metadata, allow_nan=False).encode()}
    schema = log.schema.with_metadata(meta)
    out = io.BytesIO()
    with parquet_writer(out, schema) as w:
        for table in log.iter_tables():
            w.write_table(table.replace_schema_metadata(meta))
    pa.default_memory_pool().release_unused()
    return out.getvalue()


def csv_bytes(log: SessionLog) -> bytes:
    """The whole CSV export at once (tests, scripts; the API streams :func:`iter_csv`)."""
    return b"".join(iter_csv(log))


def json_bytes(log: SessionLog) -> bytes:
    """The whole JSON export at once (tests, scripts; the API streams :func:`iter_json`)."""
    return b"".join(iter_json(log))


def events_json(log: SessionLog) -> bytes:
    return json.dumps({"session": log.path.name, "events": log.events()}, allow_nan=False).encode()
