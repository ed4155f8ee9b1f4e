"""`ctr-teleop design`: tube designs searched on Dask, each scored by its workspace (app/studies/workspace.py).

    ctr-teleop design --vary curvature2=10:40 --vary curvature3=10:40 --samples 32 --objective connected_volume \\
        --out runs/design

Designs are the base robot (``--preset`` or ``--tubes``) with the ``--vary`` tube parameters (``sweep``'s names:
``curvature1..3`` 1/m, ``straight_length1..3`` and ``length1..3`` mm; ``NAME=lo:hi`` with ``--samples N`` seeded
random designs, or value lists for a grid) applied.  Each is scored at a coarser grid and cell than `workspace`
(``--angles 24 --lengths 6 --cell 4``): ``connected_volume`` (the volume swept about z by the cells connected to
home through S ≥ S*), ``sigma_range`` (the median over those cells of log10 σ_C,max/σ_C,min: how far stiffness
tuning reaches there) or ``both`` (the product of the two ranks' shares).  Every design's grid goes through one
Dask session in chunks, resumed from ``DIR/chunks/`` like `workspace`.  Writes ``DIR/designs.csv`` (one row per
design), ``DIR/report.md`` (ranked) and the best three as tube files ``DIR/best-K.toml`` that ``serve --tubes``
opens.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import numpy as np

from .workspace import KEYS, compute_engine, figures, solve_grid

OBJECTIVES = ("connected_volume", "sigma_range", "both")
COARSE = {"angles": 24, "lengths": 6, "cell_mm": 4.0}


def designs(base, vary: list[str], samples: int | None, seed: int) -> tuple[list[str], list[dict], list]:
    """(names, cases, tube sets) of the designs: ``sweep``'s --vary syntax, tube parameters only."""
    from .sweep import _TUBE_RE, TUBE, parse_vary

    names, cases = parse_vary(vary, samples, seed)
    bad = [nm for nm in names if not _TUBE_RE.match(nm)]
    if bad:
        raise ValueError(f"design varies tube parameters only (curvatureK, straight_lengthK, lengthK), not {bad}")
    from ctr_core.tubes import TubeSet

    sets = []
    for k, case in enumerate(cases):
        tubes = base
        for key, value in case.items():
            m = _TUBE_RE.match(key)
            attr, scale = TUBE[m.group(1)]
            i = int(m.group(2)) - 1
            if not 0 <= i < tubes.n:
                raise ValueError(f"{key}: there is no tube {i + 1}")
            tubes = tubes.replace(i, **{attr: float(value) * scale})
        sets.append(TubeSet(tubes.tubes, f"{base.name or 'robot'} design {k + 1}"))
    return names, cases, sets


def score(ws) -> dict:
    fig = figures(ws)
    ratio = np.log10(ws.sigma_max / ws.sigma_min)[ws.connected & np.isfinite(ws.sigma_min) & (ws.sigma_min > 0)]
    return {
        "connected_volume_mm3": fig["volume_mm3"]["connected"],
        **{f"{c}_area_mm2": fig["area_mm2"][c] for c in ("connected", "stable", "reachable")},
        "sigma_range_log10": float(np.median(ratio)) if ratio.size else 0.0,
    }


def run(
    base,
    limits,
    vary,
    out_dir,
    *,
    samples=None,
    seed=0,
    objective="connected_volume",
    threshold=0.0,
    cluster=None,
    workers=None,
    serial=False,
    progress=True,
) -> list[dict]:
    from ctr_core import workspace as W
    from ctr_core.tubefile import dumps

    if objective not in OBJECTIVES:
        raise ValueError(f"--objective must be one of {OBJECTIVES}, got {objective!r}")
    names, cases, sets = designs(base, vary, samples, seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows = []
    with compute_engine(cluster, workers, serial) as client:
        for k, (case, tubes) in enumerate(zip(cases, sets)):
            row = {"design": k + 1, **case}
            try:
                grid = W.grid_for(tubes, limits, COARSE["angles"], COARSE["lengths"])
                arrays, _, _ = solve_grid(tubes, grid, threshold, out / "chunks", client, progress=False)
                ws = W.classify(grid, *(arrays[x] for x in KEYS), threshold, COARSE["cell_mm"] * 1e-3, tubes=tubes)
                row.update(score(ws))
            except (ValueError, RuntimeError) as exc:  # a design the tubes cannot make: recorded, the rest go on
                row["error"] = str(exc)
            rows.append(row)
            if progress:
                print(f"\r  design {k + 1} of {len(cases)}", end="", flush=True)
    if progress:
        print()
    ok = [r for r in rows if "error" not in r]
    rank = {}
    for key in ("connected_volume_mm3", "sigma_range_log10"):
        order = sorted(ok, key=lambda r: -r[key])
        for i, r in enumerate(order):
            rank.setdefault(id(r), {})[key] = 1 - i / max(len(order), 1)
    for r in ok:
        rk = rank[id(r)]
        r["score"] = {
            "connected_volume": r["connected_volume_mm3"],
            "sigma_range": r["sigma_range_log10"],
            "both": rk["connected_volume_mm3"] * rk["sigma_range_log10"],
        }[objective]
    ok.sort(key=lambda r: -r["score"])
    seconds = time.perf_counter() - t0
    cols = ["design", *names, "connected_volume_mm3", "connected_area_mm2", "stable_area_mm2", "reachable_area_mm2"]
    cols += ["sigma_range_log10", "score", "error"]
    with open(out / "designs.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)
    best = []
    for i, r in enumerate(ok[:3]):
        path = out / f"best-{i + 1}.toml"
        path.write_text(dumps(sets[r["design"] - 1], limits))
        best.append(path.name)
    lines = [
        f"# Tube designs by {objective} (S* = {threshold:g})",
        "",
        f"{len(rows)} designs ({len(rows) - len(ok)} could not be made), each scored on a {COARSE['angles']}-angle ×"
        f" {COARSE['lengths']}-length grid with {COARSE['cell_mm']:g} mm cells, in {seconds:.0f} s.",
        "",
        "| rank | design | " + " | ".join(names) + " | connected volume (mm³) | σ_C range (log10) |",
        "|---|---|" + "---|" * len(names) + "---|---|",
    ]
    for i, r in enumerate(ok):
        vals = " | ".join(f"{r[n]:.4g}" for n in names)
        lines.append(
            f"| {i + 1} | {r['design']} | {vals} | {r['connected_volume_mm3']:.0f} | {r['sigma_range_log10']:.2f} |"
        )
    if best:
        lines += ["", "The best as tube files: " + ", ".join(f"`{b}`" for b in best) + " (`serve --tubes FILE`)."]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    for r in rows:
        r["seconds_total"] = seconds
    return rows
