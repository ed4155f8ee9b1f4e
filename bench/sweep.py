"""Benchmark: sweep throughput (simulations per second) embedded on Dask with 1 and 2 workers, against a serial
loop of the same simulations in this process, measured in the same run.

    python bench/sweep.py [--runs N] [--duration S]

Each task is one stability-aware torus run of ``--duration`` simulated seconds (8 s ≈ 0.55 s of compute, above the
0.5 s the issue asks for).  The cluster start-up and worker warm-up are timed separately and excluded from the
throughput (they are paid once per sweep).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from app.studies.engine import engine, run_tasks  # noqa: E402
from app.studies.sweep import base_case, run_case, run_id  # noqa: E402
from ctr_core import warm_up  # noqa: E402

BASE = base_case(duration=8.0)


def tasks(n, duration):
    base = {**BASE, "duration": duration}
    for k in range(n):
        case = {"aS": 5.0 + k}
        rid = run_id(base, case)
        yield rid, (rid, base, case)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=12)
    ap.add_argument("--duration", type=float, default=8.0)
    args = ap.parse_args(argv)
    warm_up()
    t0 = time.perf_counter()
    per = []
    for _, task in tasks(args.runs, args.duration):
        row = run_case(task)
        per.append(row["wall_time_s"])
    serial = time.perf_counter() - t0
    per.sort()
    print(f"{args.runs} simulations of a {args.duration:g} s aware torus (median task {per[len(per) // 2]:.2f} s):")
    print(f"  serial loop      : {serial:6.2f} s  {args.runs / serial:5.2f} sims/s  (baseline)")
    rates = {}
    for w in (1, 2):
        t_up = time.perf_counter()
        with engine(workers=w) as client:
            up = time.perf_counter() - t_up
            rows = []
            t1 = time.perf_counter()
            run_tasks(client, run_case, tasks(args.runs, args.duration), lambda k, r: rows.append(r))
            wall = time.perf_counter() - t1
        assert len(rows) == args.runs and all(r["status"] == "ok" for r in rows)
        rates[w] = args.runs / wall
        print(
            f"  embedded, {w} worker{'s' if w > 1 else ' '}: {wall:6.2f} s  {args.runs / wall:5.2f} sims/s  "
            f"{serial / wall:.2f}x serial  (start-up + warm-up {up:.1f} s, not included)"
        )
    print(f"  scaling 2 workers / 1 worker: {rates[2] / rates[1]:.2f}x (linear = 2)")


if __name__ == "__main__":
    main()
