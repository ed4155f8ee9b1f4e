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
from app.server import App  # noqa: E402
from browser import browser_page, chromium_available, open_viewer, project, wait_until  # noqa: E402


def measure(app: App, seconds: float) -> dict:
    s = app.session
    s.play("torus", duration=seconds)
    f0 = app.viewer.frames_rendered
    m0, st0, w0, t0 = s.missed_deadlines, s.snapshot().step, time.perf_counter(), s.snapshot().time_s
    time.sleep(seconds)
    snap = s.snapshot()
    wall = time.perf_counter() - w0
    steps = snap.step - st0
    recent = np.array(list(s._step_times))[-min(steps, len(s._step_times)):] * 1e3
    stamps = np.array(list(s._step_stamps))
    return {"steps": steps, "missed": s.missed_deadlines - m0, "rate": steps / wall,
            "drift_ms": (wall - (snap.time_s - t0)) * 1e3,
            "p50": float(np.percentile(recent, 50)), "p90": float(np.percentile(recent, 90)),
            "p99": float(np.percentile(recent, 99)), "max": float(recent.max()),
            "max_gap_ms": float(np.max(np.diff(stamps))) * 1e3, "resyncs": s.resyncs,
            "scene_hz": (app.viewer.frames_rendered - f0) / wall}


def report(name: str, r: dict) -> None:
    print(f"  {name}: {r['steps']} steps, {r['rate']:.1f} steps/s (target 200), missed deadlines {r['missed']} "
          f"({100 * r['missed'] / max(r['steps'], 1):.2f} %), step time p50 {r['p50']:.2f} / p90 {r['p90']:.2f} / "
          f"p99 {r['p99']:.2f} / max {r['max']:.1f} ms, longest gap between steps {r['max_gap_ms']:.1f} ms "
          f"(last 1000), sim-vs-wall drift {r['drift_ms']:+.0f} ms, resyncs {r['resyncs']}; scene updates "
          f"{r['scene_hz']:.1f}/s")


def drag_latency(app: App, client, page, drags: int) -> tuple[list, list]:
    to_server, to_motion = [], []
    for k in range(drags):
        app.session.set_target([0.0, -0.03, 0.045])
        wait_until(lambda: app.session.snapshot().error_physical < 1e-4, 20)
        time.sleep(1.0)
        x_before = app.session.snapshot().tip_physical[0]
        p = np.asarray(app.viewer.gizmo.position) + np.array([0.6 * 0.025, 0.0, 0.0])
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--drags", type=int, default=5)
    args = ap.parse_args(argv)
    if not chromium_available():
        sys.exit("needs Debian chromium at /usr/bin/chromium (apt-get install chromium)")
    with tempfile.TemporaryDirectory() as d:
        app = App(port=0, api_port=0, sessions_dir=d).start()
        try:
            time.sleep(2.0)
            print(f"real-time loop, dt = 5 ms, stability-aware torus playback, {args.seconds:g} s each, 2 cores; "
                  f"control thread priority: {app.session.priority}")
            base = measure(app, args.seconds)
            report("no browser (baseline)", base)
            with browser_page(f"http://127.0.0.1:{app.port}/?hideViserLogo") as cm:
                client = open_viewer(app, cm)
                time.sleep(2.0)
                live = measure(app, args.seconds)
                report("1 headless chromium", live)
                print(f"  ratio p99 step time browser/baseline: {live['p99'] / base['p99']:.2f}x; missed deadlines "
                      f"{live['missed']} vs {base['missed']}")
                srv, mot = drag_latency(app, client, cm[1], args.drags)
                if srv:
                    print(f"drag-to-motion latency over {len(srv)} drags: page → server (gizmo update) median "
                          f"{statistics.median(srv) * 1e3:.0f} ms (max {max(srv) * 1e3:.0f}); page → robot tip "
                          f"moving median {statistics.median(mot) * 1e3:.0f} ms (max {max(mot) * 1e3:.0f}); "
                          f"server → motion median {statistics.median(np.subtract(mot, srv)) * 1e3:.0f} ms")
        finally:
            app.stop()


if __name__ == "__main__":
    main()
