"""Benchmark: the latency from a gizmo drag in headless Chromium to the robot's tip moving, with more tabs open.

    python bench/app_loop.py [--drags 20] [--tabs 2]

A served App (the control loop in its own process, as `serve` runs it) with ``--tabs`` headless Debian chromium
tabs on the 3D view; the first one, in front, drags the gizmo's x arrow.  For each drag: the time from Python
issuing the mouse moves to (a) the server receiving the gizmo update and (b) the physical tip starting to move
toward it (+0.05 mm along the drag), as median and p95.  Baseline in the same run: the same drags with only the
dragging tab open.  (The loop's periods with tabs open: bench/realtime.py tabs.)

Every tab renders every frame, as if each were in a window of its own on screen: chromium's throttling of
background tabs is off (``RENDER_ALL``).  With it on, a tab that is not in front draws about once a second and
handles its pointer's events only then (measured: 1 frame/s, a drag's first update after 210-540 ms), which is
what this benchmark measured before it brought the dragging tab to the front.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from browser import (  # noqa: E402
    browser_page,
    canvas_scale,
    chromium_available,
    open_viewer,
    project,
    wait_until,
    x_arrow_point,
)

from app.live.server import App  # noqa: E402

RENDER_ALL = (
    "--disable-renderer-backgrounding",
    "--disable-background-timer-throttling",
    "--disable-backgrounding-occluded-windows",
)


def drag_latency(app: App, client, page, drags: int) -> tuple[list, list]:
    to_server, to_motion = [], []
    for k in range(drags):
        app.session.set_target([0.0, -0.03, 0.045])
        wait_until(lambda: app.session.snapshot().error_physical < 1e-4, 20)
        time.sleep(1.0)
        x_before = app.session.snapshot().tip_physical[0]
        p = x_arrow_point(app.viewer.gizmo)  # the gizmo may be turned
        x0, y0 = project(client, p, canvas_scale(client, page))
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


def summary(xs) -> str:
    if not xs:
        return "no drag registered"
    a = np.array(xs) * 1e3
    return f"median {np.median(a):.0f} ms, p95 {np.percentile(a, 95):.0f} ms, max {a.max():.0f} ms ({a.size} drags)"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--drags", type=int, default=20)
    ap.add_argument("--tabs", type=int, default=2)
    args = ap.parse_args(argv)
    if not chromium_available():
        sys.exit("needs Debian chromium at /usr/bin/chromium (apt-get install chromium)")
    with tempfile.TemporaryDirectory() as d:
        app = App(port=0, api_port=0, sessions_dir=d).start()
        url = f"http://127.0.0.1:{app.port}/?hideViserLogo"
        try:
            with browser_page(url, extra_args=RENDER_ALL) as cm:
                client = open_viewer(app, cm)
                time.sleep(2.0)
                srv, mot = drag_latency(app, client, cm[1], args.drags)
                print(f"1 tab (baseline): page → server {summary(srv)}; page → tip moving {summary(mot)}")
                more = []
                for _ in range(args.tabs - 1):  # more tabs of the same browser: each its own viewer client
                    pg = cm[0].new_page()
                    pg.set_viewport_size({"width": 1280, "height": 800})
                    pg.goto(url)
                    more.append(pg)
                cm[1].bring_to_front()
                if True:
                    wait_until(lambda: len(app.viewer.server.get_clients()) >= args.tabs, 60)
                    time.sleep(3.0)
                    srv, mot = drag_latency(app, client, cm[1], args.drags)
                    print(
                        f"{args.tabs} tabs: page → server {summary(srv)}; page → tip moving {summary(mot)}; "
                        f"loop periods meanwhile: {app.session.loop_timing().get('period_ms')}"
                    )
        finally:
            app.stop()


if __name__ == "__main__":
    main()
