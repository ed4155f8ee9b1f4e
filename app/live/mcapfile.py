"""A session log as an MCAP file (https://mcap.dev), written with Foxglove's SDK (``foxglove.open_mcap``): the file
opens in Foxglove as the 3D robot of the live bridge (bridge.py), and ROS 2 tools read its numeric channels.

Every message's ``log_time`` is the wall clock (UTC) of its control step (the log's ``wall_time`` column; an event:
its ``wall_utc``); every message carries its simulation time (``time_s``, or the Foxglove message's timestamp).

Channels:

- every control step, as logged (replay reads it back, app/live/replay.py): ``/log/step``, a ROS 2 message
  ``ctr_teleop/msg/Step`` (``ros2msg`` schema, CDR little-endian): ``float64 time_s``, then the joints, target,
  tips, load, S, σ_C, S*, α_C as float32 (the precision the log stores, app/live/log.py) and the mode and snap
  flags (:func:`step_channel`);
- at :data:`SCENE_HZ` of simulation time, the bridge's channels (fgmessages.py) from the recorded step's replayed
  Snapshot (the robot re-solved from its joints): ``/robot`` (``foxglove.SceneUpdate``; with the compliance
  ellipsoid at the 3D view's default force while a compliance mode is on), ``/tf``,
  ``/joint_states`` (``foxglove.JointStates``), ``/stability`` and ``/compliance`` (JSON);
- ``/events``: every event of the events log (JSON).
"""

from __future__ import annotations

import json
from datetime import datetime

import numpy as np
import pyarrow as pa
from foxglove import Channel, Context, Schema, open_mcap
from foxglove.mcap import MCAPWriteOptions

from . import fgmessages as fm
from .scene import ELLIPSOID_N

SCENE_HZ = 10.0  # /robot, /tf, /joint_states, /stability, /compliance per second of simulation time
CDR_LE = b"\x00\x01\x00\x00"  # CDR encapsulation header, little-endian
STEP_TOPIC, STEP_SCHEMA = "/log/step", "ctr_teleop/msg/Step"
# Message indexes (16 bytes per message, uncompressed: 14 % of a file) only spare a reader the decompression of
# a 1 MiB chunk it seeks into; the chunk indexes that Foxglove and the mcap reader seek with stay.
MESSAGE_INDEXES = False


def step_channel(n: int) -> dict:
    """The per-step channel: topic, schema name, ros2msg text, the log columns of its float32 fields, its flags.

    What a step needs and cannot be derived from the rest: the errors (‖target − tip‖), α and β (the joints solved,
    docs/model.md §2.5) are left out; replay re-solves them (app/live/replay.py).  One message per step rather
    than one per topic: an MCAP message costs 31 bytes of header and 16 of index besides its payload."""
    from ctr_core.logschema import COLUMNS

    def names(key):
        return next(c for c in COLUMNS if c.key == key).names(n)

    q_m, q_p = names("q_model"), names("q_physical")
    fields = [
        ("psi_model_rad", q_m[:n]),
        ("r_model_m", q_m[n:]),
        ("psi_physical_rad", q_p[:n]),
        ("r_physical_m", q_p[n:]),
        ("target_m", names("target")),
        ("tip_model_m", names("tip_model")),
        ("tip_physical_m", names("tip_physical")),
        ("tip_force_n", names("tip_force")),
        ("load_at_m", ["load_at"]),
        ("s_model", ["stability"]),
        ("s_physical", ["stability_physical"]),
        ("sigma_c_model_m_per_n", ["sigma_c"]),
        ("sigma_c_physical_m_per_n", ["sigma_c_physical"]),
        ("s_threshold", ["threshold"]),
        ("alpha_c", ["alpha_c"]),
    ]
    bools = ["stability_aware", "snap", "snapping", "reachable"]
    lines = ["float64 time_s"]
    lines += [f"float32[{len(c)}] {f}" if len(c) > 1 else f"float32 {f}" for f, c in fields]
    lines += [f"bool {b}" for b in bools]
    return {
        "topic": STEP_TOPIC,
        "schema": STEP_SCHEMA,
        "text": "\n".join(lines) + "\n",
        "fields": fields,
        "floats": [c for _, cols in fields for c in cols],
        "bools": bools,
    }


def payload_dtype(ch: dict) -> np.dtype:
    """One CDR message of the per-step channel: the encapsulation header, time_s, the float32s, the flags."""
    return np.dtype([("hdr", "V4"), ("t", "<f8"), ("f", "<f4", (len(ch["floats"]),)), ("b", "u1", (len(ch["bools"]),))])


def _payloads(table: pa.Table, ch: dict) -> tuple[bytes, int]:
    """Every step's CDR message, concatenated, and the size of one."""
    dt = payload_dtype(ch)
    out = np.zeros(table.num_rows, dt)
    out["hdr"] = np.frombuffer(CDR_LE, "V4")[0]
    out["t"] = table.column("time").to_numpy()
    for i, c in enumerate(ch["floats"]):
        out["f"][:, i] = table.column(c).to_numpy(zero_copy_only=False)
    for i, c in enumerate(ch["bools"]):
        out["b"][:, i] = table.column(c).to_numpy(zero_copy_only=False)
    return out.tobytes(), dt.itemsize


def wall_ns(table: pa.Table, metadata: dict) -> np.ndarray:
    """(rows,) int64: each step's wall-clock time in ns since the Unix epoch (the ``wall_time`` column; logs
    without it: the session's start plus the simulation time)."""
    t = table.column("time").to_numpy()
    start = metadata.get("started_utc")
    t0 = datetime.fromisoformat(start).timestamp() if start else 0.0
    wall = table.column("wall_time").to_numpy() if "wall_time" in table.column_names else np.full(len(t), np.nan)
    wall = np.where(np.isfinite(wall), wall, t0 + t - (t[0] if len(t) else 0.0))
    return np.round(wall * 1e9).astype(np.int64)


def event_ns(ev: dict, fallback: int) -> int:
    try:
        return int(round(datetime.fromisoformat(ev["wall_utc"]).timestamp() * 1e9))
    except (KeyError, TypeError, ValueError):
        return fallback


def scene_rows(time_s: np.ndarray, hz: float = SCENE_HZ) -> np.ndarray:
    """The steps that get the Foxglove channels: the first, the last, and each first step of a new 1/hz of
    simulation time."""
    if len(time_s) == 0:
        return np.zeros(0, np.int64)
    slot = np.floor(time_s * hz + 1e-9)
    rows = np.flatnonzero(np.r_[True, slot[1:] != slot[:-1]])
    return np.unique(np.r_[rows, len(time_s) - 1])


class _Writer(fm.Channels):
    """The channels of one file on a Context of their own: the Foxglove ones and the per-step channel."""

    def __init__(self, ctx: Context, n: int):
        super().__init__(ctx)
        ch = step_channel(n)
        self.step = Channel(
            ch["topic"],
            schema=Schema(name=ch["schema"], encoding="ros2msg", data=ch["text"].encode()),
            message_encoding="cdr",
            context=ctx,
        )

    def scene(self, snap, t_ns: int) -> None:
        force = ELLIPSOID_N if snap.compliance != "off" else 0.0  # the ellipsoid while σ_C is tuned
        self.robot.log(fm.scene_update(snap, force), log_time=t_ns)
        self.log_state(snap, log_time=t_ns)


def write_session(f, table: pa.Table, events: list[dict], metadata: dict, n: int, scene_hz: float = SCENE_HZ) -> None:
    """Write an MCAP file of a session's steps (``table``: app/live/log.py's schema) and events to ``f`` (a file
    object with write, seek and flush)."""
    ctx = Context()
    w = _Writer(ctx, n)
    rows = table.num_rows
    wall = wall_ns(table, metadata)
    data, size = _payloads(table, step_channel(n))
    frames = set(scene_rows(table.column("time").to_numpy(), scene_hz).tolist()) if scene_hz > 0 else set()
    replay = _replay(table, metadata, events) if frames else None
    evs = sorted(((event_ns(e, int(wall[0]) if rows else 0), i, e) for i, e in enumerate(events)), key=lambda x: x[:2])
    e = 0
    options = MCAPWriteOptions(profile="", emit_message_indexes=MESSAGE_INDEXES)
    with open_mcap(f, context=ctx, writer_options=options) as mcap:
        mcap.write_metadata("ctr_teleop", {"session": json.dumps(metadata, allow_nan=False)})
        for k in range(rows):
            t = int(wall[k])
            while e < len(evs) and evs[e][0] <= t:
                w.events.log(fm.dumps(evs[e][2]), log_time=evs[e][0])
                e += 1
            w.step.log(data[k * size : (k + 1) * size], log_time=t)
            if k in frames:
                w.scene(replay.snapshot_at(k), t)
        for t, _, ev in evs[e:]:
            w.events.log(fm.dumps(ev), log_time=t)


def _replay(table: pa.Table, metadata: dict, events: list[dict]):
    """The recorded steps as a ReplaySession (the robot re-solved at a step from its joints)."""
    from .replay import ReplaySession, _table_log

    return ReplaySession(_table_log(table, metadata, events), "mcap")
