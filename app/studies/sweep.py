"""`ctr-teleop sweep`: grids or seeded random samples of closed-loop simulations, on Dask (app/studies/engine.py).

A run is the base case (every `simulate` option) with some parameters changed by ``--vary NAME=v1,v2,...`` (grid,
the Cartesian product of all of them) or ``--vary NAME=lo:hi`` with ``--samples N --seed S`` (uniform random).
Names (units as on the `simulate` command line):

    threshold, a0, aD, bT, bR, aJ, aS, aC, kC     controller gains (SI, Table 1) and S*
    alpha_c                                       signed α_C: > 0 maximise, < 0 minimise, 0 compliance off
    compliance (off|max|min), controller (aware|unaware)
    major_radius, minor_radius, z_offset [mm], turns, duration [s]      trajectory
    curvature1..3 [1/m], straight_length1..3 [mm], length1..3 [mm]     tube design (innermost = 1)

Each run's row (its parameters, then the `simulate` summary) is written as its own Parquet part,
``DIR/parts/<run id>.parquet``, to a temporary name and then renamed into place; the run id hashes the resolved
case, so running the same command again computes only what is missing.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import os
import re
import time
from pathlib import Path

import numpy as np

from ctr_core.controller import OPERATOR_GAINS

GAINS = ("threshold", *OPERATOR_GAINS)  # the gain table's operator gains and S*
TRAJ_MM = ("major_radius", "minor_radius", "z_offset")
TRAJ_OTHER = ("turns", "duration")
TUBE = {"curvature": ("curvature", 1.0), "straight_length": ("straight_length", 1e-3), "length": ("length", 1e-3)}
TEXT = {"compliance": ("off", "max", "min"), "controller": ("aware", "unaware")}
SUMMARY_KEYS = (
    "snaps",
    "min_stability",
    "min_physical_stability",
    "approach_time_s",
    "mean_model_error_mm",
    "max_model_error_mm",
    "mean_physical_error_mm",
    "max_physical_error_mm",
    "final_model_error_mm",
    "final_physical_error_mm",
    "initial_sigma_c_mm_per_n",
    "final_sigma_c_mm_per_n",
    "w_s_capped_steps",
    "clamped_steps",
    "steps",
    "median_step_ms",
    "wall_time_s",
)


_TUBE_RE = re.compile(r"^(curvature|straight_length|length)(\d+)$")


def base_case(**changes) -> dict:
    """A sweep's base case: ``simulate``'s defaults (the CLI's, lengths in mm, duration in s) with ``changes``."""
    case = {
        "preset": "table3",
        "trajectory": "torus",
        "controller": "aware",
        "threshold": 0.0,
        "compliance": "off",
        "major_radius": 15.0,
        "minor_radius": 3.0,
        "turns": 5.0,
        "z_offset": 55.0,
        "duration": 10.0,
        "point": None,
    }
    unknown = set(changes) - set(case)
    if unknown:
        raise ValueError(f"unknown base-case key(s) {sorted(unknown)}; known: {sorted(case)}")
    return {**case, **changes}


def known_name(name: str) -> bool:
    return (
        name in GAINS
        or name in TRAJ_MM
        or name in TRAJ_OTHER
        or name in TEXT
        or name == "alpha_c"
        or _TUBE_RE.match(name) is not None
    )


def parse_vary(items: list[str], samples: int | None, seed: int) -> tuple[list, list]:
    """--vary strings → (names, cases as dicts).  Grid unless every range is lo:hi and samples is given."""
    names, grids, ranges = [], {}, {}
    for item in items:
        name, sep, spec = item.partition("=")
        name = name.strip()
        if not sep or not spec:
            raise ValueError(f"--vary needs NAME=v1,v2,... or NAME=lo:hi, got {item!r}")
        if not known_name(name):
            raise ValueError(f"cannot vary {name!r}; see `ctr-teleop sweep --help` for the names")
        if name in names:
            raise ValueError(f"{name!r} is varied twice")
        names.append(name)
        if ":" in spec and "," not in spec:
            lo, hi = (float(v) for v in spec.split(":"))
            if not (math.isfinite(lo) and math.isfinite(hi) and hi >= lo):
                raise ValueError(f"range for {name} must be finite lo:hi with hi >= lo, got {spec!r}")
            ranges[name] = (lo, hi)
        else:
            vals = [v.strip() for v in spec.split(",") if v.strip()]
            if name in TEXT:
                bad = [v for v in vals if v not in TEXT[name]]
                if bad:
                    raise ValueError(f"{name} must be one of {TEXT[name]}, got {bad}")
                grids[name] = vals
            else:
                try:
                    grids[name] = [float(v) for v in vals]
                except ValueError:
                    raise ValueError(f"values for {name} must be numbers, got {spec!r}") from None
    if ranges:
        if grids or samples is None:
            raise ValueError("ranges (lo:hi) need --samples N and no value lists; use v1,v2,... for a grid")
        rng = np.random.default_rng(seed)
        cases = [{k: float(rng.uniform(*ranges[k])) for k in names} for _ in range(samples)]
        return names, cases
    if samples is not None:
        raise ValueError("--samples needs ranges (NAME=lo:hi)")
    cases = [dict(zip(names, combo)) for combo in itertools.product(*(grids[k] for k in names))]
    return names, cases


def run_id(base: dict, case: dict) -> str:
    blob = json.dumps({"base": base, "case": case}, sort_keys=True, default=str)
    return hashlib.sha1(blob.encode()).hexdigest()[:16]


def build(base: dict, case: dict):
    """(tubes, trajectory, simulate kwargs) for one case: base options with the case's values applied."""
    from ctr_core import presets
    from ctr_core.controller import Gains
    from ctr_core.trajectories import Regulation, Torus

    opts = {**base, **case}
    tubes = presets.get(opts["preset"])
    for key, value in case.items():
        m = _TUBE_RE.match(key)
        if m:
            attr, scale = TUBE[m.group(1)]
            i = int(m.group(2)) - 1
            if not 0 <= i < tubes.n:
                raise ValueError(f"{key}: there is no tube {i + 1}")
            tubes = tubes.replace(i, **{attr: float(value) * scale})
    gains = Gains(**{k: float(opts[k]) for k in GAINS if k in opts})
    compliance = opts.get("compliance", "off")
    if "alpha_c" in opts:
        a = float(opts["alpha_c"])
        compliance = "max" if a > 0 else "min" if a < 0 else "off"
        gains = gains.replace(aC=abs(a))
    duration = float(opts.get("duration", 10.0))
    if opts["trajectory"] == "torus":
        traj = Torus(
            opts["major_radius"] * 1e-3, opts["minor_radius"] * 1e-3, opts["turns"], opts["z_offset"] * 1e-3, duration
        )
    else:
        if opts.get("point") is None:
            raise ValueError("trajectory regulate needs a point")
        traj = Regulation(tuple(np.asarray(opts["point"], float) * 1e-3), duration)
    kw = dict(
        duration=duration,
        stability_aware=opts["controller"] == "aware",
        compliance=compliance,
        gains=gains,
        limits=presets.limits(opts["preset"]),
    )
    return tubes, traj, kw


def run_case(task: tuple) -> dict:
    """One sweep task (runs on a worker): simulate the case; failures become a row with the error."""
    from ctr_core.simulate import simulate

    rid, base, case = task
    row = {"run_id": rid, **{k: case[k] for k in case}}
    t0 = time.perf_counter()
    try:
        tubes, traj, kw = build(base, case)
        res = simulate(tubes, traj, **kw)
        s = res.summary
        row.update({k: s[k] for k in SUMMARY_KEYS})
        row["status"] = "ok" if not s["failed"] else "stopped"
        row["error"] = s["failed"] or ""
    except Exception as exc:
        row.update({k: None for k in SUMMARY_KEYS})
        row["wall_time_s"] = time.perf_counter() - t0
        row["status"] = "failed"
        row["error"] = f"{type(exc).__name__}: {exc}"
    return row


# ------------------------------------------------------------------------------------------- results on disk
def write_part(parts: Path, row: dict) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    parts.mkdir(parents=True, exist_ok=True)
    final = parts / f"{row['run_id']}.parquet"
    tmp = parts / f".{row['run_id']}.{os.getpid()}.tmp"
    table = pa.Table.from_pylist([{k: _cell(v) for k, v in row.items()}])
    pq.write_table(table, tmp)
    os.replace(tmp, final)  # atomic: a reader sees the whole part or none


def _cell(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def done_ids(parts: Path) -> set:
    return {p.stem for p in parts.glob("*.parquet")} if parts.exists() else set()


def read_rows(parts: Path) -> list[dict]:
    import pyarrow.parquet as pq

    rows = []
    for p in sorted(parts.glob("*.parquet")):
        rows.extend(pq.read_table(p).to_pylist())
    return rows


# ------------------------------------------------------------------------------------------- the command
def sweep(
    base: dict,
    vary: list[str],
    out_dir,
    *,
    samples: int | None = None,
    seed: int = 0,
    cluster: str | None = None,
    workers: int | None = None,
    objective: str = "snaps,mean_physical_error_mm",
    progress_bar: bool = True,
) -> dict:
    """Run (or resume) the sweep into out_dir; write summary.csv, report.md and plots.  Returns counts."""
    from .engine import TaskFailed, engine, run_tasks

    names, cases = parse_vary(vary, samples, seed)
    out = Path(out_dir)
    parts = out / "parts"
    out.mkdir(parents=True, exist_ok=True)
    base = {**base, "point": list(base["point"]) if base.get("point") is not None else None}
    todo = []
    for case in cases:
        rid = run_id(base, case)
        todo.append((rid, case))
    have = done_ids(parts)
    missing = [(rid, case) for rid, case in todo if rid not in have]
    (out / "sweep.json").write_text(
        json.dumps(
            {"base": base, "vary": vary, "names": names, "samples": samples, "seed": seed, "runs": len(todo)}, indent=2
        )
    )
    t0 = time.perf_counter()
    if missing:
        bar = None
        if progress_bar:
            from tqdm import tqdm

            bar = tqdm(total=len(todo), initial=len(todo) - len(missing), unit="run", desc="sweep", dynamic_ncols=True)

        def on_result(rid, row):
            if isinstance(row, TaskFailed):
                case = dict(missing_map[rid])
                row = {"run_id": rid, **case, **{k: None for k in SUMMARY_KEYS}, "status": "failed", "error": row.error}
            write_part(parts, row)

        missing_map = {rid: case for rid, case in missing}
        with engine(cluster, workers) as client:
            run_tasks(
                client,
                run_case,
                ((rid, (rid, base, case)) for rid, case in missing),
                on_result,
                progress=(bar.update if bar is not None else None),
            )
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    ids = {rid for rid, _ in todo}
    rows = [r for r in read_rows(parts) if r["run_id"] in ids]
    write_summary(out, names, rows)
    write_report(out, names, rows, objective, samples is not None)
    failed = sum(1 for r in rows if r["status"] != "ok")
    return {"runs": len(todo), "computed": len(missing), "rows": len(rows), "failed": failed, "wall_time_s": wall}


def write_summary(out: Path, names: list, rows: list) -> None:
    rows = sorted(rows, key=lambda r: tuple(str(r.get(k)) for k in names))
    cols = list(names) + list(SUMMARY_KEYS) + ["status", "error", "run_id"]
    with open(out / "summary.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow(["" if r.get(c) is None else r.get(c) for c in cols])


def _score(r, keys):
    return tuple(
        float("inf") if r.get(k) is None or (isinstance(r.get(k), float) and math.isnan(r.get(k))) else r.get(k)
        for k in keys
    )


def write_report(out: Path, names: list, rows: list, objective: str, random: bool) -> None:
    keys = [k.strip() for k in objective.split(",") if k.strip()]
    bad = [k for k in keys if k not in SUMMARY_KEYS]
    if bad:
        raise ValueError(f"objective keys must be summary keys {SUMMARY_KEYS}, got {bad}")
    ok = [r for r in rows if r["status"] == "ok"]
    best = sorted(ok, key=lambda r: _score(r, keys))[:5]
    lines = [
        "# Sweep report",
        "",
        f"{len(rows)} runs, {len(ok)} ok, {len(rows) - len(ok)} failed or stopped. "
        f"Varied: {', '.join(names)}. Objective: {' then '.join(keys)} (lower is better).",
        "",
        "## Best settings",
        "",
        "| " + " | ".join(names + keys + ["mean_model_error_mm", "min_stability"]) + " |",
        "|" + "---|" * (len(names) + len(keys) + 2),
    ]
    for r in best:
        lines.append(
            "| " + " | ".join(_fmt(r.get(k)) for k in names + keys + ["mean_model_error_mm", "min_stability"]) + " |"
        )
    fails = [r for r in rows if r["status"] != "ok"]
    if fails:
        lines += ["", "## Failed runs", ""]
        for r in fails:
            lines.append(f"- {', '.join(f'{k}={r.get(k)}' for k in names)}: {r['error']}")
    plots = _plots(out, names, ok, keys[-1] if keys else "mean_physical_error_mm", random)
    if plots:
        lines += ["", "## Plots", ""] + [f"- `{p}`" for p in plots]
    (out / "report.md").write_text("\n".join(lines) + "\n")


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _plots(out: Path, names: list, rows: list, metric: str, random: bool) -> list:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    num = [k for k in names if k not in TEXT and all(isinstance(r.get(k), (int, float)) for r in rows)]
    if not rows or not num:
        return []
    made = []
    if len(num) >= 2 and not random:
        a, b = num[0], num[1]
        xs, ys = sorted({r[a] for r in rows}), sorted({r[b] for r in rows})
        grid = np.full((len(ys), len(xs)), np.nan)
        for r in rows:
            v = r.get(metric)
            if v is not None:
                grid[ys.index(r[b]), xs.index(r[a])] = v  # later duplicates (other names) overwrite
        fig, ax = plt.subplots(figsize=(6, 4.5))
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
        ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
        ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        fig.colorbar(im, ax=ax, label=metric)
        name = f"heatmap_{a}_{b}.png"
    elif len(num) >= 2:
        a, b = num[0], num[1]
        fig, ax = plt.subplots(figsize=(6, 4.5))
        sc = ax.scatter([r[a] for r in rows], [r[b] for r in rows], c=[r.get(metric) for r in rows], cmap="viridis")
        snapped = [r for r in rows if (r.get("snaps") or 0) > 0]
        ax.scatter(
            [r[a] for r in snapped], [r[b] for r in snapped], facecolors="none", edgecolors="red", s=80, label="snapped"
        )
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        ax.legend()
        fig.colorbar(sc, ax=ax, label=metric)
        name = f"scatter_{a}_{b}.png"
    else:
        a = num[0]
        rr = sorted(rows, key=lambda r: r[a])
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot([r[a] for r in rr], [r.get(metric) for r in rr], "o-")
        ax.set_xlabel(a)
        ax.set_ylabel(metric)
        name = f"{metric}_vs_{a}.png"
    fig.tight_layout()
    fig.savefig(out / name, dpi=100)
    plt.close(fig)
    made.append(name)
    return made
