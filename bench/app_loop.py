"""Benchmark: the real-time control loop of `ctr-teleop serve` with one headless chromium connected, and the
drag-to-motion latency of the gizmo.

    python bench/app_loop.py [--seconds S] [--drags N]

Baseline, measured in the same run: the same App (control thread + viser + API) with no browser connected.
Reported for each: control steps, missed deadlines (a step that ends after its 5 ms deadline), step-time
percentiles, achieved rate, and the drift of simulated time against the wall clock.  Latency: from the moment
Python issues the mouse drag in the page to (a) the server receiving the new target from the gizmo and (b) the
robot tip (physical) starting to move toward it (+0.05 mm along the drag), as medians over N drags.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from browser import browser_page, chromium_available, open_viewer, project, wait_until  # noqa: E402

from app.live.server import App  # noqa: E402


def measure(app: App, seconds: float) -> dict:
    s = app.session
    s.play("torus", duration=seconds)
    f0 = app.viewer.frames_rendered
    m0, st0, w0, t0 = s.missed_deadlines, s.snapshot().step, time.perf_counter(), s.snapshot().time_s
    time.sleep(seconds)
    snap = s.snapshot()
    wall = time.perf_counter() - w0
    steps = snap.step - st0
    recent = np.array(list(s.step_times))[-min(steps, len(s.step_times)) :] * 1e3
    stamps = np.array(list(s.step_stamps))
    return {
        "steps": steps,
        "missed": s.missed_deadlines - m0,
        "rate": steps / wall,
        "drift_ms": (wall - (snap.time_s - t0)) * 1e3,
        "p50": float(np.percentile(recent, 50)),
        "p90": float(np.percentile(recent, 90)),
        "p99": float(np.percentile(recent, 99)),
        "max": float(recent.max()),
        "max_gap_ms": float(np.max(np.diff(stamps))) * 1e3,
        "resyncs": s.resyncs,
        "scene_hz": (app.viewer.frames_rendered - f0) / wall,
    }


def report(name: str, r: dict) -> None:
    print(
        f"  {name}: {r['steps']} steps, {r['rate']:.1f} steps/s (target 200), missed deadlines {r['missed']} "
        f"({100 * r['missed'] / max(r['steps'], 1):.2f} %), step time p50 {r['p50']:.2f} / p90 {r['p90']:.2f} / "
        f"p99 {r['p99']:.2f} / max {r['max']:.1f} ms, longest gap between steps {r['max_gap_ms']:.1f} ms "
        f"(last 1000), sim-vs-wall drift {r['drift_ms']:+.0f} ms, resyncs {r['resyncs']}; scene updates "
        f"{r['scene_hz']:.1f}/s"
    )


def drag_latency(app: App, client, page, drags: int) -> tuple[list, list]:
    to_server, to_motion = [], []
    for k in range(drags):
        app.session.set_target([0.0, -0.03, 0.045])
        wait_until(lambda: app.session.snapshot().error_physical < 1e-4, 20)
        time.sleep(1.0)
        x_before = app.session.snapshot().tip_physical[0]
        p = np.asarray(app.viewer.gizmo.position) + np.array([0.6 * float(app.viewer.gizmo.scale), 0.0, 0.0])
        x0, y0 = project(client, p)
        page.mouse.move(x0 - 5, y0)
        page.mouse.move(x0, y0, steps=3)
        time.sleep(0.5)
        page.mouse.down()
        time.sleep(0.2)
        app.viewer.events.clear()
        seen = {}

        def watch():
            t_end = time.perf_counter() + 10
            while time.perf_counter() < t_end and "motion" not in seen:
                if "server" not in seen and any(e[1] == "gizmo-update" for e in list(app.viewer.events)):
                    seen["server"] = time.perf_counter()
                if app.session.snapshot().tip_physical[0] > x_before + 5e-5:
                    seen["motion"] = time.perf_counter()
                time.sleep(0.001)

        th = threading.Thread(target=watch)
        th.start()
        t_issue = time.perf_counter()
        for i in range(1, 11):
            page.mouse.move(x0 + 6 * i, y0)
        page.mouse.up()
        th.join()
        if "server" in seen and "motion" in seen:
            to_server.append(seen["server"] - t_issue)
            to_motion.append(seen["motion"] - t_issue)
        else:
            print(f"  drag {k + 1}: not registered (missed the gizmo)")
    return to_server, to_motion


def _log_since(app: App, row0: int):
    from ctr_core.logschema import read_csv

    _, cols, rows = read_csv(app.session.log.csv_bytes())
    return cols, rows[row0:]


def random_operator(app: App, seconds: float, seed: int = 1) -> dict:
    """An impatient operator while the loop runs in real time: every 0.1–1.5 s a random target (reachable or
    not), S* in [0, 3], a gain anywhere in its valid range, a compliance mode, Home or Reset; aware throughout."""
    from ctr_core.controller import GAIN_RANGES, Gains

    s = app.session
    rng = np.random.default_rng(seed)
    s.reset()
    s.set_mode(stability_aware=True, compliance="off", threshold=0.0)
    row0, m0, snaps0 = s.log.rows, s.missed_deadlines, len(s.snapshot().snaps)
    t_end = time.perf_counter() + seconds
    names = ["a0", "aD", "bT", "bR", "aJ", "aS", "aC", "kC"]
    commands = 0
    while time.perf_counter() < t_end:
        what = rng.choice(["target", "target", "far", "threshold", "gain", "mode", "home", "reset"])
        if what == "target":
            s.set_target(rng.uniform([-40, -40, 20], [40, 40, 100]) * 1e-3)
        elif what == "far":
            s.set_target(rng.uniform([-200, -200, -50], [200, 200, 230]) * 1e-3)
        elif what == "threshold":
            s.set_mode(threshold=float(rng.uniform(0, 3)))
        elif what == "gain":
            name = str(rng.choice(names))
            lo, hi = GAIN_RANGES[name]
            v = float(10 ** rng.uniform(np.log10(max(lo, 1e-3)), np.log10(hi)))
            s.set_gains(**{name: v * (rng.choice([-1, 1]) if name == "aC" else 1)})
        elif what == "mode":
            s.set_mode(compliance=str(rng.choice(["off", "max", "min"])))
        elif what == "home":
            s.home()
        else:
            s.reset()
            s.set_gains(**{n: getattr(Gains(), n) for n in names})
        commands += 1
        time.sleep(float(rng.uniform(0.1, 1.5)))
    s.set_gains(**{n: getattr(Gains(), n) for n in names})
    cols, rows = _log_since(app, row0)
    st = rows[:, cols.index("step_time")] * 1e3
    snap = s.snapshot()
    return {
        "steps": len(rows),
        "commands": commands,
        "p50": float(np.percentile(st, 50)),
        "p99": float(np.percentile(st, 99)),
        "max": float(st.max()),
        "late": s.missed_deadlines - m0,
        "snaps": len(snap.snaps) - snaps0 if snap.snaps else 0,
        "failures": snap.failures,
        "min_S": float(np.min(rows[:, cols.index("stability")])),
    }


def snap_steps(app: App) -> dict:
    """The unaware torus (2 snaps): the slowest control step while a snap is searched and landed."""
    s = app.session
    s.set_mode(stability_aware=False, compliance="off", threshold=0.0)
    s.reset()
    row0 = s.log.rows
    s.play("torus", duration=10.0)
    time.sleep(10.5)
    cols, rows = _log_since(app, row0)
    s.set_mode(stability_aware=True)
    st = rows[:, cols.index("step_time")] * 1e3
    during = (rows[:, cols.index("snapping")] > 0) | (rows[:, cols.index("snap")] > 0)
    return {
        "snaps": len(s.snapshot().snaps),
        "snap_steps": int(during.sum()),
        "max_snap_ms": float(st[during].max()) if during.any() else float("nan"),
        "max_other_ms": float(st[~during].max()),
        "p99_ms": float(np.percentile(st, 99)),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--drags", type=int, default=5)
    ap.add_argument("--operator-seconds", type=float, default=60.0)
    args = ap.parse_args(argv)
    if not chromium_available():
        sys.exit("needs Debian chromium at /usr/bin/chromium (apt-get install chromium)")
    with tempfile.TemporaryDirectory() as d:
        app = App(port=0, api_port=0, sessions_dir=d).start()
        try:
            time.sleep(2.0)
            print(
                f"real-time loop, dt = 5 ms, stability-aware torus playback, {args.seconds:g} s each, 2 cores; "
                f"control thread priority: {app.session.priority}"
            )
            base = measure(app, args.seconds)
            report("no browser (baseline)", base)
            with browser_page(f"http://127.0.0.1:{app.port}/?hideViserLogo") as cm:
                client = open_viewer(app, cm)
                time.sleep(2.0)
                live = measure(app, args.seconds)
                report("1 headless chromium", live)
                print(
                    f"  ratio p99 step time browser/baseline: {live['p99'] / base['p99']:.2f}x; missed deadlines "
                    f"{live['missed']} vs {base['missed']}"
                )
                srv, mot = drag_latency(app, client, cm[1], args.drags)
                if srv:
                    print(
                        f"drag-to-motion latency over {len(srv)} drags: page → server (gizmo update) median "
                        f"{statistics.median(srv) * 1e3:.0f} ms (max {max(srv) * 1e3:.0f}); page → robot tip "
                        f"moving median {statistics.median(mot) * 1e3:.0f} ms (max {max(mot) * 1e3:.0f}); "
                        f"server → motion median {statistics.median(np.subtract(mot, srv)) * 1e3:.0f} ms"
                    )
                op = random_operator(app, args.operator_seconds)
                print(
                    f"random operator, {args.operator_seconds:g} s, 1 chromium, aware: {op['commands']} commands, "
                    f"{op['steps']} steps, step time p50 {op['p50']:.2f} / p99 {op['p99']:.2f} / max "
                    f"{op['max']:.1f} ms, late steps {op['late']}, snaps {op['snaps']}, failures "
                    f"{op['failures']}, min S {op['min_S']:.3f}"
                )
                sn = snap_steps(app)
                print(
                    f"unaware torus: {sn['snaps']} snaps over {sn['snap_steps']} steps in transit; slowest snap "
                    f"step {sn['max_snap_ms']:.2f} ms (period 5 ms), slowest other step {sn['max_other_ms']:.2f} ms, "
                    f"p99 {sn['p99_ms']:.2f} ms"
                )
        finally:
            app.stop()


if __name__ == "__main__":
    main()
