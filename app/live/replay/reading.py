"""Reading a saved session log back for replay: every format the app writes, as one :class:`ReplayLog`.

FILE is anything the app writes: a session folder (``sessions/session-…``), or an export ``log.parquet``,
``log.csv``, ``log.json`` or ``log.mcap``; :func:`read_log` turns each into the rows in the log schema of
ctr_core/logschema.py, the session's metadata and its events where the format has them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ctr_core import logschema

FORMATS = ("session folder", ".parquet", ".csv", ".json", ".mcap")


class ReplayError(ValueError):
    """A file that cannot be replayed, with one line saying why."""


@dataclass
class ReplayLog:
    meta: dict
    n: int
    columns: dict  # key → (T,) or (T, width) float64 arrays, keys of ctr_core.logschema.COLUMNS
    presets: list | None = None  # the preset of each row (None: the format keeps no text)
    events: list = field(default_factory=list)

    @property
    def time(self) -> np.ndarray:
        return self.columns["time"]

    def __len__(self) -> int:
        return len(self.time)


def _from_flat(flat: dict, meta: dict) -> dict:
    """Column arrays by schema key from flat CSV-style names (``q_model_psi1`` …)."""
    n = len(meta["tubes"])
    out = {}
    for c in logschema.COLUMNS:
        if c.text:
            continue
        names = c.names(n)
        if not all(nm in flat for nm in names):
            continue
        cols = [np.asarray(flat[nm], dtype=np.float64) for nm in names]
        out[c.key] = cols[0] if len(cols) == 1 else np.column_stack(cols)
    return out


def read_log(path) -> ReplayLog:
    """The log at ``path`` (any format the app writes); ReplayError if it cannot be read."""
    p = Path(path)
    if not p.exists():
        raise ReplayError(f"{p}: no such file or folder")
    try:
        if p.is_dir():
            return _read_folder(p)
        ext = p.suffix.lower()
        reader = {".parquet": _read_parquet, ".csv": _read_csv, ".json": _read_json, ".mcap": _read_mcap}.get(ext)
        if reader is None:
            raise ReplayError(f"{p.name}: not a session log ({', '.join(FORMATS)})")
        log = reader(p)
    except ReplayError:
        raise
    except Exception as exc:  # every reader's failure is one line naming the file
        raise ReplayError(f"{p.name}: cannot be read as a session log ({type(exc).__name__}: {exc})") from None
    if len(log) == 0:
        raise ReplayError(f"{p.name}: holds no control steps")
    for key in ("time", "q_physical", "q_model", "tip_physical", "target"):
        if key not in log.columns:
            raise ReplayError(f"{p.name}: has no {key} column")
    return log


def table_log(table, meta: dict, events=()) -> ReplayLog:
    flat = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    pre = None
    if "preset" in table.column_names:
        pre = [str(v) for v in table.column("preset").to_pylist()]
    return ReplayLog(meta, len(meta["tubes"]), _from_flat(flat, meta), pre, list(events))


def _read_folder(p: Path) -> ReplayLog:
    from app.live.control.log import arrow_schema, read_session

    meta_path = p / "meta.json"
    if not meta_path.exists():
        raise ReplayError(f"{p}: not a session folder (no meta.json)")
    meta = json.loads(meta_path.read_text())
    table = read_session(p, arrow_schema(len(meta["tubes"])))
    events = []
    ev = p / "events.jsonl"
    if ev.exists():
        for line in ev.read_text(encoding="utf-8").splitlines():
            try:
                events.append(json.loads(line))
            except json.JSONDecodeError:
                pass  # a torn last line (kill -9)
    return table_log(table, meta, events)


def _read_parquet(p: Path) -> ReplayLog:
    import pyarrow.parquet as pq

    table = pq.read_table(p)
    raw = (table.schema.metadata or {}).get(b"ctr_teleop")
    if raw is None:
        raise ReplayError(f"{p.name}: a Parquet file without ctr-teleop's metadata")
    return table_log(table, json.loads(raw))


def _read_csv(p: Path) -> ReplayLog:
    meta, names, rows = logschema.read_csv(p.read_bytes())
    if "tubes" not in meta:
        raise ReplayError(f"{p.name}: a CSV file without the tubes in its metadata lines")
    flat = {nm: rows[:, i] for i, nm in enumerate(names)}
    return ReplayLog(meta, len(meta["tubes"]), _from_flat(flat, meta), None)


def _read_json(p: Path) -> ReplayLog:
    doc = json.loads(p.read_bytes())
    meta, data = doc["metadata"], doc["data"]
    flat = {
        k: np.array([np.nan if v is None else v for v in vals], dtype=np.float64)
        for k, vals in data.items()
        if k not in ("preset", "trajectory")
    }
    pre = [str(v) for v in data["preset"]] if "preset" in data else None
    return ReplayLog(meta, len(meta["tubes"]), _from_flat(flat, meta), pre)


def _read_mcap(p: Path) -> ReplayLog:
    """An MCAP export (app/live/foxglove/mcapfile.py): its ``/log/step`` messages, one per recorded step.  The errors are
    derived from the target and the tips; α and β are re-solved by the snapshot."""
    from mcap.reader import make_reader

    from app.live.foxglove.steps import STEP_SCHEMA, payload_dtype, step_channel

    with open(p, "rb") as f:
        reader = make_reader(f)
        meta = None
        for m in reader.iter_metadata():
            if m.name == "ctr_teleop":
                meta = json.loads(m.metadata["session"])
        if meta is None:
            raise ReplayError(f"{p.name}: an MCAP file without ctr-teleop's metadata")
        n = len(meta["tubes"])
        ch = step_channel(n)
        dt = payload_dtype(ch)
        payloads, times, events, text = [], [], [], None
        for schema, channel, message in reader.iter_messages():
            if schema is not None and schema.name == STEP_SCHEMA:
                payloads.append(message.data[: dt.itemsize])
                times.append(message.log_time)
                text = schema.data.decode()
            elif channel.topic == "/events":
                events.append(json.loads(message.data))
    if payloads and text != ch["text"]:
        raise ReplayError(f"{p.name}: its {STEP_SCHEMA} is not this version's (re-export it from the session folder)")
    rec = np.frombuffer(b"".join(payloads), dt)
    flat = {"time": rec["t"].astype(np.float64), "wall_time": np.asarray(times, dtype=np.float64) * 1e-9}
    for i, nm in enumerate(ch["floats"]):
        flat[nm] = rec["f"][:, i].astype(np.float64)
    for i, nm in enumerate(ch["bools"]):
        flat[nm] = rec["b"][:, i].astype(np.float64)
    for which in ("model", "physical"):
        d = np.column_stack([flat["target_" + a] - flat[f"tip_{which}_{a}"] for a in "xyz"]) if len(rec) else None
        flat[f"error_{which}"] = np.linalg.norm(d, axis=1) if d is not None else np.zeros(0)
    return ReplayLog(meta, n, _from_flat(flat, meta), None, events)
