"""SessionLog: one row per control step, written through to ``<sessions>/<id>.csv`` as the session runs.

The file follows ctr_core/logschema.py (the same schema as ``simulate``'s log.csv): ``# key: value`` metadata lines
(tube set, gains, limits, version, start time, units), then a header row, then one row per step.  Rows go to the operating system at least every ``FLUSH_S`` seconds, so a ``kill -9``
loses at most that much; :meth:`close` flushes the rest.  Exports read the file back, so they hold every step
that has been recorded (memory does not grow with session length).
"""

from __future__ import annotations

import json
import math
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

from ctr_core import logschema

FLUSH_S = 0.25


class SessionLog:
    """Append-only CSV log of one session (thread-safe: the control thread writes, anyone may export)."""

    def __init__(self, directory, metadata: dict, n: int):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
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
        self.rows = 0
        self._lock = threading.Lock()
        self._f = open(path, "w", encoding="utf-8", newline="")
        self._f.write(logschema.header_lines(self.metadata, n))
        self._f.flush()
        self._last_flush = time.monotonic()
        self._closed = False

    def append(self, values) -> None:
        """One row (len(columns) numbers or short strings)."""
        line = logschema.format_row(values)
        with self._lock:
            if self._closed:
                return
            self._f.write(line)
            self.rows += 1
            now = time.monotonic()
            if now - self._last_flush >= FLUSH_S:
                self._f.flush()
                self._last_flush = now

    def flush(self) -> None:
        with self._lock:
            if not self._closed:
                self._f.flush()
                self._last_flush = time.monotonic()

    def close(self) -> None:
        with self._lock:
            if not self._closed:
                self._f.flush()
                self._f.close()
                self._closed = True

    def csv_bytes(self) -> bytes:
        """The whole log as written (metadata comment lines, header, rows)."""
        self.flush()
        return self.path.read_bytes()

    def json_bytes(self) -> bytes:
        """{"metadata": {...}, "columns": [...], "rows": [[...], ...]} of every recorded step."""
        self.flush()
        rows = []
        with open(self.path, encoding="utf-8") as f:
            for line in f:
                if line.startswith("#") or line.startswith(self.columns[0] + ","):
                    continue
                rows.append([_parse(v) for v in line.rstrip("\n").split(",")])
        return json.dumps({"metadata": self.metadata, "columns": self.columns, "rows": rows}).encode()


def _parse(v: str):
    try:
        f = float(v)
    except ValueError:
        return v
    return None if math.isnan(f) else f
