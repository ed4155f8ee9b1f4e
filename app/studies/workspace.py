"""`ctr-teleop workspace`: the (R, z) workspace of a tube set, and how much of it instability avoidance reaches.

The configuration grid of ctr_core/workspace.py is solved in chunks of exposed-length combinations on Dask (the
embedded cluster, or ``--cluster``), each chunk saved as it arrives in ``DIR/chunks/`` so an interrupted run
resumes where it stopped (as ``sweep`` does); then the cells are classified (reachable, stable, connected to
home through S ≥ S*) and written:

- ``DIR/cells.parquet``: one row per cell of the (R, z) box: ``R_mm``, ``z_mm`` (its centre), ``reachable``,
  ``stable``, ``connected``, ``sigma_c_min_mm_per_n``, ``sigma_c_max_mm_per_n``, the witness (``witness_psi1..N``
  rad, ``witness_r1..N`` m, ``witness_S``);
- ``DIR/summary.json``: the areas [mm²] and volumes swept about z [mm³] of each class, S*, the grid, the
  configuration counts and the seconds taken; with ``--traditional`` the same for the traditional design
  (every precurvature × c, the largest c ≤ 1 that cannot snap, ctr_core/workspace.traditional_scale);
- ``DIR/workspace.png`` (the classes as in the paper's Fig. 13 and the σ_C range, the traditional design's
  boundary over both) and ``DIR/report.md`` (the headline ratio).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

CELL_MM = 2.0
CHUNK_CONFIGS = 30_000  # configurations per Dask task (about a second of one core)
KEYS = ("S", "sigma_c", "R", "z", "ok")
CLASSES = ("reachable", "stable", "connected")


def solve_chunk(task) -> tuple:
    """One task: (k, the solve_block arrays) for exposed-length combinations [a, b) of the grid."""
    from ctr_core.workspace import solve_block

    k, tubes, r_block, thetas, threshold = task
    return k, solve_block(tubes, np.asarray(r_block), np.asarray(thetas), threshold)


def _key(tubes, grid, threshold) -> str:
    """What a chunk folder holds: the tubes, the grid and S* (σ_C is solved where S ≥ S*)."""
    desc = json.dumps(
        {
            "params": np.asarray(tubes.params).round(12).tolist(),
            "thetas": np.asarray(grid.thetas).round(12).tolist(),
            "r_axes": np.asarray(grid.r_axes).round(12).tolist(),
            "threshold": threshold,
        }
    )
    return hashlib.sha256(desc.encode()).hexdigest()[:16]


def solve_grid(tubes, grid, threshold, folder: Path, client=None, progress=True):
    """Every configuration of ``grid``, chunk by chunk (resumed from ``folder``), on the Dask ``client`` (None:
    in this process): the stacked solve_block arrays, the seconds the tasks took and the chunks solved now."""
    folder.mkdir(parents=True, exist_ok=True)
    key = _key(tubes, grid, threshold)
    combos = grid.r_combos()
    per = max(1, CHUNK_CONFIGS // len(grid.thetas) ** (grid.n - 1))
    spans = [(a, min(a + per, len(combos))) for a in range(0, len(combos), per)]
    parts: dict[int, dict] = {}
    for k in range(len(spans)):
        p = folder / f"{key}-{k:05d}.npz"
        if p.exists():
            try:
                with np.load(p) as z:
                    parts[k] = {name: z[name] for name in z.files}
            except (OSError, ValueError):  # a part cut short by a crash: solve it again
                p.unlink(missing_ok=True)
    todo = [(k, (k, tubes, combos[a:b], grid.thetas, threshold)) for k, (a, b) in enumerate(spans) if k not in parts]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(spans), initial=len(parts), unit="chunk", desc="workspace", dynamic_ncols=True)

    def take(k, res):
        parts[k] = res
        tmp = folder / f"{key}-{k:05d}.tmp.npz"
        np.savez(tmp, **res)
        tmp.rename(folder / f"{key}-{k:05d}.npz")  # complete or absent

    t0 = time.perf_counter()
    if client is None:
        for _, task in todo:
            take(*solve_chunk(task))
            if bar is not None:
                bar.update()
    elif todo:
        from .engine import TaskFailed, run_tasks

        failures = []

        def on_result(key_, res):
            if isinstance(res, TaskFailed):
                failures.append(res.error)
            else:
                take(*res)

        run_tasks(client, solve_chunk, iter(todo), on_result, progress=(bar.update if bar is not None else None))
        if failures:
            raise RuntimeError(f"{len(failures)} workspace chunk(s) failed: {failures[0]}")
    if bar is not None:
        bar.close()
    seconds = time.perf_counter() - t0
    out = {name: np.concatenate([parts[k][name] for k in range(len(spans))]) for name in KEYS}
    return out, seconds, len(todo)


@contextmanager
def compute_engine(cluster=None, workers=None, serial=False):
    """A Dask client (embedded cluster or ``cluster``), or None with ``serial``."""
    if serial:
        yield None
        return
    from .engine import engine

    with engine(cluster, workers) as client:
        yield client


def figures(ws) -> dict:
    """The areas [mm²] and volumes [mm³] of each class, and the counts."""
    return {
        "area_mm2": {c: ws.area(c) * 1e6 for c in CLASSES},
        "volume_mm3": {c: ws.volume(c) * 1e9 for c in CLASSES},
        "configurations": ws.configurations,
        "stable_configurations": ws.stable_configurations,
        "connected_configurations": ws.connected_configurations,
        "home_stable": ws.home_stable,
    }


def run(
    tubes,
    limits,
    out_dir,
    *,
    name: str = "robot",
    threshold: float = 0.0,
    cell_mm: float = CELL_MM,
    angles: int | None = None,
    lengths: int | None = None,
    traditional: bool = False,
    cluster=None,
    workers=None,
    serial=False,
    progress=True,
) -> dict:
    """Solve, classify and write DIR/{cells.parquet, summary.json, workspace.png, report.md}; returns the summary."""
    from ctr_core import workspace as W

    if not (isinstance(threshold, int | float) and math.isfinite(threshold)):
        raise ValueError(f"--threshold must be a finite number, got {threshold!r}")
    if not (isinstance(cell_mm, int | float) and 0.05 <= cell_mm <= 50):
        raise ValueError(f"--cell must be in [0.05, 50] mm, got {cell_mm!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    grid = W.grid_for(tubes, limits, angles or W.ANGLES, lengths or W.LENGTHS)
    t0 = time.perf_counter()
    with compute_engine(cluster, workers, serial) as client:
        engine_s = time.perf_counter() - t0
        arrays, solve_s, solved = solve_grid(tubes, grid, threshold, out / "chunks", client, progress)
        ws = W.classify(grid, *(arrays[k] for k in KEYS), threshold, cell_mm * 1e-3, tubes=tubes)
        summary = {
            "robot": name,
            "tubes": [t.__dict__ for t in tubes.tubes],
            "r_min_m": list(limits.r_min),
            "r_max_m": list(limits.r_max),
            "threshold": threshold,
            "cell_mm": cell_mm,
            "grid": {"angles": len(grid.thetas), "lengths": grid.r_axes.shape[1], "configurations": grid.size},
            **figures(ws),
            "engine_start_seconds": engine_s,
            "solve_seconds": solve_s,
            "chunks_solved_now": solved,
        }
        trad_ws = None
        if traditional:
            t1 = time.perf_counter()
            c = W.traditional_scale(tubes, limits)
            trad = W.scaled(tubes, c)
            arr2, solve2, _ = solve_grid(trad, grid, threshold, out / "chunks", client, progress)
            trad_ws = W.classify(grid, *(arr2[k] for k in KEYS), threshold, cell_mm * 1e-3, tubes=trad)
            summary["traditional"] = {
                "curvature_scale_c": c,
                "scale_seconds": time.perf_counter() - t1 - solve2,
                "solve_seconds": solve2,
                **figures(trad_ws),
            }
            conn, tconn = summary["volume_mm3"]["connected"], summary["traditional"]["volume_mm3"]["connected"]
            summary["connected_volume_ratio"] = conn / tconn if tconn > 0 else None
    summary["seconds"] = time.perf_counter() - t0
    write_cells(ws, grid.n, out / "cells.parquet")
    draw(ws, trad_ws, summary, out / "workspace.png")
    (out / "report.md").write_text(report(summary))
    (out / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False, default=float))
    return summary


def write_cells(ws, n: int, path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    R, Z = np.meshgrid(ws.R_centres * 1e3, ws.z_centres * 1e3, indexing="ij")
    cols = {
        "R_mm": R.ravel(),
        "z_mm": Z.ravel(),
        "reachable": ws.reachable.ravel(),
        "stable": ws.stable.ravel(),
        "connected": ws.connected.ravel(),
        "sigma_c_min_mm_per_n": ws.sigma_min.ravel() * 1e3,
        "sigma_c_max_mm_per_n": ws.sigma_max.ravel() * 1e3,
    }
    w = ws.witness.reshape(-1, 2 * n)
    for i in range(n):
        cols[f"witness_psi{i + 1}"] = w[:, i]
    for i in range(n):
        cols[f"witness_r{i + 1}"] = w[:, n + i]
    cols["witness_S"] = ws.witness_S.ravel()
    pq.write_table(pa.table(cols), path)


def draw(ws, trad, summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap, LogNorm

    ext = [0, ws.reachable.shape[0] * ws.cell * 1e3, ws.z0 * 1e3, (ws.z0 + ws.reachable.shape[1] * ws.cell) * 1e3]
    cls = np.zeros(ws.reachable.shape)
    cls[ws.reachable] = 1  # reachable only in unstable configurations
    cls[ws.stable] = 2  # stable, not connected to home
    cls[ws.connected] = 3
    fig, axes = plt.subplots(1, 2, figsize=(11, 6), dpi=110, sharey=True)
    cmap = ListedColormap(["white", "#e06060", "#f0b040", "#4a7fd0"])
    axes[0].imshow(cls.T, origin="lower", extent=ext, cmap=cmap, vmin=0, vmax=3, interpolation="nearest")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in ("#4a7fd0", "#f0b040", "#e06060")]
    labels = ["connected to home (S ≥ S*)", "stable, not connected", "only unstable configurations"]
    sig = np.where(ws.connected, ws.sigma_max / np.where(ws.sigma_min > 0, ws.sigma_min, np.nan), np.nan)
    finite = sig[np.isfinite(sig)]
    norm = LogNorm(1.0, max(float(finite.max()), 10.0)) if finite.size else None
    im = axes[1].imshow(sig.T, origin="lower", extent=ext, cmap="viridis", interpolation="nearest", norm=norm)
    fig.colorbar(im, ax=axes[1], label="σ_C max / min over the connected configurations (log)")
    if trad is not None:
        for ax in axes:
            R = np.arange(trad.reachable.shape[0]) * trad.cell * 1e3 + trad.cell * 500
            Z = trad.z0 * 1e3 + np.arange(trad.reachable.shape[1]) * trad.cell * 1e3 + trad.cell * 500
            ax.contour(R, Z, trad.connected.T.astype(float), levels=[0.5], colors="k", linewidths=1.2)
        handles.append(plt.Line2D([], [], color="k"))
        labels.append(f"traditional design (κ × {summary['traditional']['curvature_scale_c']:.3f}), connected")
    axes[0].legend(handles, labels, loc="upper right", fontsize=8)
    axes[0].set(xlabel="R (mm)", ylabel="z (mm)", title=f"{summary['robot']}: workspace at S* = {ws.threshold:g}")
    axes[1].set(xlabel="R (mm)", title="what stiffness tuning can do there")
    for ax in axes:
        ax.set_aspect("equal")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _classes_table(fig: dict) -> list[str]:
    """A report's table of the areas and volumes of each class (a ``figures`` dict)."""
    rows = ["| class | area (mm²) | volume swept about z (mm³) |", "|---|---|---|"]
    return rows + [f"| {c} | {fig['area_mm2'][c]:.0f} | {fig['volume_mm3'][c]:.0f} |" for c in CLASSES]


def report(s: dict) -> str:
    v = s["volume_mm3"]
    lines = [
        f"# Workspace of {s['robot']} at S* = {s['threshold']:g}",
        "",
        f"Grid: {s['grid']['angles']} points per relative tip angle, {s['grid']['lengths']} per exposed length "
        f"({s['grid']['configurations']:,} configurations; {s['configurations']:,} valid ones solved with the "
        "grid's gaps filled); cells of "
        f"{s['cell_mm']:g} mm.",
        "",
        *_classes_table(s),
    ]
    t = s.get("traditional")
    if t:
        lines += [
            "",
            f"Traditional design: the same tubes with every precurvature × c = {t['curvature_scale_c']:.3f}, the "
            "largest scale at which no configuration in the joint range is unstable.",
            "",
            *_classes_table(t),
        ]
        ratio = s.get("connected_volume_ratio")
        lines += [
            "",
            f"**Headline:** with instability avoidance this design's connected workspace is "
            f"{ratio:.2f}× the traditional design's by volume "
            f"({v['connected']:.0f} mm³ against {t['volume_mm3']['connected']:.0f} mm³)."
            if ratio is not None
            else "**Headline:** the traditional design has no connected workspace.",
        ]
    lines += ["", f"Solved in {s['solve_seconds']:.1f} s; {s['seconds']:.1f} s in all."]
    return "\n".join(lines) + "\n"
