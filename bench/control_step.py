"""Benchmark: one WDLS control step (stability-aware, and stiffness-tuning) against a numpy/scipy baseline step.

    python bench/control_step.py [--repeat N]

The compiled step (ctr_core.controller.wdls.wdls_step) does a nominal solve with the Jacobian and 12 centred-difference
solves for ∇S (and ∇σ_C).  The baseline does the same with the solve_ivp model of bench/kinematics.py and numpy's
linear algebra.  One core; medians; ratio measured in the same run.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(__file__))
from kinematics import Baseline, median_time  # noqa: E402

from ctr_core import presets  # noqa: E402
from ctr_core.controller import (  # noqa: E402
    MODE_COMPLIANCE,
    MODE_STABILITY,
    Gains,
    JointLimits,
    damping_weight,
    joint_limit_weight,
    stability_weight,
    tracking_velocity,
    wdls_step,
)
from ctr_core.controller.gains import G_A0, G_AC, G_AS, G_KC  # noqa: E402


def baseline_step(base, q, target, g, lim, compliance):
    """Eq 6 with numpy: J from the solve_ivp model, gradients by 12 centred solve_ivp runs."""
    p, S, J, C, sig = base.full(q)
    xd, _ = tracking_velocity(p, target, g)
    M = g[G_A0] * J[:3].T @ J[:3] + np.diag(damping_weight(3, g) + joint_limit_weight(q, lim, g))
    b = g[G_A0] * J[:3].T @ xd
    grad = np.zeros(6)
    for k in range(6):
        h = math.radians(0.05) if k < 3 else 1e-5
        qp, qm = q.copy(), q.copy()
        qp[k] += h
        qm[k] -= h
        if compliance:
            grad[k] = (base.full(qp)[4] - base.full(qm)[4]) / (2 * h)
        else:
            grad[k] = (base.stability(qp)[2] - base.stability(qm)[2]) / (2 * h)
    if compliance:
        M += g[G_KC] * np.eye(6)
        b += g[G_KC] * g[G_AC] * grad
    else:
        ws, _ = stability_weight(S, g)
        M += ws * np.eye(6)
        b += ws * g[G_AS] * grad
    return np.linalg.solve(M, b)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=1000)
    ap.add_argument("--baseline-repeat", type=int, default=3)
    args = ap.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    tubes = presets.get("table3")
    P = tubes.params
    g = Gains().to_array()
    lim = JointLimits.uniform(3, 1e-3, 40e-3).to_array()
    q = np.array([0.4, -0.9, 1.7, 14e-3, 17e-3, 22e-3])
    target = np.array([0.01, 0.0, 0.05])
    empty = np.empty(0, np.int64)
    base = Baseline(tubes)
    print("control-step benchmark — table3 robot, one core")
    for name, mode, target_us in (
        ("stability-aware", MODE_STABILITY, 500),
        ("stiffness-tuning", MODE_COMPLIANCE, 1000),
    ):
        t = median_time(lambda: wdls_step(P, q, target, g, lim, mode, 2e-3, empty), args.repeat)
        tb = median_time(
            lambda: baseline_step(base, q, target, g, lim, mode == MODE_COMPLIANCE), args.baseline_repeat, warm=0
        )
        qd = wdls_step(P, q, target, g, lim, mode, 2e-3, empty)[1]
        qb = baseline_step(base, q, target, g, lim, mode == MODE_COMPLIANCE)
        print(
            f"  {name:17s}: median {t * 1e6:7.1f} us   baseline {tb * 1e3:8.1f} ms   ratio {tb / t:6.0f}x   "
            f"(target <= {target_us} us)   |qdot - baseline| / |qdot| = "
            f"{np.linalg.norm(qd - qb) / np.linalg.norm(qd):.1e}"
        )


if __name__ == "__main__":
    main()
