"""Benchmark: the exact solve under a tip load (ctr_core/kinematics/loaded.py) against the plain scipy reference.

    python bench/loaded_solve.py [--repeat N]

At a Table 3 pose (q = [0.1, 0.5, −0.3 rad; 21, 19.5, 20 mm]) with 50 g hung along −y (0.49 N), prints medians of

- ``solve(tubes, q, tip_force=f)``: a fresh solve, the load ramped up from zero (what a script pays);
- one live period's solve: the loaded equilibrium followed from the last period's, the plant having moved by
  one control step (what the control thread pays per period while a load hangs);
- the unloaded full solve (J, S, C) for scale;
- the baseline: tests/reference.py's equilibrium (DOP853 + MINPACK, the load applied in 8 steps), same run;

their ratios, and the distance between the two loaded tips.  Pinned to one core.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

ROOT = os.path.join(os.path.dirname(__file__), "..")
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))
from kinematics import median_time, one_core  # noqa: E402  (bench/kinematics.py: the benches' one timing loop)
from reference import loaded_equilibrium as reference  # noqa: E402

from ctr_core import presets, solve  # noqa: E402
from ctr_core.kinematics.loaded import LOAD_MAX_ITER, LOAD_TOL, loaded_equilibrium  # noqa: E402

Q = np.array([0.1, 0.5, -0.3, 21e-3, 19.5e-3, 20e-3])
F = np.array([0.0, -0.050 * 9.81, 0.0])


def median_us(fn, repeat: int) -> float:
    return 1e6 * median_time(fn, repeat, warm=1)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=50)
    args = ap.parse_args(argv)
    one_core()
    ts = presets.get("table3")
    P = ts.params
    ld = solve(ts, Q, tip_force=F)
    x = np.r_[ld.q[:3], ld.tip_wrench]
    moved = Q.copy()
    moved[:3] += 1e-4  # one control step of motion (0.006°)
    moved[3:] += 1e-6
    zero = np.zeros(3)

    def live():
        return loaded_equilibrium(
            P, moved[:3].copy(), moved[3:].copy(), F, zero, 0.0, 2e-3, x, LOAD_TOL, LOAD_MAX_ITER, 30
        )

    conv, it_live = live()[:2]
    assert conv
    fresh = median_us(lambda: solve(ts, Q, tip_force=F), args.repeat)
    period = median_us(live, args.repeat)
    full = median_us(lambda: solve(ts, Q), args.repeat)
    ref = median_us(lambda: reference(ts, Q, F), max(3, args.repeat // 10))
    p_ref = reference(ts, Q, F)[0]
    print(
        f"loaded solve, Table 3, 50 g along -y (medians, one core; {ld.iterations} Newton iterations fresh, {it_live} live):"
    )
    print(f"  solve(tip_force=f), fresh (ramped)   {fresh:9.1f} us")
    print(f"  one live period (follow the last)    {period:9.1f} us")
    print(f"  unloaded full solve (J, S, C)        {full:9.1f} us")
    print(f"  baseline: scipy reference            {ref:9.1f} us")
    print(f"  ratio baseline / fresh = {ref / fresh:.0f}x, baseline / live period = {ref / period:.0f}x")
    print(
        f"  deflection {np.linalg.norm(ld.deflection) * 1e3:.3f} mm; |tip - reference tip| = {np.linalg.norm(ld.tip_position - p_ref) * 1e3:.2e} mm"
    )


if __name__ == "__main__":
    main()
