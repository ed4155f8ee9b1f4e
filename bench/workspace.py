"""Benchmark: `ctr-teleop workspace` on the Table 3 robot: time, scaling, throughput, convergence.

    python bench/workspace.py [--preset table3] [--threshold 0] [--angles 36] [--lengths 14]

- the whole command at the default cell on the embedded 2-worker cluster (issue target: <= 120 s), and the same
  chunks on 1 worker: the ratio (target >= 1.7);
- throughput: configurations per second per core, beside the project's own single stability solve (one
  configuration's S and tip, timed in this process: the ceiling to approach) and the solve with σ_C;
- convergence: the areas at the default cell and at half of it; and at a finer grid (12 more angles, 4 more
  lengths: 3.8× the configurations), the areas against the default grid's (how many samples each axis needs).
Each run starts from an empty chunk folder (no resume).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def single_solve_us(preset: str) -> tuple[float, float]:
    """Median µs of one stability-only solve and of one with σ_C (ctr_core.kinematics.kernel, as the grid calls it)."""
    from numba import njit

    from ctr_core import presets
    from ctr_core.kinematics import DEFAULT_STEP, SKIP_TIP, WANT_COMPLIANCE, WANT_STABILITY, kernel

    @njit(cache=False)
    def loop(P, q, what, count):
        steps = kernel(P, q, DEFAULT_STEP, 0.0, np.int64(WANT_STABILITY | SKIP_TIP), np.empty(0, np.int64), 1e-6).steps
        acc = 0.0
        for k in range(count):
            q[1] = -3.0 + 6.0 * k / count
            acc += kernel(P, q, DEFAULT_STEP, 0.0, what, steps, 1e-6).S
        return acc

    P = presets.get(preset).params
    q = np.array([0.0, 0.5, 1.0, 0.03, 0.025, 0.02])
    out = []
    for what in (WANT_STABILITY, WANT_COMPLIANCE):
        loop(P, q.copy(), np.int64(what), 10)
        times = []
        for _ in range(5):
            t = time.perf_counter()
            loop(P, q.copy(), np.int64(what), 20_000)
            times.append((time.perf_counter() - t) / 20_000 * 1e6)
        out.append(float(np.median(times)))
    return out[0], out[1]


def one_run(tubes, limits, threshold, cell, angles, lengths, workers, serial=False) -> dict:
    from app.studies.workspace import run

    d = Path(tempfile.mkdtemp(prefix="ctr-ws-bench-"))
    try:
        t = time.perf_counter()
        s = run(
            tubes, limits, d, threshold=threshold, cell_mm=cell, angles=angles, lengths=lengths, workers=workers,
            serial=serial, progress=False,
        )  # fmt: skip
        s["wall_s"] = time.perf_counter() - t
        return s
    finally:
        shutil.rmtree(d, ignore_errors=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="table3")
    ap.add_argument("--threshold", type=float, default=0.0)
    ap.add_argument("--angles", type=int, default=None)
    ap.add_argument("--lengths", type=int, default=None)
    ap.add_argument("--cell", type=float, default=2.0)
    args = ap.parse_args(argv)
    from ctr_core import presets
    from ctr_core import workspace as W

    tubes, limits = presets.get(args.preset), presets.limits(args.preset)
    A, L = args.angles or W.ANGLES, args.lengths or W.LENGTHS
    stab_us, comp_us = single_solve_us(args.preset)
    print(f"single solve ({args.preset}): stability and tip {stab_us:.1f} µs, with sigma_C {comp_us:.1f} µs")
    runs = {}
    for workers in (2, 1):
        s = one_run(tubes, limits, args.threshold, args.cell, A, L, workers)
        runs[workers] = s
        rate = s["grid"]["configurations"] / s["solve_seconds"] / workers
        print(
            f"{workers} worker(s): whole command {s['wall_s']:.1f} s (solve {s['solve_seconds']:.1f} s), "
            f"{s['grid']['configurations']:,} configurations, {rate:,.0f} per second per core = "
            f"{1e6 / rate:.1f} µs each (single stability solve {stab_us:.1f} µs, with sigma_C {comp_us:.1f} µs)",
            flush=True,
        )
    print(
        f"2 workers against 1 on the same chunks: {runs[1]['solve_seconds'] / runs[2]['solve_seconds']:.2f}x "
        f"(target >= 1.7); whole command on 2 workers {runs[2]['wall_s']:.1f} s (target <= 120)"
    )
    a2 = runs[2]["area_mm2"]
    half = one_run(tubes, limits, args.threshold, args.cell / 2, A, L, 2)
    fine = one_run(tubes, limits, args.threshold, args.cell, A + 12, L + 4, 2)

    def diff(other):
        return ", ".join(f"{c} {100 * (other[c] / a2[c] - 1):+.1f} %" for c in ("reachable", "stable", "connected"))

    print(f"areas at {args.cell:g} mm (mm²): " + ", ".join(f"{c} {v:.0f}" for c, v in a2.items()))
    print(f"cell {args.cell / 2:g} mm against {args.cell:g} mm: {diff(half['area_mm2'])} (target within 2 %)")
    print(
        f"grid {A + 12} angles × {L + 4} lengths against {A} × {L}: "
        f"{diff(fine['area_mm2'])} ({fine['solve_seconds']:.1f} s solve)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
