"""`ctr-teleop map stability|compliance|workspace`: large maps in chunks of 10⁴–10⁵ solves per Dask task.

- stability / compliance: S (and σ_C) over the relative tip angles (θ_2, θ_3) ∈ [−π, π]² at fixed r (Fig. 5);
  a task computes a block of θ_2 rows.
- workspace: tips of random poses (relative angles uniform, r uniform within the preset's limits), binned by
  (R = √(x²+y²), z) into stable and unstable counts (Fig. 13); a task computes one seeded chunk of poses.
Writes ``DIR/<kind>.npz`` (the raw grid and its axes) and ``DIR/<kind>.png``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

KINDS = ("stability", "compliance", "workspace")


def plane_chunk(task) -> tuple:
    """Rows [a, b) of the (θ_2, θ_3) plane: (a, S, stable, σ_C)."""
    from ctr_core import presets
    from ctr_core.maps import relative_angle_map

    preset, r, th2, th3, compliance, a = task
    m = relative_angle_map(
        presets.get(preset), np.asarray(r), theta2=np.asarray(th2), theta3=np.asarray(th3), compliance=compliance
    )
    return a, m.stability, m.stable, m.sigma_c


def workspace_chunk(task) -> tuple:
    from ctr_core import presets
    from ctr_core.maps import workspace_counts

    preset, count, seed, R_edges, z_edges = task
    return workspace_counts(presets.get(preset), presets.limits(preset), count, seed, R_edges, z_edges)


def plane_tasks(preset, r, resolution, compliance, chunk):
    grid = np.linspace(-math.pi, math.pi, resolution)
    rows = max(1, chunk // resolution)
    for a in range(0, resolution, rows):
        yield a, (preset, list(r), grid[a : a + rows].tolist(), grid.tolist(), compliance, a)


def workspace_edges(preset, bins):
    from ctr_core import presets

    ts = presets.get(preset)
    reach = float(sum(presets.limits(preset).r_max))  # no tip is farther from the plate than all exposed length
    reach = min(reach, float(ts.params[0, 4]))
    return np.linspace(0.0, reach, bins + 1), np.linspace(-reach, reach, 2 * bins + 1)


def workspace_tasks(preset, samples, seed, chunk, bins):
    R_edges, z_edges = workspace_edges(preset, bins)
    n_chunks = max(1, math.ceil(samples / chunk))
    for k in range(n_chunks):
        count = min(chunk, samples - k * chunk)
        yield k, (preset, count, seed * 1_000_003 + k, R_edges, z_edges)


def compute(
    kind,
    preset,
    *,
    r=(0.02, 0.02, 0.02),
    resolution=201,
    samples=100_000,
    seed=0,
    bins=60,
    chunk=20_000,
    cluster=None,
    workers=None,
    serial=False,
    progress_bar=False,
) -> dict:
    """The map as a dict of arrays (same numbers serially or on any number of workers)."""
    if kind not in KINDS:
        raise ValueError(f"map kind must be one of {KINDS}, got {kind!r}")
    if not (isinstance(chunk, int) and chunk >= 1):
        raise ValueError("chunk must be a positive integer")
    if kind == "workspace":
        if not (isinstance(samples, int) and samples >= 1):
            raise ValueError("samples must be a positive integer")
        tasks, fn = list(workspace_tasks(preset, samples, seed, chunk, bins)), workspace_chunk
        R_edges, z_edges = workspace_edges(preset, bins)
        acc = {"stable": np.zeros((bins, 2 * bins), np.int64), "unstable": np.zeros((bins, 2 * bins), np.int64)}

        def take(key, res):
            acc["stable"] += res[0]
            acc["unstable"] += res[1]

        result = lambda: {"R_edges": R_edges, "z_edges": z_edges, **acc}
    else:
        if not (isinstance(resolution, int) and 2 <= resolution <= 20001):
            raise ValueError("resolution must be an integer in [2, 20001]")
        comp = kind == "compliance"
        tasks, fn = list(plane_tasks(preset, r, resolution, comp, chunk)), plane_chunk
        S = np.empty((resolution, resolution))
        stable = np.zeros((resolution, resolution), bool)
        sig = np.full((resolution, resolution), np.nan)

        def take(key, res):
            a, s, st, sg = res
            S[a : a + len(s)], stable[a : a + len(s)], sig[a : a + len(s)] = s, st, sg

        grid = np.linspace(-math.pi, math.pi, resolution)
        result = lambda: {
            "theta2": grid,
            "theta3": grid,
            "r": np.asarray(r, float),
            "stability": S,
            "stable": stable,
            "sigma_c": sig,
        }
    t0 = time.perf_counter()
    bar = None
    if progress_bar:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), unit="chunk", desc=f"map {kind}", dynamic_ncols=True)
    if serial:
        for key, task in tasks:
            take(key, fn(task))
            if bar is not None:
                bar.update()
    else:
        from .engine import TaskFailed, engine, run_tasks

        failures = []

        def on_result(key, res):
            if isinstance(res, TaskFailed):
                failures.append(res.error)
            else:
                take(key, res)

        with engine(cluster, workers) as client:
            run_tasks(client, fn, iter(tasks), on_result, progress=(bar.update if bar is not None else None))
        if failures:
            raise RuntimeError(f"{len(failures)} map chunk(s) failed: {failures[0]}")
    if bar is not None:
        bar.close()
    out = result()
    out["wall_time_s"] = time.perf_counter() - t0
    out["chunks"] = len(tasks)
    return out


def write(kind, data: dict, out_dir, preset) -> list:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out / f"{kind}.npz", **{k: v for k, v in data.items() if isinstance(v, np.ndarray)})
    fig, ax = plt.subplots(figsize=(6.4, 5))
    if kind == "workspace":
        st, un = data["stable"], data["unstable"]
        cls = np.where(st > 0, 2, np.where(un > 0, 1, 0))  # 2 reachable stably, 1 only unstably, 0 unreachable
        ext = [data["R_edges"][0] * 1e3, data["R_edges"][-1] * 1e3, data["z_edges"][0] * 1e3, data["z_edges"][-1] * 1e3]
        cmap = matplotlib.colors.ListedColormap(["white", "tomato", "seagreen"])
        ax.imshow(cls.T, origin="lower", extent=ext, aspect="equal", cmap=cmap, vmin=0, vmax=2)
        ax.set_xlabel("R = √(x²+y²) [mm]")
        ax.set_ylabel("z [mm]")
        ax.set_title(
            f"{preset}: reachable stably (green) / only unstably (red), {int(st.sum() + un.sum())} poses", fontsize=9
        )
    else:
        deg = np.degrees(data["theta2"])
        ext = [deg[0], deg[-1], deg[0], deg[-1]]
        if kind == "stability":
            im = ax.imshow(np.clip(data["stability"], 0, 1), origin="lower", extent=ext, cmap="viridis")
            fig.colorbar(im, ax=ax, label="S (truncated to [0, 1])")
        else:
            sig = np.where(data["stable"], data["sigma_c"] * 1e3, np.nan)
            im = ax.imshow(np.log10(sig), origin="lower", extent=ext, cmap="magma")
            fig.colorbar(im, ax=ax, label="log10 σ_C [mm/N] (stable region)")
        ax.contour(deg, deg, data["stability"], levels=[0.0], colors="red", linewidths=1)
        ax.set_xlabel("θ3 [deg]")
        ax.set_ylabel("θ2 [deg]")
        ax.set_title(f"{preset} at r = {np.round(data['r'] * 1e3, 2).tolist()} mm", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / f"{kind}.png", dpi=110)
    plt.close(fig)
    return [str(out / f"{kind}.npz"), str(out / f"{kind}.png")]
