"""SessionLog: one row per control step, written through to ``<sessions>/<id>.csv`` as the session runs.

The file starts with ``# key: value`` metadata lines (tube set, gains, limits, version, start time), then a header
row, then one row per step.  Rows go to the operating system at least every ``FLUSH_S`` seconds, so a ``kill -9``
loses at most that much; :meth:`close` flushes the rest.  Exports read the file back, so they hold every step
that has been recorded (memory does not grow with session length).
"""

from __future__ import annotations

import io
import json
import math
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

FLUSH_S = 0.25


def columns(n: int) -> list[str]:
    """CSV column names (SI units unless the name says otherwise)."""
    cols = ["time_s"]
    cols += [f"q_model_{k}" for k in range(2 * n)] + [f"q_physical_{k}" for k in range(2 * n)]
    cols += [f"alpha_{i}" for i in range(n)] + [f"beta_{i}" for i in range(n)]
    cols += [f"target_{a}" for a in "xyz"] + [f"tip_model_{a}" for a in "xyz"] + [f"tip_physical_{a}" for a in "xyz"]
    cols += ["error_model", "error_physical", "stability", "stability_physical", "sigma_c", "phi_rotation",
             "phi_translation", "stability_aware", "compliance", "threshold", "trajectory", "snap", "reachable",
             "out_of_reach_m", "snapping", "guard_flags", "step_time_s"]
    return cols


class SessionLog:
    """Append-only CSV log of one session (thread-safe: the control thread writes, anyone may export)."""

    def __init__(self, directory, metadata: dict, n: int):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        stamp = datetime.now(timezone.utc)
        self.metadata = {"started_utc": stamp.isoformat(timespec="seconds"), **metadata}
        base = stamp.strftime("session-%Y%m%dT%H%M%S")
        path = self.directory / f"{base}.csv"
        k = 1
        while path.exists():
            path = self.directory / f"{base}-{k}.csv"
            k += 1
        self.path = path
        self.columns = columns(n)
        self.rows = 0
        self._lock = threading.Lock()
        self._f = open(path, "w", encoding="utf-8", newline="")
        for key, value in self.metadata.items():
            self._f.write(f"# {key}: {json.dumps(value)}\n")
        self._f.write(",".join(self.columns) + "\n")
        self._f.flush()
        self._last_flush = time.monotonic()
        self._closed = False

    def append(self, values) -> None:
        """One row (len(columns) numbers or short strings)."""
        line = ",".join(_fmt(v) for v in values) + "\n"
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
                if line.startswith("#") or line.startswith("time_s"):
                    continue
                rows.append([_parse(v) for v in line.rstrip("\n").split(",")])
        return json.dumps({"metadata": self.metadata, "columns": self.columns, "rows": rows}).encode()


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    f = float(v)
    if not math.isfinite(f):
        return "nan" if math.isnan(f) else repr(f)
    return str(int(f)) if f == int(f) and abs(f) < 1e15 else repr(f)


def _parse(v: str):
    try:
        f = float(v)
    except ValueError:
        return v
    return None if math.isnan(f) else f


def read_csv(data: bytes) -> tuple[dict, list[str], np.ndarray]:
    """Parse an exported CSV back into (metadata, columns, rows as floats; text columns as NaN)."""
    meta, cols, rows = {}, [], []
    for line in io.StringIO(data.decode()):
        line = line.rstrip("\n")
        if line.startswith("# "):
            key, _, value = line[2:].partition(": ")
            meta[key] = json.loads(value)
        elif not cols:
            cols = line.split(",")
        elif line:
            parts = line.split(",")
            if len(parts) != len(cols):  # a last line cut short by a kill -9
                continue
            rows.append([float(x) if _isnum(x) else math.nan for x in parts])
    return meta, cols, np.array(rows, dtype=float).reshape(len(rows), len(cols))


def _isnum(x: str) -> bool:
    try:
        float(x)
        return True
    except ValueError:
        return False
