"""The README's screenshots, taken in real headless chromium from a served App (1600×1000).

    .venv/bin/python scripts/screenshots.py [--out static]

- ``screenshot-view.png``: the first view of the Table 3 robot after a drag toward the boundary (S cue amber),
  with the compliance ellipsoid;
- ``screenshot-plots.png``: the Plots tab after an unaware torus that snaps (snap markers, S*, errors in µm/mm);
- ``screenshot-maps.png``: the Maps tab (colour bars, degrees, S* contour, the robot and its trail);
- ``screenshot-table4.png``: the first view of the Table 4 robot;
- ``screenshot-load.png``: the Table 4 robot at §4.2's (50, 0, 100) mm with 50 g hung 4 mm from its tip, as the
  paper hung it (the bent physical robot, the unloaded model as the ghost, the load arrow from its point, the
  Tip load folder, the tip's deflection beside C_f·f in the readout);
- ``screenshot-tuning.png``: the Table 3 robot maximising σ_C at (18, 0, 55) mm with tracking first: the tip on
  the target, the notice naming what stopped the tuning;
- ``screenshot-scene.png``: a scene mesh beside the Table 3 robot's tip, in contact (red), with the clearance;
- ``screenshot-editor.png``: the Tubes tab after Check (valid; the Table 3 set can snap, where and how low S goes);
- ``screenshot-replay.png``: the replay of the session above: the timeline, and the plots' replay-time markers.

``--workspace`` takes only ``screenshot-workspace.png``: the Maps tab's workspace view after "Go there" to
(R, z) = (35, 70) mm: the classes, the tip's cell, the line of text.

``--compile-panel`` takes only ``screenshot-compile.png``: a first start (``serve`` on an empty numba cache, a new
temporary folder), the 3D view 20 s in, while the kernels compile.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

import numpy as np  # noqa: E402
import trimesh  # noqa: E402
from browser import browser_page, open_viewer, wait_until  # noqa: E402

from app.live.server import App  # noqa: E402
from app.obstacles import SceneMesh  # noqa: E402

SHOTS = ("view", "plots", "maps", "table4", "load", "tuning", "scene", "editor", "replay")


def compile_panel(out: str) -> int:
    import shutil
    import socket
    import subprocess

    def port() -> int:
        with socket.socket() as sk:
            sk.bind(("127.0.0.1", 0))
            return sk.getsockname()[1]

    cache, sessions = tempfile.mkdtemp(prefix="ctr-numba-"), tempfile.mkdtemp(prefix="ctr-shots-")
    view, api = port(), port()
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    cmd = [sys.executable, "-m", "app.cli", "serve", "--port", str(view), "--api-port", str(api)]
    proc = subprocess.Popen(cmd + ["--sessions-dir", sessions], cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
    try:
        time.sleep(3.0)
        with browser_page(f"http://127.0.0.1:{view}/?hideViserLogo", (1600, 1000)) as (_, page):
            time.sleep(17.0)
            page.screenshot(path=os.path.join(out, "screenshot-compile.png"))
    finally:
        proc.terminate()
        proc.wait(30)
        shutil.rmtree(cache, ignore_errors=True)
        shutil.rmtree(sessions, ignore_errors=True)
    return 0


def workspace_shot(out: str) -> int:
    app = App(port=0, api_port=0, sessions_dir=tempfile.mkdtemp(prefix="ctr-shots-")).start()
    s = app.session
    try:
        with browser_page(f"http://127.0.0.1:{app.port}/?hideViserLogo", (1600, 1000)) as cm:
            _, page = cm
            open_viewer(app, cm)
            v = app.viewer.maps.workspace
            page.get_by_role("tab", name="Maps").click()
            page.get_by_role("button", name="Compute the workspace").click()
            wait_until(lambda: v.data is not None, 180)
            snaps = len(s.snapshot().snaps)
            for label, value in (("Go to R (mm)", "35"), ("Go to z (mm)", "70")):
                page.get_by_label(label).fill(value)
                page.keyboard.press("Enter")
            page.get_by_role("button", name="Go there (stability-aware)").click()
            wait_until(lambda: s.snapshot().error_physical < 0.2e-3 and s.snapshot().time_s > 2, 30)
            time.sleep(2.0)
            page.get_by_role("button", name="Go there (stability-aware)").scroll_into_view_if_needed()
            page.mouse.move(300, 900)
            time.sleep(1.5)
            page.screenshot(path=os.path.join(out, "screenshot-workspace.png"))
            snap = s.snapshot()
            print(
                f"Go there: tip {np.round(snap.tip_physical * 1e3, 2).tolist()} mm (R = "
                f"{np.hypot(*snap.tip_physical[:2]) * 1e3:.1f} mm), error {snap.error_physical * 1e3:.3f} mm, "
                f"snaps {len(snap.snaps) - snaps}"
            )
    finally:
        app.stop()
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=os.path.join(ROOT, "static"))
    ap.add_argument("--compile-panel", action="store_true", help="only the first start's compile panel")
    ap.add_argument("--workspace", action="store_true", help="only the Maps tab's workspace view")
    args = ap.parse_args(argv)
    if args.compile_panel:
        return compile_panel(args.out)
    if args.workspace:
        return workspace_shot(args.out)
    app = App(port=0, api_port=0, sessions_dir=tempfile.mkdtemp(prefix="ctr-shots-")).start()
    s = app.session
    try:
        with browser_page(f"http://127.0.0.1:{app.port}/?hideViserLogo", (1600, 1000)) as cm:
            _, page = cm
            open_viewer(app, cm)
            wait_until(lambda: app.viewer.frames_rendered > 30, 30)
            s.set_target(np.array([10.0, -20.0, 50.0]) * 1e-3)
            wait_until(lambda: s.snapshot().error_physical < 1e-4, 20)
            page.get_by_label("Compliance ellipsoid").check()
            page.get_by_label("Ellipsoid force (N)").fill("0.1")
            page.keyboard.press("Enter")
            page.get_by_role("button", name="Reset view").click()
            page.mouse.move(300, 900)
            time.sleep(3.0)
            page.screenshot(path=os.path.join(args.out, "screenshot-view.png"))
            page.get_by_label("Compliance ellipsoid").uncheck()

            s.reset()
            s.set_mode(stability_aware=False, threshold=0.5)
            s.play("torus", duration=12.0)
            t_end = s.snapshot().time_s + 12.5
            wait_until(lambda: s.snapshot().time_s > t_end, 40)
            page.get_by_role("tab", name="Plots").click()
            page.get_by_label("Window").wait_for(timeout=10000)
            time.sleep(2.0)
            page.screenshot(path=os.path.join(args.out, "screenshot-plots.png"))

            s.reset()
            s.set_mode(stability_aware=True, threshold=1.0)
            s.set_target(np.array([5.0, -25.0, 50.0]) * 1e-3)
            page.get_by_role("tab", name="Maps").click()
            page.get_by_role("button", name="Reset view").click()
            page.mouse.move(300, 900)
            time.sleep(6.0)
            page.screenshot(path=os.path.join(args.out, "screenshot-maps.png"))

            page.get_by_role("tab", name="Control").click()
            s.set_mode(threshold=0.0)
            s.set_preset("table4")
            time.sleep(4.0)
            page.screenshot(path=os.path.join(args.out, "screenshot-table4.png"))

            wait_until(lambda: s.kernels.status == "ready", 300)
            s.set_target(np.array([50.0, 0.0, 100.0]) * 1e-3)
            wait_until(lambda: s.snapshot().error_physical < 1e-4, 30)
            s.set_load(mass_g=50, gravity="-y", at_from_tip=4e-3)
            wait_until(lambda: s.snapshot().load_deflection is not None, 10)
            page.get_by_text("Tip load", exact=True).click()  # open the folder: mass, gravity, from the tip
            page.get_by_label("From the tip (mm)").fill("4")
            page.keyboard.press("Enter")
            page.get_by_role("button", name="Reset view").click()
            page.mouse.move(300, 900)
            time.sleep(4.0)
            page.screenshot(path=os.path.join(args.out, "screenshot-load.png"))

            s.set_load(force=(0.0, 0.0, 0.0))
            page.get_by_text("Tip load", exact=True).click()
            s.set_preset("table3")
            s.set_target(np.array([18.0, 0.0, 55.0]) * 1e-3)
            wait_until(lambda: s.snapshot().error_physical < 1e-4, 30)
            s.set_mode(compliance="max")
            wait_until(lambda: s.snapshot().compliance_hold != 0, 60)
            time.sleep(2.0)
            page.screenshot(path=os.path.join(args.out, "screenshot-tuning.png"))
            s.set_mode(compliance="off")
            s.set_target(np.array([0.0, -30.0, 45.0]) * 1e-3)
            wait_until(lambda: s.snapshot().error_physical < 1e-4, 30)
            tip = s.snapshot().tip_physical
            wall = trimesh.creation.icosphere(subdivisions=4, radius=8e-3)  # a "vessel wall" beside the tip
            wall.apply_translation(tip + np.array([9.5e-3, 0.0, 0.0]))
            s.set_scene(SceneMesh(wall, "sphere beside the tip"))
            s.set_target(tip + np.array([3e-3, 0.0, 0.0]))  # the robot moves into it: contact
            wait_until(lambda: s.clearance.latest is not None and s.clearance.latest.contact, 20)
            page.get_by_role("button", name="Reset view").click()
            page.mouse.move(300, 900)
            time.sleep(3.0)
            page.screenshot(path=os.path.join(args.out, "screenshot-scene.png"))
            s.set_scene(None)

            page.get_by_role("tab", name="Tubes").click()
            page.get_by_role("button", name="Check").click()
            wait_until(lambda: page.get_by_text("Valid, 3 tubes").count() >= 1, 120)
            time.sleep(1.0)
            page.screenshot(path=os.path.join(args.out, "screenshot-editor.png"))
            page.get_by_role("tab", name="Control").click()
            folder = s.log.path
    finally:
        app.stop()
    from app.live.replay.serve import ReplayApp

    rep = ReplayApp(folder, port=0, api_port=0).start()
    try:
        with browser_page(f"http://127.0.0.1:{rep.port}/?hideViserLogo", (1600, 1000)) as cm:
            _, page = cm
            open_viewer(rep, cm)
            rep.session.seek(rep.session.t0 + 0.55 * rep.session.duration)
            page.get_by_role("tab", name="Plots").click()
            time.sleep(4.0)
            page.screenshot(path=os.path.join(args.out, "screenshot-replay.png"))
    finally:
        rep.stop()
    from PIL import Image

    for k in SHOTS:  # 256 colours: a quarter of the bytes, the same picture
        path = os.path.join(args.out, f"screenshot-{k}.png")
        Image.open(path).convert("RGB").quantize(256).save(path, optimize=True)
    print("wrote", ", ".join(f"screenshot-{k}.png" for k in SHOTS), "to", args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
