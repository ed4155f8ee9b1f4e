"""The session log over one hour of a random operator: size on disk and export time of each format.

    python bench/log_hour.py [--minutes 60] [--seed 0] [--repeats 3]

Runs a live Session's control loop step by step, as fast as it goes (no wall clock: an hour of 5 ms steps takes
a few minutes), under a seeded random operator through the Session's Python API: a new target every 0.2-1 s of
simulated time, S*, gains, stability-aware and compliance mode changed mid-motion, a torus now and then, a
refused target, and a preset change every 10 minutes.  Every number logged comes from the model.

Prints the size of the session folder (Parquet parts + events) beside the CSV journal the same rows made on their
way (the previous log format: one CSV row of full float64 text per step, the same-run baseline), and the median
export time of each format (CSV, Parquet, JSON, MCAP), each read back once to check its row count, and the MCAP
file's size against the session folder's (issue 28's target: at most 2x).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, ROOT)

from app.live.control import formats  # noqa: E402
from app.live.control import log as logmod  # noqa: E402
from app.live.control.session import Session  # noqa: E402
from app.live.foxglove import mcapfile  # noqa: E402

MM = 1e-3


class Operator:
    def __init__(self, sess: Session, seed: int):
        self.s = sess
        self.rng = np.random.default_rng(seed)
        self.presets = ["table4", "table3-stiffness", "table3"]

    def act(self) -> None:
        rng, s = self.rng, self.s
        u = rng.random()
        try:
            if u < 0.6:
                s.set_target(rng.normal([0.0, 0.0, 60.0], [30.0, 30.0, 30.0]) * MM, wait=False)
            elif u < 0.7:
                s.set_mode(threshold=float(rng.uniform(-0.2, 1.5)), wait=False)
            elif u < 0.78:
                s.set_mode(stability_aware=bool(rng.random() < 0.7), wait=False)
            elif u < 0.86:
                s.set_mode(compliance=str(rng.choice(["off", "max", "min"])), wait=False)
            elif u < 0.92:
                s.set_gains(aS=float(10 ** rng.uniform(-1, 3)), aD=float(10 ** rng.uniform(-3, 0)), wait=False)
            elif u < 0.96:
                s.play("torus", duration=float(rng.uniform(2, 8)), wait=False)
            elif u < 0.98:
                s.stop_trajectory(wait=False)
            else:
                s.set_target([1e9, 0, 0], wait=False)  # refused (outside the box): an event
        except ValueError:
            pass


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    folder = tempfile.mkdtemp(prefix="ctr-loghour-")
    sess = Session(sessions_dir=folder)
    loop = sess._loop
    op = Operator(sess, args.seed)
    steps = int(round(args.minutes * 60 / 0.005))
    next_act, next_preset = 0.0, 600.0
    t0 = time.perf_counter()
    for k in range(steps):
        t = k * 0.005
        if t >= next_act:
            op.act()
            next_act = t + float(op.rng.uniform(0.2, 1.0))
        if t >= next_preset:
            sess.set_preset(op.presets[int(t // 600) % 3 - 1], wait=False)
            next_preset += 600.0
        loop.tick()
        if k % 2000 == 0:
            print(f"\r  {t / 60:5.1f} of {args.minutes:g} simulated minutes", end="", file=sys.stderr, flush=True)
    log = sess.log
    log.flush()
    csv_total = log.journal_bytes  # the CSV text of every row, as the journals took it
    print(file=sys.stderr)
    run_s = time.perf_counter() - t0
    log.close()  # compacts the last part
    files = list(log.path.iterdir())
    parquet = sum(p.stat().st_size for p in files if p.suffix == ".parquet")
    events = (log.path / "events.jsonl").stat().st_size
    rows = log.rows
    print(
        f"session: {rows} steps ({rows * 0.005 / 60:.1f} simulated minutes, run in {run_s:.0f} s), {len(files)} files"
    )
    scale = 3600 / (rows * 0.005)
    print(
        f"on disk: {(parquet + events) / 1e6:.2f} MB (Parquet {parquet / 1e6:.2f} MB, events {events / 1e3:.1f} kB, "
        f"{log.events_recorded} events) = {(parquet + events) * scale / 1e6:.1f} MB per hour; "
        f"baseline CSV journal of the same rows {csv_total / 1e6:.1f} MB: ratio {csv_total / (parquet + events):.1f}x"
    )

    def timed(name, fn, check):
        times, out = [], None
        for _ in range(args.repeats):
            t = time.perf_counter()
            out = fn()
            times.append(time.perf_counter() - t)
        n = check(out)
        print(
            f"export {name:8s} median {statistics.median(times):6.2f} s  {len(out) / 1e6:7.1f} MB  rows read back {n}"
        )
        return n

    import pyarrow.parquet as pq
    from mcap.reader import make_reader

    from ctr_core.logschema import read_csv

    def mcap_rows(b):
        summary = make_reader(io.BytesIO(b)).get_summary()
        tip = next(c.id for c in summary.channels.values() if c.topic == "/log/step")
        counts = summary.statistics.channel_message_counts
        robot = next((counts[c.id] for c in summary.channels.values() if c.topic == "/robot"), 0)
        print(
            f"  MCAP {len(b) / 1e6:.1f} MB = {len(b) / (parquet + events):.2f}x the session folder on disk "
            f"(target <= 2x); /robot frames {robot}"
        )
        return counts[tip]

    ok = [
        timed("csv", lambda: b"".join(formats.iter_csv(log)), lambda b: read_csv(b)[2].shape[0]),
        timed("parquet", lambda: formats.parquet_bytes(log), lambda b: pq.read_table(io.BytesIO(b)).num_rows),
        timed("json", lambda: b"".join(formats.iter_json(log)), lambda b: json.loads(b)["rows"]),
        timed("mcap", lambda: mcapfile.mcap_bytes(log), mcap_rows),
    ]
    print(f"row counts {'all equal' if set(ok) == {rows} else 'DIFFER: ' + str(ok)}; PART_ROWS {logmod.PART_ROWS}")
    return 0 if set(ok) == {rows} else 1


if __name__ == "__main__":
    raise SystemExit(main())
