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


def wait_until(fn, timeout=10.0, every=0.02):
    """Poll fn until it returns something truthy (returned), or None after ``timeout`` seconds."""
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


def settled_camera(client, quiet: float = 0.6, timeout: float = 15.0) -> bool:
    """Wait until the camera the browser reports (``client.camera``) has not changed for ``quiet`` seconds: viser
    moves a camera with a transition and the page reports it some frames later (more under load), so a pixel
    projected from a camera still moving is not where the page draws the point.  False after ``timeout``."""
    t0 = since = time.monotonic()
    last = None
    while time.monotonic() - t0 < timeout:
        cam = client.camera
        pose = np.r_[np.asarray(cam.position, float), np.asarray(cam.wxyz, float)]
        if last is None or not np.allclose(pose, last, rtol=0.0, atol=1e-9):
            last, since = pose, time.monotonic()
        elif time.monotonic() - since >= quiet:
            return True
        time.sleep(0.05)
    return False


@contextmanager
def camera_held(app, client, page, frame: bool = False):
    """The camera-follow off for the block (restored after), and the server's copy of the browser's camera made
    current: for tests that press on points projected from ``client.camera`` (a drag, a click) or check that
    something else leaves the camera alone.  The server's copy is the last camera the page reported; after a
    camera move the server sent (the follow, Reset view), which the page makes as a transition, that copy can be
    left at a pose the page has already moved on from (in parallel runs clicks landed on another cell, and once
    the page's camera showed no part of the workspace at all).  So a wheel tick over the view makes the page
    report where its camera is, and the block starts once that report has come and the camera has been still for
    a while; with ``frame`` it starts from Reset view (the robot framed, wherever earlier moves left the camera).  The follow itself is
    tested on its own (test_browser.py)."""
    follow = app.viewer.scene.follow
    was = follow.on
    follow.on = False
    try:
        if frame:
            app.viewer.scene.frame(client)  # Reset view: the robot framed, wherever earlier moves left the camera
            time.sleep(0.5)
        report_camera(client, page)
        yield
    finally:
        follow.on = was


def report_camera(client, page) -> None:
    """Make the page report where its camera is (a wheel tick over the 3D view) and wait until that report has
    come and the camera has been still for a while (:func:`camera_held`)."""
    assert settled_camera(client), "the browser's camera never settled"
    stamp = client.camera.update_timestamp
    page.mouse.move(640, 400)
    page.mouse.wheel(0, 1)
    assert wait_until(lambda: client.camera.update_timestamp > stamp, 10), "the page did not report its camera"
    assert settled_camera(client), "the browser's camera never settled"


def project(client, p_world) -> tuple[float, float]:
    """Page pixel (x, y) of a world point, from the camera the browser reported (OpenCV convention)."""
    import viser.transforms as vtf

    cam = client.camera
    pc = vtf.SO3(np.asarray(cam.wxyz)).as_matrix().T @ (np.asarray(p_world) - np.asarray(cam.position))
    f = (cam.image_height / 2) / np.tan(cam.fov / 2)
    return float(f * pc[0] / pc[2] + cam.image_width / 2), float(f * pc[1] / pc[2] + cam.image_height / 2)


def arrow(handle, axis: int) -> np.ndarray:
    """The world direction of arrow ``axis`` (0 x, 1 y, 2 z) of a transform control: the gizmo may be turned
    (app/live/view/scene.py: _orient_gizmo), so it is R(q)·ê_axis."""
    import viser.transforms as vtf

    return vtf.SO3(np.asarray(handle.wxyz, dtype=np.float64)).as_matrix()[:, axis]


def x_arrow_point(handle, along: float = 0.6, axis: int = 0) -> np.ndarray:
    """A point [m] on arrow ``axis`` of a transform control, ``along`` of its length out."""
    return np.asarray(handle.position) + along * float(handle.scale) * arrow(handle, axis)


def drag_gizmo(app, client, page, pixels=60, steps=10, handle=None, axis=None) -> np.ndarray:
    """Press on an arrow of the target gizmo (or of another transform control ``handle``) and drag it ``pixels``
    outwards along the arrow as the page draws it, with the real mouse.  ``axis`` None: the arrow that looks
    longest from the camera (a camera may look along one, which then cannot be grabbed).  Returns the arrow's
    world direction."""
    handle = app.viewer.gizmo if handle is None else handle
    assert settled_camera(client), "the browser's camera never settled"
    centre = np.array(project(client, handle.position))
    ends = {a: np.array(project(client, x_arrow_point(handle, 0.6, a))) for a in (0, 1, 2)}
    axis = max(ends, key=lambda a: np.linalg.norm(ends[a] - centre)) if axis is None else axis
    x0, y0 = ends[axis]
    u = (ends[axis] - centre) / max(np.linalg.norm(ends[axis] - centre), 1e-9)  # the arrow on the screen
    page.mouse.move(x0 - 5 * u[0], y0 - 5 * u[1])
    page.mouse.move(x0, y0, steps=3)  # hover first: the gizmo picks the axis under the pointer on move
    time.sleep(0.5)
    page.mouse.down()
    time.sleep(0.2)
    for k in range(1, steps + 1):
        page.mouse.move(x0 + pixels * u[0] * k / steps, y0 + pixels * u[1] * k / steps)
        time.sleep(0.05)
    time.sleep(0.2)
    page.mouse.up()
    return arrow(handle, axis)


def drag_gizmo_x(app, client, page, pixels=60, steps=10, handle=None):
    """:func:`drag_gizmo` on the +X arrow, dragged to the right of the page (the force arrow's test)."""
    handle = app.viewer.gizmo if handle is None else handle
    assert settled_camera(client), "the browser's camera never settled"
    p = x_arrow_point(handle)
    x0, y0 = project(client, p)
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
