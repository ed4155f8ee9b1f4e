"""SessionLog: one row per control step, written through to ``<sessions>/<id>.csv`` as the session runs.

The file follows ctr_core/logschema.py (the same schema as ``simulate``'s log.csv): ``# key: value`` metadata lines
(tube set, gains, limits, version, start time, units), then a header row, then one row per step.  Rows go to the
operating system at least every ``FLUSH_S`` seconds, so a ``kill -9`` loses at most that much; :meth:`close`
flushes the rest.  Exports stream the file back from disk, so they hold every step that has been recorded (memory
does not grow with session length, and no export holds the interpreter for long).

A write that fails (a full disk, a removed folder) never leaves a torn line: the file is cut back to its last
whole row, the unwritten rows stay in memory (up to ``MAX_PENDING``) and :attr:`error` says why; every later flush
tries again, and the error clears once the rows are on disk.  The control loop holds the robot meanwhile.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

from ctr_core import logschema

FLUSH_S = 0.25
MAX_PENDING = 4000  # rows kept in memory while the disk refuses them (20 s of steps)
CHUNK_ROWS = 50  # rows per piece of a JSON export (json.dumps holds the interpreter: keep each piece short)


class LogUnwritable(OSError):
    """The sessions folder cannot take a log (not a folder, read-only, full)."""


def check_sessions_dir(directory) -> None:
    """Make the sessions folder if needed and check that logs can be written there, or LogUnwritable."""
    d = Path(directory)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LogUnwritable(f"cannot use {str(d)!r} for session logs: {exc.strerror or exc}") from None
    if not d.is_dir():
        raise LogUnwritable(f"cannot use {str(d)!r} for session logs: it is not a folder")
    if not os.access(d, os.W_OK | os.X_OK):
        raise LogUnwritable(f"cannot write session logs to {str(d)!r}: permission denied (read-only?)")


class SessionLog:
    """Append-only CSV log of one session (thread-safe: the control thread writes, anyone may export)."""

    def __init__(self, directory, metadata: dict, n: int):
        self.directory = Path(directory)
        check_sessions_dir(directory)
        stamp = datetime.now(UTC)
        self.metadata = {"started_utc": stamp.isoformat(timespec="seconds"), **metadata, "units": logschema.units(n)}
        base = stamp.strftime("session-%Y%m%dT%H%M%S")
        path = self.directory / f"{base}.csv"
        k = 1
        while path.exists():
            path = self.directory / f"{base}-{k}.csv"
            k += 1
        self.path = path
        self.columns = logschema.csv_names(n)
        self.rows = 0  # rows recorded (on disk or pending)
        self.error: str | None = None
        self.dropped = 0  # rows lost because the disk refused them for longer than MAX_PENDING rows
        self._lock = threading.Lock()
        self._pending: list[str] = []
        header = logschema.header_lines(self.metadata, n).encode()
        try:
            self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except OSError as exc:
            raise LogUnwritable(
                f"cannot write session logs to {str(self.directory)!r}: {exc.strerror or exc}"
            ) from None
        self._size = 0  # bytes of whole lines on disk
        try:
            self._write(header)
        except OSError as exc:
            os.close(self._fd)
            path.unlink(missing_ok=True)
            raise LogUnwritable(
                f"cannot write session logs to {str(self.directory)!r}: {exc.strerror or exc}"
            ) from None
        self._header_size = self._size
        self._last_flush = time.monotonic()
        self._closed = False

    # ------------------------------------------------------------------ writing (control thread)
    def _write(self, data: bytes) -> None:
        """All of ``data`` at the end of the file, or (OSError) nothing: a partial write is cut back."""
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

    def append(self, values) -> None:
        """One row (len(columns) numbers or short strings)."""
        line = logschema.format_row(values)
        with self._lock:
            if self._closed:
                return
            if len(self._pending) >= MAX_PENDING:
                self._pending.pop(0)
                self.dropped += 1
            self._pending.append(line)
            self.rows += 1
            now = time.monotonic()
            if now - self._last_flush >= FLUSH_S:
                self._flush_locked(now)

    def _flush_locked(self, now: float) -> None:
        self._last_flush = now
        if not self._pending:
            return
        data = "".join(self._pending).encode()
        try:
            self._write(data)
        except OSError as exc:
            self.error = f"the session log cannot be written ({exc.strerror or exc}): {self.path}"
            return
        self._pending.clear()
        self.error = None

    def flush(self) -> None:
        with self._lock:
            if not self._closed:
                self._flush_locked(time.monotonic())

    def close(self) -> None:
        with self._lock:
            if not self._closed:
                self._flush_locked(time.monotonic())
                os.close(self._fd)
                self._closed = True

    # ------------------------------------------------------------------ reading (any thread)
    def _snapshot_size(self) -> int:
        self.flush()
        with self._lock:
            return self._size

    def iter_csv(self, chunk: int = 1 << 16):
        """The file as written up to now (whole lines only), in pieces of ``chunk`` bytes."""
        size = self._snapshot_size()
        with open(self.path, "rb") as f:
            left = size
            while left > 0:
                piece = f.read(min(chunk, left))
                if not piece:
                    break
                left -= len(piece)
                yield piece

    def iter_json(self):
        """``{"metadata": {...}, "columns": [...], "rows": [[...], ...]}`` of every recorded step, in pieces of
        ``CHUNK_ROWS`` rows (missing values as null)."""
        size = self._snapshot_size()
        head = json.dumps({"metadata": self.metadata, "columns": self.columns})
        yield (head[:-1] + ', "rows": [').encode()
        first = True
        batch: list = []
        with open(self.path, encoding="utf-8") as f:
            f.seek(self._header_size)
            left = size - self._header_size
            for line in f:
                left -= len(line.encode())
                if left < 0:
                    break
                batch.append([_parse(v) for v in line.rstrip("\n").split(",")])
                if len(batch) >= CHUNK_ROWS:
                    yield _rows(batch, first)
                    first, batch = False, []
        if batch:
            yield _rows(batch, first)
        yield b"]}"

    def csv_bytes(self) -> bytes:
        """The whole log as written (metadata comment lines, header, rows)."""
        return b"".join(self.iter_csv())

    def json_bytes(self) -> bytes:
        """{"metadata": {...}, "columns": [...], "rows": [[...], ...]} of every recorded step."""
        return b"".join(self.iter_json())


def _rows(batch: list, first: bool) -> bytes:
    text = json.dumps(batch, allow_nan=False)[1:-1]
    return (text if first else "," + text).encode()


def _parse(v: str):
    try:
        f = float(v)
    except ValueError:
        return v
    return None if math.isnan(f) or math.isinf(f) else f
