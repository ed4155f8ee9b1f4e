"""Benchmark: what a way out of a trap (ctr_core/controller/escape.py) costs a control period.

    python bench/way_out.py [--dt 0.005] [--repeat 3]

A stepped live Session (no thread: each period timed alone) is put at a trap of tests/test_escape.py (r_1 at its
limit, S = 0.114, S* 0, target (1, 1, 55) mm) and run until it has reached the target again.  Every period's
compute time is sorted by what it did: the law (the baseline, in the same run), the law in 1 ms sub-steps, planning
(16 stability solves per 5 ms), following the path.  Prints the median, p99 and max of each [ms] and each one's
median over the law's, then the plan's solves and the time from the trap to the target.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def run(dt: float) -> tuple[dict, dict]:
    from test_escape import TARGET, _q

    from app.live.control.session import Session
    from ctr_core.kinematics import DEFAULT_STEP
    from ctr_core.plant import Plant
    from ctr_core.simulate import ModelCache

    s = Session("table3", Path(tempfile.mkdtemp(prefix="ctr-bench-")))
    try:
        if dt != 0.005:
            s.set_gains(dt=dt)
        s.set_mode(stability_aware=True, threshold=0.0)
        R = s._loop.robot
        R.q = _q("r1-limit")
        R.plant = Plant(R.tubes, R.q.copy(), max_step=DEFAULT_STEP)
        R.cache = ModelCache()
        s.set_target(TARGET)
        times: dict[str, list[float]] = {"law": [], "law, 1 ms sub-steps": [], "planning": [], "following": []}
        info = {"reached_s": float("nan"), "evals": 0}
        for k in range(int(60.0 / dt)):
            m = R.monitor
            phase = m.way_out.state if m.way_out is not None else ("law, 1 ms sub-steps" if m.fine > 1 else "law")
            w = m.way_out
            t0 = time.perf_counter()
            s.step_once()
            times[phase].append((time.perf_counter() - t0) * 1e3)
            if w is not None:
                info["evals"] = w.evals
            snap = s.snapshot()
            if m.way_out_ended == "done" and snap.reachable and snap.error_model < 1e-5:
                info["reached_s"] = (k + 1) * dt
                break
        return times, info
    finally:
        s.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dt", type=float, default=0.005, help="control period [s] (default 0.005)")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    from ctr_core import warm_up

    warm_up()
    pooled: dict[str, list[float]] = {}
    for r in range(a.repeat):
        times, info = run(a.dt)
        for k, v in times.items():
            pooled.setdefault(k, []).extend(v)
        print(f"run {r + 1}: trap to target {info['reached_s']:.2f} s, plan {info['evals']} stability solves")
    base = float(np.median(pooled["law"]))
    print(f"\nperiod compute at dt = {a.dt * 1e3:g} ms ({a.repeat} runs pooled)")
    print(f"{'phase':22s} {'periods':>8s} {'median':>8s} {'p99':>8s} {'max':>8s} {'median/law':>11s}")
    for k, v in pooled.items():
        if v:
            x = np.asarray(v)
            print(
                f"{k:22s} {len(x):8d} {np.median(x):8.3f} {np.percentile(x, 99):8.3f} {x.max():8.3f} "
                f"{np.median(x) / base:11.2f}"
            )


if __name__ == "__main__":
    main()
