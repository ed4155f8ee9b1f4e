"""One log schema for a control step, shared by ``simulate`` (log.csv) and the live session (sessions/*.csv).

Each :class:`Column` has a key (the name of ``SimResult.log``'s array), a width (1, 3, N or 2N), a unit and a
meaning.  In a CSV file a column of width > 1 becomes several named by element: ``_x _y _z`` for a 3-vector,
``_psi1 … _psiN _r1 … _rN`` for joints, ``_1 … _N`` per tube.  A file starts with ``# key: <json>`` metadata lines
(``units`` maps every CSV column to its unit), then the header, then one row per step.  SI units throughout.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "strict_json",
    "Column",
    "COLUMNS",
    "csv_names",
    "units",
    "flatten",
    "format_row",
    "header_lines",
    "write_csv",
    "read_csv",
]


@dataclass(frozen=True)
class Column:
    key: str
    width: str  # "1", "3", "N" or "2N"
    unit: str
    meaning: str
    text: bool = False  # a short text value (only the live session fills it; simulate writes its constant)

    def size(self, n: int) -> int:
        return {"1": 1, "3": 3, "N": n, "2N": 2 * n}[self.width]

    def names(self, n: int) -> list[str]:
        if self.width == "1":
            return [self.key]
        if self.width == "3":
            return [f"{self.key}_{a}" for a in "xyz"]
        if self.width == "N":
            return [f"{self.key}_{i + 1}" for i in range(n)]
        return [f"{self.key}_psi{i + 1}" for i in range(n)] + [f"{self.key}_r{i + 1}" for i in range(n)]

    def units(self, n: int) -> list[str]:
        if self.width == "2N" and self.unit == "rad|m":
            return ["rad"] * n + ["m"] * n
        return [self.unit] * self.size(n)


COLUMNS = (
    Column("time", "1", "s", "simulation time t_k = k·dt"),
    Column("wall_time", "1", "s", "wall-clock time the control step started, seconds since the Unix epoch (UTC)"),
    Column("target", "3", "m", "tip target, base frame"),
    Column("q_model", "2N", "rad|m", "model joints [ψ_1L … ψ_NL, r_1 … r_N] at t_k"),
    Column("q_physical", "2N", "rad|m", "physical robot's joints (its own ψ_L after a snap; same r)"),
    Column("alpha", "N", "rad", "actuator angles α (the command, docs/model.md §2.5)"),
    Column("beta", "N", "m", "actuator positions β"),
    Column("tip_model", "3", "m", "model tip"),
    Column("tip_physical", "3", "m", "physical robot's tip (under the tip load, if any: the loaded equilibrium)"),
    Column("tip_force", "3", "N", "load on the physical robot, base frame (0: none; the model is unloaded)"),
    Column("load_at", "1", "m", "arc length back from the tip at which tip_force acts (0: on the tip)"),
    Column("error_model", "1", "m", "‖target − model tip‖"),
    Column("error_physical", "1", "m", "‖target − physical tip‖"),
    Column("stability", "1", "1", "S of the model (raw det A)"),
    Column("stability_physical", "1", "1", "S of the physical robot"),
    Column("sigma_c", "1", "m/N", "σ_C of the model"),
    Column("sigma_c_physical", "1", "m/N", "σ_C of the physical robot (above 200 Hz: solved every 5 ms)"),
    Column("phi_rotation", "1", "1", "φ_s over ψ_L (eq 24)"),
    Column("phi_translation", "1", "1", "φ_s over r (eq 24)"),
    Column("norm_qdot_r", "1", "SI", "‖q̇_r‖, tracking part of q̇ (eq 23)"),
    Column("norm_qdot_s", "1", "SI", "‖q̇_s‖, stability part of q̇ (eq 23)"),
    Column("w_s", "1", "1", "W_S (eq 15)"),
    Column("w_s_capped", "1", "bool", "W_S at its cap"),
    Column("stability_aware", "1", "bool", "instability avoidance on"),
    Column("alpha_c", "1", "1", "α_C applied (0 with compliance off; > 0 maximise, < 0 minimise)"),
    Column("priority", "1", "bool", "1: tracking first, σ_C tuned in its null space (controller/priority.py); 0: eq 6"),
    Column(
        "compliance_hold",
        "1",
        "code",
        "what stops σ_C tuning with priority on: 0 tuning (or off), 1 a joint limit, 2 S*, 3 no direction improves it",
    ),
    Column("threshold", "1", "1", "S*"),
    Column("trajectory", "1", "text", "trajectory being played back (empty: free teleoperation)", text=True),
    Column("preset", "1", "text", "tube set (a preset change is an event, the log goes on)", text=True),
    Column("clamped", "1", "bool", "r clamped at a joint limit this step"),
    Column("snap", "1", "bool", "the physical robot snapped at this step"),
    Column("snapping", "1", "bool", "a snap in transit (landing search running)"),
    Column(
        "guard",
        "1",
        "bits",
        "step-guard flags (controller/guard.py: 1 rate-limited, 2 shortened, 4 held, "
        "8 overshoot cut, 16 non-finite rate, 32 clamped, 64 planning or following a way out of a trap)",
    ),
    Column("reachable", "1", "bool", "the target is judged reachable (controller/reach.py)"),
    Column("out_of_reach", "1", "m", "remaining error when out of reach, else 0"),
    Column(
        "clearance",
        "1",
        "m",
        "tubes-to-scene-mesh clearance (negative: penetration; NaN: no scene), the newest off-thread value",
    ),
    Column("step_time", "1", "s", "wall time of the control step"),
)


def csv_names(n: int) -> list[str]:
    return [name for c in COLUMNS for name in c.names(n)]


def units(n: int) -> dict[str, str]:
    """CSV column name → unit."""
    return {name: u for c in COLUMNS for name, u in zip(c.names(n), c.units(n))}


def flatten(values: dict, n: int) -> list:
    """One step's values (key → scalar, text or array) as a flat CSV row in schema order."""
    row = []
    for c in COLUMNS:
        v = values[c.key]
        if c.size(n) == 1:
            row.append(v)
        else:
            row.extend(np.asarray(v, dtype=np.float64).ravel().tolist())
    return row


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    f = float(v)
    if not math.isfinite(f):
        return "nan" if math.isnan(f) else repr(f)
    return str(int(f)) if f == int(f) and abs(f) < 1e15 else repr(f)


def format_row(row) -> str:
    return ",".join(_fmt(v) for v in row) + "\n"


def header_lines(metadata: dict, n: int) -> str:
    """The metadata comment lines (with the per-column units) and the header row."""
    meta = {**metadata, "units": units(n)}
    lines = [f"# {key}: {json.dumps(value)}\n" for key, value in meta.items()]
    return "".join(lines) + ",".join(csv_names(n)) + "\n"


def write_csv(path, log: dict, metadata: dict, text: dict | None = None) -> None:
    """A whole log (key → array, as SimResult.log) to ``path``; ``text`` gives constants for text columns."""
    n = log["alpha"].shape[1]
    k = len(log["time"])
    text = text or {}
    with open(path, "w", encoding="utf-8", newline="") as f:
        f.write(header_lines(metadata, n))
        for i in range(k):
            f.write(
                format_row(flatten({c.key: (text.get(c.key, "") if c.text else log[c.key][i]) for c in COLUMNS}, n))
            )


def read_csv(data: bytes) -> tuple[dict, list[str], np.ndarray]:
    """Parse a log file back into (metadata, column names, rows as floats; text columns as NaN).  A last line
    cut short (a ``kill -9`` mid-write) is skipped."""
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
            if len(parts) != len(cols):
                continue
            rows.append([_float_or_nan(x) for x in parts])
    return meta, cols, np.array(rows, dtype=float).reshape(len(rows), len(cols))


def _float_or_nan(x: str) -> float:
    try:
        return float(x)
    except ValueError:
        return math.nan


def strict_json(v):
    """``v`` as plain JSON values: NaN and infinities as None (JSON has no NaN), numpy numbers and arrays as Python
    ones, tuples as lists; anything else that JSON cannot hold as its repr."""
    if isinstance(v, dict):
        return {str(k): strict_json(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [strict_json(x) for x in v]
    if isinstance(v, np.ndarray):
        return strict_json(v.tolist())
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        return float(v) if np.isfinite(v) else None
    if v is None or isinstance(v, str):
        return v
    return repr(v)
