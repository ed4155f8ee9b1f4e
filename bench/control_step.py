"""Benchmark: the compiled solves and WDLS control steps against a numpy/scipy baseline step.

    python bench/control_step.py [--repeat N] [--json | --profile]

Four medians on one core, at the pose q = [0.1, 0.5, −0.3 rad; 21, 19.5, 20 mm] of the Table 3 robot, timed in
compiled code (a compiled loop of calls, as the control step and the sweeps make them; ``*_python_us`` adds the
cost of one call from Python, argument checks and the boxing of the result):

* stability_solve_us — one stability-only solve (S, det Ψ, α; no tip pose: ``SKIP_TIP``) in the compiled kernel,
  the solve the stability guard, the 12 perturbed solves of ∇S and the S maps make;
  stability_tip_solve_us — the same solve with the tip pose (R, p integrated too), as the plant makes it;
* full_solve_us — one solve with S, the hybrid Jacobian and the compliance (no backbone);
* aware_step_us — a stability-aware WDLS step (ctr_core.controller.wdls.wdls_step: one J+S solve and the 12
  perturbed solves of ∇S, then eq 6);
* stiffness_step_us — a stiffness-tuning step (one J+C+S solve and 12 perturbed C+S solves for ∇σ_C);
* smoothed_solve_us, smoothed_over_sharp, smoothed_tip_error_mm — the stability solve with the tip of the smoothed
  model (1 mm curvature smoothstep), its cost over the sharp one, and its tip against a 0.02 mm-step solve.

The baseline does each step with the solve_ivp model of bench/kinematics.py and numpy's linear algebra, in the same
run; the ratio is baseline / compiled.  ``--json`` prints one JSON line instead of the table; ``--profile`` only
where an aware step's time goes (the model solve, the perturbed solves of ∇S, eq 6).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np
from numba import njit

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(__file__))
from kinematics import Baseline, median_time, one_core  # noqa: E402

from ctr_core import presets, solve  # noqa: E402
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
from ctr_core.controller.wdls import evaluate_model, law  # noqa: E402
from ctr_core.kinematics import SKIP_TIP, WANT_COMPLIANCE, WANT_JACOBIAN, WANT_STABILITY, kernel  # noqa: E402

Q = np.array([0.1, 0.5, -0.3, 21e-3, 19.5e-3, 20e-3])
TARGET = np.array([0.01, 0.0, 0.05])
TARGETS_US = {"stability_solve_us": 8, "full_solve_us": 25, "aware_step_us": 100, "stiffness_step_us": 200}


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


@njit
def _repeat_kernel(P, q, what, reps):
    acc = 0.0
    empty = np.empty(0, np.int64)
    for _ in range(reps):
        acc += kernel(P, q, 2e-3, 0.0, what, empty, 1e-6).S
    return acc


@njit
def _repeat_kernel_smooth(P, q, reps):
    acc = 0.0
    empty = np.empty(0, np.int64)
    for _ in range(reps):
        acc += kernel(P, q, 2e-3, 1e-3, WANT_STABILITY, empty, 1e-6).S
    return acc


@njit
def _repeat_step(P, q, target, g, lim, mode, reps):
    acc = 0.0
    empty = np.empty(0, np.int64)
    for _ in range(reps):
        acc += wdls_step(P, q, target, g, lim, mode, 2e-3, empty)[1][0]
    return acc


@njit
def _repeat_parts(P, q, target, g, lim, reps, part):
    """An aware step's parts in compiled loops, each through the step's own calls: 0 the model evaluation without
    gradients (one J+S solve), 1 with ∇S (that solve and the 12 perturbed stability-only solves, 3 passes of 4
    lanes), 2 eq 6 from a ready evaluation (law)."""
    acc = 0.0
    empty = np.empty(0, np.int64)
    ev = evaluate_model(P, q, g, MODE_STABILITY, 2e-3, empty)
    for _ in range(reps):
        if part == 0:
            acc += evaluate_model(P, q, g, 0, 2e-3, empty).S
        elif part == 1:
            acc += evaluate_model(P, q, g, MODE_STABILITY, 2e-3, empty).S
        else:
            acc += law(ev, q, target, g, lim, MODE_STABILITY)[0][0]
    return acc


def aware_profile(repeat: int) -> dict:
    """Where an aware step's time goes (medians, one core, µs)."""
    tubes = presets.get("table3")
    P, g = tubes.params, Gains().to_array()
    lim = JointLimits.uniform(3, 1e-3, 40e-3).to_array()
    t = [1e6 * compiled_median(lambda r, k=k: _repeat_parts(P, Q, TARGET, g, lim, r, k), repeat) for k in range(3)]
    whole = 1e6 * compiled_median(lambda r: _repeat_step(P, Q, TARGET, g, lim, MODE_STABILITY, r), repeat)
    return {
        "model solve (J, S)": t[0],
        "12 perturbed solves of grad S": t[1] - t[0],
        "eq 6 (law)": t[2],
        "whole aware step": whole,
    }


def compiled_median(run, repeat: int, batch: int = 50) -> float:
    """Median seconds per call of ``run(reps)``, a compiled loop of reps calls, over batches of ``batch`` calls."""
    run(1)
    ts = []
    for _ in range(max(repeat // batch, 5)):
        t0 = time.perf_counter()
        run(batch)
        ts.append((time.perf_counter() - t0) / batch)
    return float(np.median(ts))


def measure(repeat: int, baseline_repeat: int) -> dict:
    tubes = presets.get("table3")
    P = tubes.params
    g = Gains().to_array()
    lim = JointLimits.uniform(3, 1e-3, 40e-3).to_array()
    empty = np.empty(0, np.int64)
    base = Baseline(tubes)
    out = {}
    full = WANT_STABILITY | WANT_JACOBIAN | WANT_COMPLIANCE
    solves = (
        ("stability_solve_us", WANT_STABILITY | SKIP_TIP),
        ("stability_tip_solve_us", WANT_STABILITY),
        ("full_solve_us", full),
    )
    for key, what in solves:
        out[key] = 1e6 * compiled_median(lambda r, w=what: _repeat_kernel(P, Q, w, r), repeat)
        out[key.replace("_us", "_python_us")] = 1e6 * median_time(
            lambda w=what: kernel(P, Q, 2e-3, 0.0, w, empty, 1e-6), repeat
        )
    out["baseline_stability_solve_us"] = 1e6 * median_time(lambda: base.stability(Q), baseline_repeat, warm=1)
    out["baseline_full_solve_us"] = 1e6 * median_time(lambda: base.full(Q), baseline_repeat, warm=1)
    for key, mode in (("aware_step_us", MODE_STABILITY), ("stiffness_step_us", MODE_COMPLIANCE)):
        out[key] = 1e6 * compiled_median(lambda r, m=mode: _repeat_step(P, Q, TARGET, g, lim, m, r), repeat // 4)
        out[key.replace("_us", "_python_us")] = 1e6 * median_time(
            lambda m=mode: wdls_step(P, Q, TARGET, g, lim, m, 2e-3, empty), repeat // 4
        )
        comp = mode == MODE_COMPLIANCE
        out["baseline_" + key] = 1e6 * median_time(
            lambda: baseline_step(base, Q, TARGET, g, lim, comp), baseline_repeat, warm=0
        )
        qd = wdls_step(P, Q, TARGET, g, lim, mode, 2e-3, empty)[1]
        qb = baseline_step(base, Q, TARGET, g, lim, comp)
        out[key.replace("_us", "_rel_diff")] = float(np.linalg.norm(qd - qb) / np.linalg.norm(qd))
    for key in TARGETS_US:
        out[key.replace("_us", "_ratio")] = out["baseline_" + key] / out[key]
    # the smoothed model (1 mm curvature smoothstep, the lab library's build) against the sharp one, same solve
    out["smoothed_solve_us"] = 1e6 * compiled_median(lambda r: _repeat_kernel_smooth(P, Q, r), repeat)
    out["smoothed_over_sharp"] = out["smoothed_solve_us"] / out["stability_tip_solve_us"]
    tip = solve(tubes, Q, smoothing=1e-3, jacobian=False, compliance=False, backbone=False).tip_position
    ref = solve(tubes, Q, smoothing=1e-3, max_step=2e-5, jacobian=False, compliance=False, backbone=False)
    out["smoothed_tip_error_mm"] = float(np.linalg.norm(tip - ref.tip_position) * 1e3)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=2000)
    ap.add_argument("--baseline-repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true", help="print one JSON line")
    ap.add_argument("--profile", action="store_true", help="only where an aware step's time goes")
    args = ap.parse_args(argv)
    one_core()
    if args.profile:
        parts = aware_profile(args.repeat)
        whole = parts.pop("whole aware step")
        print(f"an aware step, {whole:.1f} us (medians, one core):")
        for name, us in parts.items():
            print(f"  {name:32s} {us:6.1f} us  {100 * us / whole:4.0f} %")
        print(
            f"  {'sum of the parts':32s} {sum(parts.values()):6.1f} us  (timed apart; the step's other work is small)"
        )
        return
    out = measure(args.repeat, args.baseline_repeat)
    if args.json:
        print(json.dumps({k: round(v, 4) if k.endswith(("_us", "_ratio", "_sharp")) else v for k, v in out.items()}))
        return
    print("control-step benchmark — table3 robot, q = [0.1, 0.5, -0.3 rad; 21, 19.5, 20 mm], one core, medians")
    for key, target in TARGETS_US.items():
        extra = ""
        if key.endswith("step_us"):
            extra = f"   |qdot - baseline| / |qdot| = {out[key.replace('_us', '_rel_diff')]:.1e}"
        py = out[key.replace("_us", "_python_us")]
        print(
            f"  {key:19s} {out[key]:8.1f} us  (from Python {py:6.1f} us)   baseline "
            f"{out['baseline_' + key] / 1e3:8.2f} ms   ratio {out[key.replace('_us', '_ratio')]:6.0f}x   "
            f"(target <= {target} us){extra}"
        )
    print(
        f"  {'with the tip pose':19s} {out['stability_tip_solve_us']:8.1f} us  (from Python "
        f"{out['stability_tip_solve_python_us']:6.1f} us)   the stability solve the plant makes (no target)"
    )
    print(
        f"  smoothed model (w = 1 mm): {out['smoothed_solve_us']:.1f} us = {out['smoothed_over_sharp']:.2f}x the sharp "
        f"solve (target <= 2.5x), tip {out['smoothed_tip_error_mm']:.1e} mm from converged (target <= 1e-5 mm)"
    )


if __name__ == "__main__":
    main()
