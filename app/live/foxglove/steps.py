"""The per-step message of an MCAP export, ``/log/step`` (``ctr_teleop/msg/Step``, ROS 2 ``ros2msg``, CDR
little-endian): its schema, the log columns of its fields, and its payloads.  The writer (mcapfile.py) and replay
(app/live/replay/reading.py) share it.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

CDR_LE = b"\x00\x01\x00\x00"  # CDR encapsulation header, little-endian
STEP_TOPIC, STEP_SCHEMA = "/log/step", "ctr_teleop/msg/Step"


def step_channel(n: int) -> dict:
    """The per-step channel: topic, schema name, ros2msg text, the log columns of its float32 fields, its flags.

    What a step needs and cannot be derived from the rest: the errors (‖target − tip‖), α and β (the joints solved,
    docs/model.md §2.5) are left out; replay re-solves them (app/live/replay/session.py).  One message per step rather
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


def step_payloads(table: pa.Table, ch: dict) -> tuple[bytes, int]:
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
