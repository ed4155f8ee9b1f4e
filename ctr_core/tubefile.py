"""Tube sets as files: a TOML or JSON description of a robot, innermost tube first, units in the key names.

    name = "lab robot A"
    [[tube]]
    outer_diameter_mm = 1.1
    inner_diameter_mm = 1.0
    length_mm = 150
    straight_length_mm = 100
    curvature_per_m = 30
    youngs_modulus_gpa = 50     # optional, default 50 GPa (paper §3.1)
    poisson_ratio = 0.33        # optional, default 0.33
    r_min_mm = 1
    r_max_mm = 40

JSON: ``{"name": ..., "tube": [{...}, ...]}`` with the same keys.  2 to 6 tubes.  :func:`parse` and :func:`load`
return ``(TubeSet, JointLimits)`` in SI units, or raise :class:`TubeFileError` with one line that names the tube
and the field.  :func:`dumps` writes the TOML back.  The shipped presets are such files (``ctr_core/tubesets/``).
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

from .joints import JointLimits
from .tubes import TUBE_RANGES, Tube, TubeSet

__all__ = ["TubeFileError", "parse", "load", "dumps", "to_dict", "from_dict", "MIN_TUBES", "MAX_TUBES", "MAX_BYTES"]

MIN_TUBES, MAX_TUBES = 2, 6
MAX_BYTES = 64 * 1024  # a tube file is a few hundred bytes

# file key → (Tube field or limit, factor to SI, default in file units or None if required)
FIELDS = {
    "outer_diameter_mm": ("outer_diameter", 1e-3, None),
    "inner_diameter_mm": ("inner_diameter", 1e-3, None),
    "length_mm": ("length", 1e-3, None),
    "straight_length_mm": ("straight_length", 1e-3, None),
    "curvature_per_m": ("curvature", 1.0, None),
    "youngs_modulus_gpa": ("youngs_modulus", 1e9, 50.0),
    "poisson_ratio": ("poisson_ratio", 1.0, 0.33),
    "r_min_mm": ("r_min", 1e-3, None),
    "r_max_mm": ("r_max", 1e-3, None),
}
R_RANGE_MM = (0.0, 10_000.0)


class TubeFileError(ValueError):
    """A tube file that cannot describe a robot; the message names the file, the tube and the field."""


def _number(where: str, key: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise TubeFileError(f"{where}: {key} must be a number, got {v!r}")
    f = float(v)
    if not math.isfinite(f):
        raise TubeFileError(f"{where}: {key} must be finite, got {v!r}")
    return f


def _check_range(where: str, key: str, si: float) -> None:
    field, factor, _ = FIELDS[key]
    lo, hi = TUBE_RANGES[field][:2] if field in TUBE_RANGES else (R_RANGE_MM[0] * 1e-3, R_RANGE_MM[1] * 1e-3)
    if not lo <= si <= hi:
        unit = key.rsplit("_", 1)[-1] if key != "poisson_ratio" else ""
        raise TubeFileError(
            f"{where}: {key} = {si / factor:g} is outside [{lo / factor:g}, {hi / factor:g}] {unit}".rstrip()
        )


def from_dict(data, source: str = "tube set") -> tuple[TubeSet, JointLimits]:
    """(TubeSet, JointLimits) [SI] from the parsed content of a tube file."""
    if not isinstance(data, dict):
        raise TubeFileError(f"{source}: expected a table with 'name' and 'tube' entries, got {type(data).__name__}")
    unknown = set(data) - {"name", "tube"}
    if unknown:
        raise TubeFileError(f"{source}: unknown top-level key(s) {sorted(unknown)}; a tube file has 'name' and 'tube'")
    name = data.get("name")
    if not isinstance(name, str) or not name.strip() or len(name) > 80:
        raise TubeFileError(f"{source}: 'name' must be a text of 1 to 80 characters, got {name!r}")
    tubes = data.get("tube")
    if not isinstance(tubes, list) or not all(isinstance(t, dict) for t in tubes):
        raise TubeFileError(f"{source}: 'tube' must be a list of tubes ([[tube]] tables in TOML), innermost first")
    if not MIN_TUBES <= len(tubes) <= MAX_TUBES:
        raise TubeFileError(f"{source}: {len(tubes)} tube(s); a robot has {MIN_TUBES} to {MAX_TUBES}")
    made, r_min, r_max = [], [], []
    for i, t in enumerate(tubes):
        where = f"{source}: tube {i + 1}"
        unknown = set(t) - set(FIELDS)
        if unknown:
            key = sorted(unknown)[0]
            close = [k for k in FIELDS if k.split("_")[0] == key.split("_")[0]]
            hint = f" (did you mean {close[0]}?)" if close else f"; known fields: {', '.join(FIELDS)}"
            raise TubeFileError(f"{where}: unknown field {key!r}{hint}")
        si = {}
        for key, (field, factor, default) in FIELDS.items():
            if key not in t:
                if default is None:
                    raise TubeFileError(f"{where}: {key} is missing")
                value = default
            else:
                value = _number(where, key, t[key])
            si[field] = value * factor
            _check_range(where, key, si[field])
        if si["inner_diameter"] >= si["outer_diameter"]:
            raise TubeFileError(f"{where}: inner_diameter_mm must be smaller than outer_diameter_mm")
        if si["straight_length"] > si["length"]:
            raise TubeFileError(f"{where}: straight_length_mm must not exceed length_mm")
        if si["r_min"] >= si["r_max"]:
            raise TubeFileError(f"{where}: r_min_mm must be smaller than r_max_mm")
        if si["r_max"] > si["length"]:
            raise TubeFileError(f"{where}: r_max_mm ({si['r_max'] * 1e3:g}) exceeds the tube's length_mm")
        r_min.append(si.pop("r_min"))
        r_max.append(si.pop("r_max"))
        try:
            made.append(Tube(**si))
        except ValueError as exc:
            raise TubeFileError(f"{where}: {exc}") from None
    try:
        ts = TubeSet(tuple(made), name=name.strip())
    except ValueError as exc:
        raise TubeFileError(f"{source}: {exc}") from None
    return ts, JointLimits(tuple(r_min), tuple(r_max))


def parse(text: str, fmt: str, source: str = "tube set") -> tuple[TubeSet, JointLimits]:
    """A tube file's text (``fmt``: "toml" or "json")."""
    if len(text.encode()) > MAX_BYTES:
        raise TubeFileError(f"{source}: larger than {MAX_BYTES // 1024} kB; a tube file is a few hundred bytes")
    try:
        data = tomllib.loads(text) if fmt == "toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise TubeFileError(f"{source}: not valid {fmt.upper()}: {exc}") from None
    except RecursionError:  # thousands of nested arrays or tables: the parser's recursion ends, not the server
        raise TubeFileError(
            f"{source}: nested too deeply to read; a tube file is a name and a list of tube tables"
        ) from None
    return from_dict(data, source)


def load(path) -> tuple[TubeSet, JointLimits]:
    """A tube file on disk (.toml or .json)."""
    p = Path(path)
    fmt = {".toml": "toml", ".json": "json"}.get(p.suffix.lower())
    if fmt is None:
        raise TubeFileError(f"{p}: a tube file ends in .toml or .json")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TubeFileError(f"{p}: cannot be read ({getattr(exc, 'strerror', None) or exc})") from None
    return parse(text, fmt, str(p))


def to_dict(tubes: TubeSet, limits: JointLimits) -> dict:
    """The file content of a tube set (JSON form: ``{"name", "tube": [...]}``, file units)."""
    out = []
    for t, lo, hi in zip(tubes.tubes, limits.r_min, limits.r_max):
        si = {**{f: getattr(t, f) for f in TUBE_RANGES}, "r_min": lo, "r_max": hi}
        out.append({key: si[field] / factor for key, (field, factor, _) in FIELDS.items()})
    return {"name": tubes.name, "tube": out}


def dumps(tubes: TubeSet, limits: JointLimits) -> str:
    """The TOML text of a tube set (what :func:`parse` reads back to the same numbers)."""
    lines = [f"name = {json.dumps(tubes.name or 'robot')}", ""]  # TOML has no null
    for t, lo, hi in zip(tubes.tubes, limits.r_min, limits.r_max):
        si = {**{f: getattr(t, f) for f in TUBE_RANGES}, "r_min": lo, "r_max": hi}
        lines.append("[[tube]]")
        for key, (field, factor, _) in FIELDS.items():
            lines.append(f"{key} = {si[field] / factor!r}")
        lines.append("")
    return "\n".join(lines)
