"""A session log as an MCAP file (https://mcap.dev), written with Foxglove's SDK (``foxglove.open_mcap``): the file
opens in Foxglove as the 3D robot of the live bridge (bridge.py), and ROS 2 tools read its numeric channels.

Every message's ``log_time`` is the wall clock (UTC) of its control step (the log's ``wall_time`` column; an event:
its ``wall_utc``); every message carries its simulation time (``time_s``, or the Foxglove message's timestamp).

Channels:

- every control step, as logged (replay reads it back, app/live/replay/reading.py): ``/log/step``, a ROS 2 message
  ``ctr_teleop/msg/Step`` (``ros2msg`` schema, CDR little-endian): ``float64 time_s``, then the joints, target,
  tips, load, S, σ_C, S*, α_C as float32 (the precision the log stores, app/live/control/log.py) and the mode and snap
  flags (app/live/foxglove/steps.py);
- at :data:`SCENE_HZ` of simulation time, the bridge's channels (messages.py) from the recorded step's replayed
  Snapshot (the robot re-solved from its joints): ``/robot`` (``foxglove.SceneUpdate``; with the compliance
  ellipsoid at the 3D view's default force while a compliance mode is on), ``/tf``,
  ``/joint_states`` (``foxglove.JointStates``), ``/stability`` and ``/compliance`` (JSON);
- ``/events``: every event of the events log (JSON).
"""

from __future__ import annotations

import io
import json
from datetime import datetime

import numpy as np
import pyarrow as pa
from foxglove import Channel, Context, Schema, open_mcap
from foxglove.mcap import MCAPWriteOptions

from app.live.foxglove import messages as fm
from app.live.foxglove.steps import step_channel, step_payloads
from app.live.view.drawing import ELLIPSOID_N

SCENE_HZ = 10.0  # /robot, /tf, /joint_states, /stability, /compliance per second of simulation time
# Message indexes (16 bytes per message, uncompressed: 14 % of a file) only spare a reader the decompression of
# a 1 MiB chunk it seeks into; the chunk indexes that Foxglove and the mcap reader seek with stay.
MESSAGE_INDEXES = False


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
    """Write an MCAP file of a session's steps (``table``: app/live/control/log.py's schema) and events to ``f`` (a file
    object with write, seek and flush)."""
    ctx = Context()
    w = _Writer(ctx, n)
    rows = table.num_rows
    wall = wall_ns(table, metadata)
    data, size = step_payloads(table, step_channel(n))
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
    from app.live.replay.reading import table_log
    from app.live.replay.session import ReplaySession

    return ReplaySession(table_log(table, metadata, events), "mcap")


def mcap_bytes(log) -> bytes:
    """The MCAP export of a session log (app/live/control/log.py ``LogReading``): its steps and events."""
    out = io.BytesIO()
    write_session(out, log.table(), log.events(), log.metadata, log.n)
    pa.default_memory_pool().release_unused()
    return out.getvalue()
