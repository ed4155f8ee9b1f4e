"""A session log as an MCAP file (https://mcap.dev), the format Foxglove and the ROS 2 tools open.

Channels (one message per control step on each, log time = simulation time in ns):

- ``/joint_states`` (``ctr_teleop/msg/JointStates``): ψ_L and r of the model and of the physical robot, α, β;
- ``/tip`` (``ctr_teleop/msg/Tip``): target, model and physical tips, both errors, the tip load;
- ``/stability`` (``ctr_teleop/msg/Stability``): S and σ_C of model and physical robot, S*, the mode and snap flags;
- ``/events`` (JSON): every event of the events log (app/live/log.py).

The numeric channels are ROS 2 messages (``ros2msg`` schemas, CDR little-endian) of fixed size, so the message
records of a chunk are built with numpy for all steps at once rather than one Python call per message (an hour
is 2.2 million messages).  The file is chunked (zstd), with message indexes, chunk indexes, statistics and a
summary, as the mcap library's own writer makes it; ``mcap.reader.make_reader`` reads it.
"""

from __future__ import annotations

import json
import struct
import zlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pyarrow as pa
import zstandard

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x06
OP_MESSAGE, OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS = 0x05, 0x07, 0x08, 0x0B
OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0C, 0x0D, 0x0E, 0x0F
CHUNK_ROWS = 4000  # steps per chunk (20 s; about 1.7 MB before compression)
CDR_LE = b"\x00\x01\x00\x00"  # CDR encapsulation header, little-endian


def _s(text: str) -> bytes:
    b = text.encode()
    return struct.pack("<I", len(b)) + b


def _map(items: dict, key_fmt: str = "str", val_fmt: str = "str") -> bytes:
    body = b""
    for k, v in items.items():
        body += _s(k) if key_fmt == "str" else struct.pack("<H", k)
        body += _s(v) if val_fmt == "str" else struct.pack("<Q", v)
    return struct.pack("<I", len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def channels(n: int) -> list[dict]:
    """The numeric channels: topic, schema name, ros2msg text and (field, log columns, unit) of each field."""
    from ctr_core.logschema import COLUMNS

    def names(key):
        return next(c for c in COLUMNS if c.key == key).names(n)

    q_m, q_p = names("q_model"), names("q_physical")
    joints = [
        ("psi_model_rad", q_m[:n]),
        ("r_model_m", q_m[n:]),
        ("psi_physical_rad", q_p[:n]),
        ("r_physical_m", q_p[n:]),
        ("alpha_rad", names("alpha")),
        ("beta_m", names("beta")),
    ]
    tip = [
        ("target_m", names("target")),
        ("tip_model_m", names("tip_model")),
        ("tip_physical_m", names("tip_physical")),
        ("error_model_m", ["error_model"]),
        ("error_physical_m", ["error_physical"]),
        ("tip_force_n", names("tip_force")),
    ]
    stab = [
        ("s_model", ["stability"]),
        ("s_physical", ["stability_physical"]),
        ("sigma_c_model_m_per_n", ["sigma_c"]),
        ("sigma_c_physical_m_per_n", ["sigma_c_physical"]),
        ("s_threshold", ["threshold"]),
        ("alpha_c", ["alpha_c"]),
    ]
    flags = ["stability_aware", "snap", "snapping", "reachable"]
    out = []
    for topic, name, fields, bools in (
        ("/joint_states", "JointStates", joints, []),
        ("/tip", "Tip", tip, []),
        ("/stability", "Stability", stab, flags),
    ):
        lines = [f"float64[{len(c)}] {f}" if len(c) > 1 else f"float64 {f}" for f, c in fields]
        lines += [f"bool {b}" for b in bools]
        out.append(
            {
                "topic": topic,
                "schema": f"ctr_teleop/msg/{name}",
                "text": "\n".join(lines) + "\n",
                "floats": [c for _, cols in fields for c in cols],
                "bools": bools,
            }
        )
    return out


def _payloads(table: pa.Table, ch: dict) -> np.ndarray:
    """(rows, size) uint8: each step's CDR message on this channel."""
    rows = table.num_rows
    nf, nb = len(ch["floats"]), len(ch["bools"])
    dt = np.dtype([("hdr", "V4"), ("f", "<f8", (nf,)), ("b", "u1", (nb,))])
    out = np.zeros(rows, dt)
    out["hdr"] = np.frombuffer(CDR_LE, "V4")[0]
    for i, c in enumerate(ch["floats"]):
        out["f"][:, i] = table.column(c).to_numpy(zero_copy_only=False)
    for i, c in enumerate(ch["bools"]):
        out["b"][:, i] = table.column(c).to_numpy(zero_copy_only=False)
    return out.view(np.uint8).reshape(rows, dt.itemsize)


def _chunk(args) -> tuple[bytes, dict, int, int]:
    """One chunk of steps [a, b): the Chunk record, then its MessageIndex records (offsets relative to it)."""
    times, payloads, a, b = args
    k = b - a
    sizes = [p.shape[1] for p in payloads]
    rec = [1 + 8 + 2 + 4 + 8 + 8 + s for s in sizes]  # one message record per channel
    row = sum(rec)
    buf = np.zeros((k, row), np.uint8)
    t = times[a:b]
    offs = np.cumsum([0] + rec[:-1])
    for c, (p, size, o) in enumerate(zip(payloads, sizes, offs)):
        head = np.zeros(
            k, np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("lt", "<u8"), ("pt", "<u8")])
        )
        head["op"], head["len"], head["ch"] = OP_MESSAGE, 22 + size, c + 1
        head["seq"] = np.arange(a, b, dtype=np.uint32)
        head["lt"] = head["pt"] = t
        buf[:, o : o + 31] = head.view(np.uint8).reshape(k, 31)
        buf[:, o + 31 : o + 31 + size] = p[a:b]
    data = buf.tobytes()
    comp = zstandard.ZstdCompressor(level=3).compress(data)
    start, end = int(t[0]), int(t[-1])
    chunk = _record(
        OP_CHUNK,
        struct.pack("<QQQI", start, end, len(data), zlib.crc32(data))
        + _s("zstd")
        + struct.pack("<Q", len(comp))
        + comp,
    )
    index = {}
    idx = b""
    for c, o in enumerate(offs):
        entries = np.empty((k, 2), "<u8")
        entries[:, 0] = t
        entries[:, 1] = o + np.arange(k, dtype=np.uint64) * row
        index[c + 1] = len(chunk) + len(idx)
        body = struct.pack("<HI", c + 1, entries.nbytes) + entries.tobytes()
        idx += _record(OP_MESSAGE_INDEX, body)
    return chunk + idx, index, len(chunk), len(data)


def write_session(f, table: pa.Table, events: list[dict], metadata: dict, n: int) -> None:
    """Write an MCAP file of a session's steps (``table``: app/live/log.py's schema) and events to ``f``."""
    chans = channels(n)
    times = np.round(table.column("time").to_numpy() * 1e9).astype(np.uint64)
    payloads = [_payloads(table, ch) for ch in chans]
    crc = 0
    pos = 0

    def put(data: bytes) -> None:
        nonlocal crc, pos
        f.write(data)
        crc = zlib.crc32(data, crc)
        pos += len(data)

    put(MAGIC)
    put(_record(OP_HEADER, _s("") + _s("ctr-teleop")))
    schemas, chan_recs = [], []
    for i, ch in enumerate(chans, start=1):
        schemas.append(_record(OP_SCHEMA, struct.pack("<H", i) + _s(ch["schema"]) + _s("ros2msg") + _s(ch["text"])))
        chan_recs.append(_record(OP_CHANNEL, struct.pack("<HH", i, i) + _s(ch["topic"]) + _s("cdr") + _map({})))
    ev_schema = json.dumps({"type": "object", "title": "ctr-teleop event"}).encode()
    ev_id = len(chans) + 1
    schemas.append(
        _record(
            OP_SCHEMA, struct.pack("<H", ev_id) + _s("ctr_teleop/Event") + _s("jsonschema") + _s(ev_schema.decode())
        )
    )
    chan_recs.append(_record(OP_CHANNEL, struct.pack("<HH", ev_id, ev_id) + _s("/events") + _s("json") + _map({})))
    for r in schemas + chan_recs:
        put(r)
    meta_off = pos
    meta_rec = _record(OP_METADATA, _s("ctr_teleop") + _map({"session": json.dumps(metadata, allow_nan=False)}))
    put(meta_rec)

    chunk_indexes = []
    rows = table.num_rows
    pieces = [(times, payloads, a, min(a + CHUNK_ROWS, rows)) for a in range(0, rows, CHUNK_ROWS)]
    with ThreadPoolExecutor(2, thread_name_prefix="ctr-mcap") as pool:
        for (_, _, a, b), (data, index, chunk_len, raw) in zip(pieces, pool.map(_chunk, pieces)):
            start = pos
            put(data)
            offsets = {c: start + o for c, o in index.items()}
            chunk_indexes.append(
                _record(
                    OP_CHUNK_INDEX,
                    struct.pack("<QQQQ", int(times[a]), int(times[b - 1]), start, chunk_len)
                    + _map(offsets, "u16", "u64")
                    + struct.pack("<Q", len(data) - chunk_len)
                    + _s("zstd")
                    + struct.pack("<QQ", chunk_len - (9 + 8 * 3 + 4 + 4 + 4 + 8), raw),
                )
            )
    ev_times = []
    if events:
        msgs = b""
        offs = []
        for seq, ev in enumerate(sorted(events, key=lambda e: e.get("time_s", 0.0))):
            t = int(round(max(0.0, float(ev.get("time_s", 0.0))) * 1e9))
            body = json.dumps(ev, allow_nan=False).encode()
            offs.append((t, len(msgs)))
            msgs += _record(OP_MESSAGE, struct.pack("<HIQQ", ev_id, seq, t, t) + body)
            ev_times.append(t)
        comp = zstandard.ZstdCompressor(level=3).compress(msgs)
        start = pos
        chunk = _record(
            OP_CHUNK,
            struct.pack("<QQQI", min(ev_times), max(ev_times), len(msgs), zlib.crc32(msgs))
            + _s("zstd")
            + struct.pack("<Q", len(comp))
            + comp,
        )
        entries = np.array(offs, "<u8")
        idx = _record(OP_MESSAGE_INDEX, struct.pack("<HI", ev_id, entries.nbytes) + entries.tobytes())
        put(chunk + idx)
        chunk_indexes.append(
            _record(
                OP_CHUNK_INDEX,
                struct.pack("<QQQQ", min(ev_times), max(ev_times), start, len(chunk))
                + _map({ev_id: start + len(chunk)}, "u16", "u64")
                + struct.pack("<Q", len(idx))
                + _s("zstd")
                + struct.pack("<QQ", len(comp), len(msgs)),
            )
        )
    put(_record(OP_DATA_END, struct.pack("<I", crc)))

    # summary: schemas, channels, statistics, metadata index, chunk indexes; then the offsets of each group
    summary_start = pos
    summary_crc = 0
    groups = []

    def group(op: int, records: list[bytes]) -> None:
        nonlocal summary_crc
        start = pos
        for r in records:
            put(r)
            summary_crc = zlib.crc32(r, summary_crc)
        groups.append((op, start, pos - start))

    all_t = [int(times[0]), int(times[-1])] if rows else []
    all_t += ev_times
    counts = {i: rows for i in range(1, len(chans) + 1)}
    counts[ev_id] = len(ev_times)
    stats = struct.pack(
        "<QHIIII QQ".replace(" ", ""),
        rows * len(chans) + len(ev_times),
        len(schemas),
        len(chan_recs),
        0,
        1,
        len(chunk_indexes),
        min(all_t) if all_t else 0,
        max(all_t) if all_t else 0,
    ) + _map(counts, "u16", "u64")
    group(OP_SCHEMA, schemas)
    group(OP_CHANNEL, chan_recs)
    group(OP_STATISTICS, [_record(OP_STATISTICS, stats)])
    group(
        OP_METADATA_INDEX, [_record(OP_METADATA_INDEX, struct.pack("<QQ", meta_off, len(meta_rec)) + _s("ctr_teleop"))]
    )
    group(OP_CHUNK_INDEX, chunk_indexes)
    offset_start = pos
    for op, start, length in groups:
        r = _record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, start, length))
        put(r)
        summary_crc = zlib.crc32(r, summary_crc)
    head = struct.pack("<BQQQ", OP_FOOTER, 8 + 8 + 4, summary_start, offset_start)
    summary_crc = zlib.crc32(head, summary_crc)
    put(head + struct.pack("<I", summary_crc))
    put(MAGIC)
