"""Helpers to drive the app in real headless Debian chromium via Playwright (never `playwright install`)."""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from contextlib import contextmanager

import numpy as np

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def chromium_available() -> bool:
    return os.path.exists(CHROMIUM) and shutil.which(CHROMIUM) is not None


# How long a test waits for the page (or the robot) to show what it must: a condition awaited, never a speed
# (benchmarks measure those).  A software-WebGL page on a loaded 2-core host once took more than 10 s to catch up.
PAGE_S = 30.0


def wait_until(fn, timeout=PAGE_S, every=0.02):
    """Poll fn until it returns something truthy (returned), or None after ``timeout`` seconds (by default
    ``PAGE_S``: the server's answer to a websocket client is awaited as the page's is)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = fn()
        if v:
            return v
        time.sleep(every)
    return None


@contextmanager
def browser_page(url, viewport=(1280, 800), extra_args=()):
    """A fresh-profile chromium page on url (yields (context, page)); ``extra_args``: more chromium switches."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p, tempfile.TemporaryDirectory() as udd:
        ctx = p.chromium.launch_persistent_context(
            udd,
            executable_path=CHROMIUM,
            headless=True,
            args=ARGS + list(extra_args),
            viewport={"width": viewport[0], "height": viewport[1]},
            accept_downloads=True,
        )
        try:
            page = ctx.new_page()
            page.goto(url)
            yield ctx, page
        finally:
            ctx.close()


def open_viewer(app, page_cm):
    """Wait for the page's websocket client and close the software-WebGL toast (it covers the top left)."""
    server = app.viewer.server
    assert wait_until(lambda: len(server.get_clients()) >= 1, 60), "the browser never connected"
    ctx, page = page_cm
    try:
        page.get_by_text("Software WebGL rendering detected").wait_for(timeout=20000)
        page.locator(".mantine-Notification-closeButton").first.click()
    except Exception:
        pass  # no toast (hardware WebGL)
    return next(iter(server.get_clients().values()))


def report_camera(client, page, timeout: float = 10.0) -> None:
    """Have the page send the server its camera as it is drawn, and wait for it.

    The tests project points with the server's copy of the page's camera; on a busy machine that copy was seconds
    behind the page after a camera move the server sent (the follow), and a point projected with it missed what
    the page shows by tens of pixels.  A viewport one pixel shorter and back makes the page report (its canvas
    resize handler) without moving the view.  The report may still carry the old drawing-buffer height (the
    renderer resizes it a moment later), so only its arrival is awaited: a pixel of height moves a projected
    point by well under a pixel."""
    w, h = page.viewport_size["width"], page.viewport_size["height"]
    for size in ({"width": w, "height": h - 1}, {"width": w, "height": h}):
        t0 = client.camera.update_timestamp
        page.set_viewport_size(size)
        assert wait_until(lambda: client.camera.update_timestamp > t0, timeout), "the page did not report its camera"
    wait_until(lambda: client.camera.image_height == h, 2.0)  # the renderer's resize, when it reports it


def canvas_scale(client, page) -> float:
    """Page pixels per drawing-buffer pixel of the 3D view (``page``: the Playwright page).

    The camera message gives the canvas's drawing-buffer size, which is the page's size times the resolution
    the viewer renders at: viser lowers it (to 3/4) when frames are slow, as on a busy machine with software
    WebGL, and a point projected in buffer pixels then misses the page's by a quarter."""
    css = page.evaluate(
        "() => Math.max(0, ...[...document.querySelectorAll('canvas')].map((c) => c.getBoundingClientRect().width))"
    )
    return css / client.camera.image_width if client.camera.image_width else 1.0


def project(client, p_world, scale: float) -> tuple[float, float]:
    """Page pixel (x, y) of a world point, from the camera the browser reported (OpenCV convention); ``scale``:
    :func:`canvas_scale`, read once for any number of points."""
    import viser.transforms as vtf

    cam = client.camera
    pc = vtf.SO3(np.asarray(cam.wxyz)).as_matrix().T @ (np.asarray(p_world) - np.asarray(cam.position))
    f = (cam.image_height / 2) / np.tan(cam.fov / 2)
    x, y = f * pc[0] / pc[2] + cam.image_width / 2, f * pc[1] / pc[2] + cam.image_height / 2
    return float(x * scale), float(y * scale)


def x_arrow_point(handle, along: float = 0.6) -> np.ndarray:
    """A point [m] on the x arrow of a transform control, ``along`` of its length out; the gizmo may be turned
    (app/live/view/scene.py: _orient_gizmo), so the arrow is R(q)·x̂."""
    w, x, y, z = (float(v) for v in handle.wxyz)
    arrow = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])
    return np.asarray(handle.position) + along * float(handle.scale) * arrow


def drag_gizmo_x(app, client, page, pixels=60, steps=10, handle=None):
    """Press on the +X arrow of the target gizmo (or of another transform control ``handle``) and drag it
    `pixels` to the right with the real mouse."""
    handle = app.viewer.gizmo if handle is None else handle
    report_camera(client, page)
    p = x_arrow_point(handle)
    x0, y0 = project(client, p, canvas_scale(client, page))
    page.mouse.move(x0 - 5, y0)
    page.mouse.move(x0, y0, steps=3)  # hover first: the gizmo picks the axis under the pointer on move
    time.sleep(0.5)
    page.mouse.down()
    time.sleep(0.2)
    for k in range(1, steps + 1):
        page.mouse.move(x0 + pixels * k / steps, y0)
        time.sleep(0.05)
    time.sleep(0.2)
    page.mouse.up()
    return x0, y0
