"""SessionLog: one row per control step and an events log, written as the session runs.

A session is one folder, ``<sessions>/session-<UTC time>/``, whatever the operator does (a preset change is an
event and the ``preset`` column, not a new log):

- ``meta.json``: tube set at the start, gains, limits, version, start time, each column's unit
  (ctr_core/logschema.py), the storage types.
- ``part-NNNNNN.parquet``: the steps, ``PART_ROWS`` per part (one minute), compressed columns (zstd,
  byte-stream-split floats).  Every value is stored as float32 (7 significant digits: 4 nm at 50 mm, 1 µrad at
  ψ = 10 rad) except ``time`` and ``wall_time`` (float64), the flags (bool), ``guard`` (uint8) and the text
  columns (dictionary).
  Where the physical robot coincides with the model (no snap since the last re-sync or reset), its columns hold
  null in the part files: the same numbers are in the model's columns (``PHYSICAL_OF``); :func:`read_session` and
  every export fill them back in.
- ``part-NNNNNN.csv``: the part being filled, written through as CSV (full float64 text) and flushed every
  ``FLUSH_S``, so a ``kill -9`` loses at most that much.  A background thread turns a full part into Parquet and
  then removes its CSV; a part whose Parquet is missing is read from its CSV.
- ``events.jsonl``: one JSON object per line for every command applied or refused, snap, re-sync and preset
  change (``time_s`` is simulation time, ``wall_utc`` the clock).  Targets are not events: they are in every row.

A journal write that fails (a full disk, a removed folder) never leaves a torn line: the file is cut back to its
last whole row, the unwritten rows stay in memory (up to ``MAX_PENDING``) and :attr:`error` says why; every later
flush tries again, and the error clears once the rows are on disk.  The control loop holds the robot meanwhile.

Its formats read the parts back: CSV, Parquet and JSON of every step recorded (app/live/control/formats.py), and
MCAP (app/live/foxglove/mcapfile.py).
"""

from __future__ import annotations

import json
import os
import queue
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pcsv
import pyarrow.parquet as pq

from app.live.control.sessions_dir import LogUnwritable, check_sessions_dir
from ctr_core import logschema

FLUSH_S = 0.25
PART_ROWS = 12_000  # one minute of 5 ms steps per Parquet part
MAX_PENDING = 4000  # rows kept in memory while the disk refuses them (20 s of steps)
MAX_EVENTS_KEPT = 5000  # events kept in memory for the page and /api/events.json (all of them are on disk)
REFUSALS_PER_S = 20  # refused commands recorded per second at most (a hostile client cannot fill the disk)
ZSTD_LEVEL = 9


FLOAT64 = ("time", "wall_time")  # stored at full precision (a wall clock in float32 would step by 2 minutes)


def arrow_schema(n: int) -> pa.Schema:
    """The stored type of every column (see the module docstring), with its unit in the field metadata."""
    fields = []
    for c in logschema.COLUMNS:
        if c.text:
            t = pa.dictionary(pa.int32(), pa.string())
        elif c.unit == "bool":
            t = pa.bool_()
        elif c.unit == "bits":
            t = pa.uint8()
        elif c.key in FLOAT64:
            t = pa.float64()
        else:
            t = pa.float32()
        for name, unit in zip(c.names(n), c.units(n)):
            fields.append(pa.field(name, t, metadata={"unit": unit, "meaning": c.meaning}))
    return pa.schema(fields)


PHYSICAL_OF = {  # physical column key → the model's column key holding the same number while the two coincide
    "q_physical": "q_model",
    "tip_physical": "tip_model",
    "error_physical": "error_model",
    "stability_physical": "stability",
    "sigma_c_physical": "sigma_c",
}


def _pairs(n: int):
    by_key = {c.key: c for c in logschema.COLUMNS}
    for phys, model in PHYSICAL_OF.items():
        yield from zip(by_key[phys].names(n), by_key[model].names(n))


def fold_physical(table: pa.Table, n: int) -> pa.Table:
    """Null in a physical column where it equals the model's (stored once; see :func:`unfold_physical`)."""
    for phys, model in _pairs(n):
        p, m = table.column(phys), table.column(model)
        same = pc.fill_null(pc.equal(p, m), False)
        table = table.set_column(
            table.schema.get_field_index(phys), table.schema.field(phys), pc.if_else(same, None, p)
        )
    return table


def unfold_physical(table: pa.Table, n: int) -> pa.Table:
    for phys, model in _pairs(n):
        p, m = table.column(phys), table.column(model)
        table = table.set_column(table.schema.get_field_index(phys), table.schema.field(phys), pc.coalesce(p, m))
    return table


def _csv_types(schema: pa.Schema) -> dict:
    """How a journal's CSV text is read (full precision first; cast to the stored types afterwards)."""
    out = {}
    for f in schema:
        if pa.types.is_dictionary(f.type):
            out[f.name] = pa.string()
        elif pa.types.is_boolean(f.type) or pa.types.is_integer(f.type):
            out[f.name] = pa.uint8()
        else:
            out[f.name] = pa.float64()
    return out


def read_journal(data: bytes, schema: pa.Schema) -> pa.Table:
    """A part's CSV journal (header + whole rows; a last line cut short is dropped) as a table of ``schema``."""
    end = data.rfind(b"\n")
    data = data[: end + 1] if end >= 0 else b""
    header_end = data.find(b"\n")
    if header_end < 0 or header_end == len(data) - 1:
        return schema.empty_table()
    table = pcsv.read_csv(
        pa.py_buffer(data),
        read_options=pcsv.ReadOptions(use_threads=False),
        convert_options=pcsv.ConvertOptions(column_types=_csv_types(schema), strings_can_be_null=False),
    )
    return cast(table, schema)


def cast(table: pa.Table, schema: pa.Schema) -> pa.Table:
    cols = []
    for f in schema:
        col = table.column(f.name)
        if pa.types.is_boolean(f.type) and not pa.types.is_boolean(col.type):
            col = col.cast(pa.uint8()).cast(pa.bool_())
        col = col.cast(f.type)
        cols.append(col)
    return pa.Table.from_arrays(cols, schema=schema)


def _parquet_options(schema: pa.Schema) -> dict:
    return dict(
        compression="zstd",
        compression_level=ZSTD_LEVEL,
        use_dictionary=[f.name for f in schema if pa.types.is_dictionary(f.type)],
        use_byte_stream_split=[f.name for f in schema if pa.types.is_floating(f.type)],
    )


def write_parquet(table: pa.Table, where) -> None:
    """One Parquet file (path or writable file object) with the session log's encodings."""
    pq.write_table(table, where, row_group_size=PART_ROWS * 60, **_parquet_options(table.schema))


def parquet_writer(where, schema: pa.Schema) -> pq.ParquetWriter:
    """A ParquetWriter with the same encodings, one row group per table written."""
    return pq.ParquetWriter(where, schema, **_parquet_options(schema))


class LogReading:
    """Reading a session folder back (any thread): what SessionLog (the writer) and the server's view of a log
    written in the control process (app/live/control/process.py) share.  ``_sync()`` writes what is buffered and returns
    (the part being written, its size in whole lines); ``path``, ``schema`` and ``n`` say which session."""

    def _sync(self) -> tuple[int, int]:  # pragma: no cover - each subclass has its own
        raise NotImplementedError

    def table(self) -> pa.Table:
        """Every recorded step as one table of :func:`arrow_schema` (what the exports write)."""
        current, size = self._sync()
        return read_session(self.path, self.schema, current=current, current_size=size)

    def iter_tables(self, parts_per_table: int = 10):
        """The recorded steps as consecutive tables of at most ``parts_per_table`` parts (ten minutes each), so an
        export that writes as it reads holds ten minutes of the session in memory, not all of it."""
        current, size = self._sync()
        parts = [k for k in session_parts(self.path) if k <= current]
        for a in range(0, len(parts), parts_per_table):
            yield read_session(self.path, self.schema, current, size, only=parts[a : a + parts_per_table])


class FrozenLog(LogReading):
    """A session folder read as it was when the server synced it: its parts up to ``current`` and ``size`` whole
    lines of the part being written (what an export process reads, app/live/api/exporting.py)."""

    def __init__(self, path, n: int, current: int, size: int):
        self.path, self.n, self._at = Path(path), int(n), (int(current), None if size is None else int(size))
        self.schema = arrow_schema(self.n)
        self.metadata = json.loads((self.path / "meta.json").read_text())

    def _sync(self) -> tuple[int, int]:
        return self._at

    def events(self) -> list[dict]:
        return read_events(self.path)


def read_events(path) -> list[dict]:
    """The events of a session folder's ``events.jsonl`` (a last line cut short by a crash is skipped)."""
    out = []
    try:
        with open(Path(path) / "events.jsonl", encoding="utf-8") as f:
            for line in f:
                try:
                    out.append(json.loads(line))
                except json.JSONDecodeError:
                    pass
    except OSError:
        pass
    return out


class RowBuffer:
    """The rows not yet in the journal, column by column (numbers in one float64 array, texts in lists): what the
    control thread fills with :meth:`put` and the writer turns into CSV lines with :meth:`csv`."""

    def __init__(self, n: int, capacity: int):
        self.layout = []  # (key, first column, width, text)
        col = 0
        for c in logschema.COLUMNS:
            w = c.size(n)
            self.layout.append((c.key, col, w, c.text))
            col += 0 if c.text else w
        self.names = logschema.csv_names(n)
        self.numbers = np.empty((capacity, col))
        self.texts = {key: [] for key, _, _, text in self.layout if text}
        self.rows = 0
        self._flags = {name for c in logschema.COLUMNS if c.unit in ("bool", "bits") for name in c.names(n)}

    def put(self, values: dict) -> None:
        row = self.numbers[self.rows]
        for key, col, w, text in self.layout:
            v = values[key]
            if text:
                self.texts[key].append(v)
            elif w == 1:
                row[col] = v
            else:
                row[col : col + w] = v
        self.rows += 1

    def drop(self, k: int) -> None:
        """Forget the first k rows (written)."""
        self.numbers[: self.rows - k] = self.numbers[k : self.rows]
        for t in self.texts.values():
            del t[:k]
        self.rows -= k

    def drop_oldest(self) -> None:
        self.drop(1)

    def take(self, src: RowBuffer) -> int:
        """Move every row of ``src`` (same layout and capacity) to the end of this one, leaving ``src`` empty; the
        oldest rows here make room if they must.  Returns how many were dropped for it."""
        k = src.rows
        over = min(self.rows, max(0, self.rows + k - self.numbers.shape[0]))
        if over:
            self.drop(over)
        self.numbers[self.rows : self.rows + k] = src.numbers[:k]
        for key, t in src.texts.items():
            self.texts[key].extend(t[:k])
            t.clear()
        self.rows += k
        src.rows = 0
        return over

    def csv(self, k: int) -> bytes:
        """The first k rows as CSV lines (no header), in logschema column order, full precision."""
        arrays, names = [], []
        for key, first, w, text in self.layout:
            if text:
                arrays.append(pa.array(self.texts[key][:k], pa.string()))
                names.append(key)
                continue
            for j in range(w):
                v = self.numbers[:k, first + j]
                name = self.names[len(names)]
                arrays.append(pa.array(v.astype(np.uint8)) if name in self._flags else pa.array(v))
                names.append(name)
        out = pa.BufferOutputStream()
        pcsv.write_csv(
            pa.Table.from_arrays(arrays, names=names),
            out,
            pcsv.WriteOptions(include_header=False, quoting_style="needed"),
        )
        return out.getvalue().to_pybytes()


class SessionLog(LogReading):
    """The log of one session (thread-safe: the control thread writes rows, anyone may record events or export)."""

    def __init__(self, directory, metadata: dict, n: int):
        self.directory = Path(directory)
        check_sessions_dir(directory)
        stamp = datetime.now(UTC)
        base = stamp.strftime("session-%Y%m%dT%H%M%S")
        path = self.directory / base
        k = 1
        while True:
            try:
                path.mkdir()
                break
            except FileExistsError:
                path = self.directory / f"{base}-{k}"
                k += 1
            except OSError as exc:
                raise LogUnwritable(
                    f"cannot write session logs to {str(self.directory)!r}: {exc.strerror or exc}"
                ) from None
        self.path = path
        self.n = n
        self.schema = arrow_schema(n)
        self.metadata = {
            "started_utc": stamp.isoformat(timespec="seconds"),
            **metadata,
            "units": logschema.units(n),
            "storage": "float32 except time and wall_time (float64), flags (bool), guard (uint8), text (dictionary)",
        }
        self.columns = logschema.csv_names(n)
        self._header = (",".join(self.columns) + "\n").encode()
        self.rows = 0  # rows recorded (on disk or pending)
        self.error: str | None = None
        self.compact_error: str | None = None
        self.dropped = 0  # rows lost because the disk refused them for longer than MAX_PENDING rows
        self._lock = threading.Lock()  # the rows the control thread adds, the events
        self._buf = RowBuffer(n, MAX_PENDING)
        # the writer's side, under its own lock so that a flush never holds up append(): the rows taken from _buf
        # and not yet on disk, the journal file
        self._wlock = threading.Lock()
        self._wbuf = RowBuffer(n, MAX_PENDING)
        self._wbuf.csv(0)  # pyarrow's CSV writer initialises itself on first use (0.2 s): not in the first period
        self._events: list[dict] = []
        self.events_recorded = 0
        self.journal_bytes = 0  # CSV text written to the journals (all parts, before compaction)
        self.events_suppressed = 0
        self._refusal_window, self._refusals = 0.0, 0
        try:
            (path / "meta.json").write_text(json.dumps(self.metadata, indent=1, allow_nan=False))
            self._ev_fd = os.open(path / "events.jsonl", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        except OSError as exc:
            raise LogUnwritable(
                f"cannot write session logs to {str(self.directory)!r}: {exc.strerror or exc}"
            ) from None
        self._part = -1
        self._part_rows = 0
        self._fd = -1
        self._size = 0  # bytes of whole lines in the current part's journal
        self._compact_q: queue.Queue = queue.Queue()
        self._compactor = threading.Thread(target=self._compact_loop, name="ctr-log-compact", daemon=True)
        self._compactor.start()
        try:
            self._new_part()
        except OSError as exc:
            raise LogUnwritable(
                f"cannot write session logs to {str(self.directory)!r}: {exc.strerror or exc}"
            ) from None
        self._last_flush = time.monotonic()
        self._closed = False
        self._stop_writer = threading.Event()
        self._writer = threading.Thread(target=self._writer_loop, name="ctr-log-writer", daemon=True)
        self._writer.start()

    # ------------------------------------------------------------------ files
    def part_path(self, k: int, ext: str) -> Path:
        return self.path / f"part-{k:06d}.{ext}"

    def _new_part(self) -> None:
        """Close the current journal (queued for compaction) and start the next one."""
        if self._fd >= 0:
            os.close(self._fd)
            self._compact_q.put(self._part)
        self._part += 1
        self._part_rows = 0
        self._fd = os.open(self.part_path(self._part, "csv"), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._size = 0
        self._write(self._header)

    def _write(self, data: bytes) -> None:
        """All of ``data`` at the end of the journal, or (OSError) nothing: a partial write is cut back."""
        done = 0
        try:
            while done < len(data):
                done += os.write(self._fd, data[done:])
        except OSError:
            try:  # cut back to the last whole line
                os.ftruncate(self._fd, self._size)
                os.lseek(self._fd, self._size, os.SEEK_SET)
            except OSError:
                pass
            raise
        self._size += done
        self.journal_bytes += done

    # ------------------------------------------------------------------ writing (control thread)
    def append(self, values: dict) -> None:
        """One row: ``values`` maps every logschema column key to its value (scalar, text or array, SI).

        The control thread only copies the numbers into a buffer; the writer thread turns the buffer into CSV
        text (pyarrow, off the interpreter lock) every FLUSH_S."""
        with self._lock:
            if self._closed:
                return
            buf = self._buf
            if buf.rows >= MAX_PENDING:
                buf.drop_oldest()
                self.dropped += 1
            buf.put(values)
            self.rows += 1

    def _writer_loop(self) -> None:
        while not self._stop_writer.wait(FLUSH_S):
            self.flush()

    def _write_pending(self, now: float) -> None:
        """Write the writer's rows to the journal (under ``_wlock``; the control thread goes on adding rows)."""
        self._last_flush = now
        buf = self._wbuf
        while buf.rows:
            room = PART_ROWS - self._part_rows
            take = min(room, buf.rows)
            try:
                if self._fd < 0:
                    self._new_part()
                self._write(buf.csv(take))
            except OSError as exc:
                self.error = f"the session log cannot be written ({exc.strerror or exc}): {self.path}"
                return
            buf.drop(take)
            self._part_rows += take
            if self._part_rows >= PART_ROWS:
                try:
                    self._new_part()
                except OSError as exc:
                    self._fd = -1  # the next flush opens it
                    self.error = f"the session log cannot be written ({exc.strerror or exc}): {self.path}"
                    return
        self.error = None

    def flush(self) -> None:
        """Write every buffered row to the journal now (any thread).  The rows are taken from the control thread's
        buffer in one copy; turning them into CSV and writing them holds only the writer's lock."""
        with self._wlock:
            with self._lock:
                if self._closed:
                    return
                self.dropped += self._wbuf.take(self._buf)
            self._write_pending(time.monotonic())

    def event(self, kind: str, time_s: float, /, **fields) -> dict:
        """Record one event (``kind``: command, refused, snap, resync, preset, ...); values SI, JSON-able."""
        if kind == "refused":
            now = time.monotonic()
            if now - self._refusal_window >= 1.0:
                self._refusal_window, self._refusals = now, 0
            self._refusals += 1
            if self._refusals > REFUSALS_PER_S:
                self.events_suppressed += 1
                return {}
            if self.events_suppressed:
                fields["suppressed_before"] = self.events_suppressed  # refusals not recorded since the last one
                self.events_suppressed = 0
        ev = {"kind": kind, "time_s": float(time_s), "wall_utc": datetime.now(UTC).isoformat(timespec="milliseconds")}
        ev.update(logschema.strict_json(fields))
        ev["kind"] = kind
        line = (json.dumps(ev, allow_nan=False) + "\n").encode()
        with self._lock:
            self._events.append(ev)
            if len(self._events) > MAX_EVENTS_KEPT:
                del self._events[: len(self._events) - MAX_EVENTS_KEPT]
            self.events_recorded += 1
            if not self._closed:
                try:
                    os.write(self._ev_fd, line)
                except OSError as exc:
                    self.error = f"the events log cannot be written ({exc.strerror or exc}): {self.path}"
        return ev

    def events(self) -> list[dict]:
        """Every event recorded (from disk: also those older than the last ``MAX_EVENTS_KEPT``)."""
        if (self.path / "events.jsonl").exists():
            return read_events(self.path)
        with self._lock:
            return list(self._events)

    def recent_events(self, k: int = 20) -> list[dict]:
        with self._lock:
            return self._events[-k:]

    def close(self) -> None:
        self._stop_writer.set()
        if self._writer.is_alive() and threading.current_thread() is not self._writer:
            self._writer.join(10.0)
        with self._wlock:
            with self._lock:
                if self._closed:
                    return
                self.dropped += self._wbuf.take(self._buf)
                self._closed = True  # append() and event() write nothing from here on
            self._write_pending(time.monotonic())
            if self._fd >= 0:
                os.close(self._fd)
                self._fd = -1
                if self._part_rows > 0:
                    self._compact_q.put(self._part)
                else:
                    self.part_path(self._part, "csv").unlink(missing_ok=True)
            os.close(self._ev_fd)
        self._compact_q.put(None)
        self._compactor.join(30.0)

    # ------------------------------------------------------------------ compaction (its own thread)
    def _compact_loop(self) -> None:
        while True:
            k = self._compact_q.get()
            if k is None:
                return
            self._compact(k)

    def _compact(self, k: int) -> None:
        src, dst = self.part_path(k, "csv"), self.part_path(k, "parquet")
        tmp = dst.with_suffix(".parquet.tmp")
        try:
            table = read_journal(src.read_bytes(), self.schema)
            write_parquet(fold_physical(table, self.n), tmp)
            os.replace(tmp, dst)
            src.unlink()
            self.compact_error = None
            pa.default_memory_pool().release_unused()  # hand the part's buffers back to the system
        except OSError as exc:  # the CSV journal stays and is read instead; tried again at the next part
            tmp.unlink(missing_ok=True)
            self.compact_error = f"part {k} stays as CSV ({exc.strerror or exc})"

    # ------------------------------------------------------------------ reading (any thread)
    def _sync(self) -> tuple[int, int]:
        self.flush()
        with self._wlock:
            return self._part, self._size


def session_parts(path) -> list[int]:
    """The part numbers of a session folder, in order."""
    return sorted({int(p.stem.split("-")[1]) for p in Path(path).glob("part-*.*") if p.suffix in (".csv", ".parquet")})


def read_session(
    path, schema: pa.Schema, current: int | None = None, current_size: int | None = None, only=None
) -> pa.Table:
    """The steps of a session folder (or of the parts ``only``): each part from its Parquet file, else from its
    CSV journal (the part being written is read up to ``current_size`` bytes, its whole lines)."""
    path = Path(path)
    parts = session_parts(path) if only is None else list(only)
    n = sum(1 for f in schema if f.name.startswith("q_model_psi"))
    pieces: list = []  # ("pq", [paths]) runs and journal tables, in part order
    for k in parts:
        pqf, csvf = path / f"part-{k:06d}.parquet", path / f"part-{k:06d}.csv"
        if pqf.exists() and not (k == current and csvf.exists()):
            if pieces and pieces[-1][0] == "pq":
                pieces[-1][1].append(pqf)
            else:
                pieces.append(("pq", [pqf]))
            continue
        try:
            with open(csvf, "rb") as f:
                data = f.read(current_size) if k == current and current_size is not None else f.read()
        except FileNotFoundError:  # compacted between the listing and now
            pieces.append(("pq", [pqf]))
            continue
        pieces.append(("csv", read_journal(data, schema)))
    tables = []
    for kind, what in pieces:
        if kind == "csv":
            tables.append(what)
            continue
        try:
            t = pq.ParquetDataset(what).read(use_threads=True)
        except (OSError, pa.ArrowInvalid):  # a damaged part: read the parts one by one, from their journals if need be
            t = pa.concat_tables([_read_part_or_journal(p, schema) for p in what])
            tables.append(t)
            continue
        tables.append(unfold_physical(cast(t, schema), n))
    if not tables:
        return schema.empty_table()
    return pa.concat_tables(tables).unify_dictionaries()


def _read_part_or_journal(pqf: Path, schema: pa.Schema) -> pa.Table:
    try:
        return _read_part(pqf, schema)
    except (OSError, pa.ArrowInvalid):
        return read_journal(pqf.with_suffix(".csv").read_bytes(), schema)


def _read_part(path, schema: pa.Schema) -> pa.Table:
    n = sum(1 for f in schema if f.name.startswith("q_model_psi"))
    return unfold_physical(cast(pq.read_table(path), schema), n)
