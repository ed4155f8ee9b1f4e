"""Benchmark: the paper's 10 s torus closed loop (controller + snapping plant) and the whole `reproduce`.

    python bench/simulate.py [--repeat N] [--no-reproduce]

Targets (issue 3, this 2-core machine, one core): 10 s torus ≤ 2 s wall; `ctr-teleop reproduce` ≤ 3 min.
Baseline, measured in the same run: the same closed loop with the numpy/solve_ivp controller step of
bench/control_step.py.  A full 2000-step baseline run would take minutes, so it is timed on its first
``--baseline-steps`` steps and scaled to 2000 (labelled "estimated").
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(__file__))
from control_step import baseline_step  # noqa: E402
from kinematics import Baseline, one_core  # noqa: E402

from ctr_core import presets  # noqa: E402
from ctr_core.controller import Gains  # noqa: E402
from ctr_core.simulate import home, simulate  # noqa: E402
from ctr_core.trajectories import Torus  # noqa: E402


def baseline_loop(tubes, steps: int) -> float:
    """Seconds for `steps` stability-aware Euler steps of the baseline controller on the torus."""
    base = Baseline(tubes)
    g = Gains().to_array()
    lim = presets.limits("table3").to_array()
    q = home()
    traj = Torus()
    t0 = time.perf_counter()
    for k in range(steps):
        q = q + 0.005 * baseline_step(base, q, traj(k * 0.005), g, lim, compliance=False)
        q[3:] = np.clip(q[3:], lim[0], lim[1])
    return time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--baseline-steps", type=int, default=10)
    ap.add_argument("--no-reproduce", action="store_true")
    args = ap.parse_args(argv)
    one_core()
    t3 = presets.get("table3")
    simulate(t3, Torus(), duration=0.5, stability_aware=False)  # warm the compile cache
    print("10 s torus on table3 (2000 steps of 5 ms), one core:")
    for aware in (True, False):
        walls, snaps = [], None
        for _ in range(args.repeat):
            r = simulate(t3, Torus(), stability_aware=aware)
            walls.append(r.summary["wall_time_s"])
            snaps = r.summary["snaps"]
        print(
            f"  {'aware  ' if aware else 'unaware'}: median {statistics.median(walls):.3f} s "
            f"(min {min(walls):.3f}, max {max(walls):.3f}, {args.repeat} runs; {snaps} snaps; "
            f"median step {r.summary['median_step_ms']:.3f} ms)  target <= 2 s"
        )
        if aware:
            aware_wall = statistics.median(walls)
    b = baseline_loop(t3, args.baseline_steps)
    est = b / args.baseline_steps * 2000
    print(
        f"  baseline (numpy/solve_ivp step, aware): {b / args.baseline_steps * 1e3:.1f} ms/step over "
        f"{args.baseline_steps} steps -> estimated {est:.0f} s for 2000 steps; ratio {est / aware_wall:.0f}x"
    )
    if not args.no_reproduce:
        from app.paper import reproduce

        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            reproduce(d, progress_bar=False)
            wall = time.perf_counter() - t0
        print(f"ctr-teleop reproduce: {wall:.1f} s wall (target <= 180 s; {180 / wall:.1f}x margin)")


if __name__ == "__main__":
    main()
