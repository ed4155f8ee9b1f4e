"""The app in real headless Chromium (Debian `chromium` + Playwright): it renders the robot, the page's controls
reach the server, dragging the gizmo moves the robot, the export downloads the log, refused requests change
nothing.  scripts/test installs chromium and sets CTR_REQUIRE_BROWSER=1, so these never silently skip in CI."""

import math
import os
import time

import httpx
import numpy as np
import pytest
from browser import (
    PAGE_S,
    browser_page,
    canvas_scale,
    chromium_available,
    drag_gizmo_x,
    open_viewer,
    project,
    report_camera,
    wait_until,
)
from PIL import Image

from app.live.server import App
from ctr_core.logschema import read_csv

if not chromium_available():
    if os.environ.get("CTR_REQUIRE_BROWSER"):
        raise RuntimeError("CTR_REQUIRE_BROWSER is set but /usr/bin/chromium is missing")
    pytest.skip("Debian chromium is not installed", allow_module_level=True)


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    app = App(port=0, api_port=0, sessions_dir=tmp_path_factory.mktemp("sessions")).start()
    url = f"http://127.0.0.1:{app.port}/?hideViserLogo"
    with browser_page(url) as cm:
        client = open_viewer(app, cm)
        yield app, cm[1], client
    app.stop()


def test_page_renders_the_robot(live, tmp_path):
    app, page, _ = live
    wait_until(lambda: app.viewer.frames_rendered > 30, 20)
    time.sleep(2.0)
    path = tmp_path / "app.png"
    page.screenshot(path=str(path))
    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    scene = img[:, :800]  # the 3D view (the GUI panel floats on the right)
    assert scene.std() > 5  # not a blank canvas
    # the tubes are drawn in their colours (orange tube 1, blue tube 2, green tube 3), not just the plate
    for colour in ((235, 120, 60), (70, 150, 235), (120, 200, 110)):
        near = np.abs(scene - np.array(colour)).sum(axis=2) < 90
        assert near.sum() > 20, colour
    assert page.get_by_text("Stability-aware").count() >= 1


def test_ticking_stability_aware_reaches_the_server(live):
    app, page, _ = live
    assert app.session.snapshot().stability_aware
    page.get_by_label("Stability-aware").click()
    assert wait_until(lambda: app.session.snapshot().stability_aware is False)
    page.get_by_label("Stability-aware").click()
    assert wait_until(lambda: app.session.snapshot().stability_aware is True)


@pytest.mark.slow
def test_dragging_the_gizmo_moves_the_robot_toward_the_target(live):
    app, page, client = live
    app.session.set_target([0.0, -0.03, 0.045])
    assert wait_until(lambda: app.session.snapshot().error_physical < 1e-4, 20)
    before = app.session.snapshot()
    app.viewer.events.clear()
    for attempt in range(3):  # software WebGL draws the moved gizmo late; a user would simply grab it again
        time.sleep(1.0)
        drag_gizmo_x(app, client, page, pixels=60)
        if wait_until(lambda: any(e[1] == "gizmo-end" for e in app.viewer.events)):
            break
    assert any(e[1] == "gizmo-end" for e in app.viewer.events), f"no drag registered in {attempt + 1} tries"
    moved = app.session.snapshot().target
    dx = moved - before.target
    assert np.linalg.norm(dx) > 2e-3 and abs(dx[0]) > 0.8 * np.linalg.norm(dx)  # along +x, by millimetres
    # the robot follows: its tip ends up at the dragged target
    assert wait_until(lambda: np.linalg.norm(app.session.snapshot().tip_physical - moved) < 1e-4, 30)
    assert app.session.snapshot().tip_physical[0] > before.tip_physical[0] + 1e-3


def _read_export(fmt: str, data: bytes) -> int:
    """Steps in an export, read with each format's own reader."""
    import io
    import json

    if fmt == "csv":
        meta, cols, rows = read_csv(data)
        assert meta["preset"] == "table3" and "stability" in cols and meta["units"]["q_model_r1"] == "m"
        return rows.shape[0]
    if fmt == "parquet":
        import pyarrow.parquet as pq

        t = pq.read_table(io.BytesIO(data))
        assert t.schema.field("q_model_psi1").metadata[b"unit"] == b"rad" and b"ctr_teleop" in t.schema.metadata
        return t.num_rows
    if fmt == "json":
        j = json.loads(data)
        assert len(j["data"]["time"]) == j["rows"]
        return j["rows"]
    if fmt == "mcap":
        from mcap.reader import make_reader

        reader = make_reader(io.BytesIO(data))
        topics = {ch.topic for ch in reader.get_summary().channels.values()}
        assert topics >= {"/log/step", "/events", "/robot", "/tf", "/joint_states", "/stability", "/compliance"}
        steps = [m for _, ch, m in reader.iter_messages(topics=["/log/step"])]
        q = np.frombuffer(steps[-1].data[12:36], "<f4")  # CDR header, time_s, then psi_model_rad[3], r_model_m[3]
        assert np.all(q[3:6] > 0) and np.all(q[3:6] < 0.041)  # exposed lengths in m
        return len(steps)
    j = json.loads(data)  # events.json
    kinds = {e["kind"] for e in j["events"]}
    assert "start" in kinds and "command" in kinds
    return len(j["events"])


@pytest.mark.parametrize("fmt", ["parquet", "csv", "json", "mcap", "events"])
def test_each_export_downloads_and_reads_back(live, tmp_path, fmt):
    app, page, _ = live
    app.session.set_mode(threshold=0.1)  # a command: at least one event besides the start
    app.session.set_mode(threshold=0.0)
    page.get_by_role("tab", name="Export").click()
    name = "events.json" if fmt == "events" else f"log.{fmt}"
    with page.expect_download(timeout=30000) as dl:
        page.get_by_text(f"Download {name}").click()
    path = tmp_path / name
    dl.value.save_as(str(path))
    n = _read_export(fmt, path.read_bytes())
    assert n > (2 if fmt == "events" else 200)
    page.get_by_role("tab", name="Control").click()


def _legend_t(page) -> list[float]:
    """Hover the middle of each plot and read the simulation time its legend shows for the cursor."""
    out = []
    for i in range(page.locator(".uplot").count()):
        plot = page.locator(".uplot").nth(i)  # located afresh: viser re-creates a plot whose series change
        plot.scroll_into_view_if_needed()
        box = plot.locator(".u-over").bounding_box()
        page.mouse.move(box["x"] + 0.5 * box["width"], box["y"] + 0.5 * box["height"])
        time.sleep(0.2)
        out.append(float(plot.locator(".u-legend .u-series").first.locator(".u-value").inner_text()))
    return out


@pytest.mark.slow
def test_plots_show_the_session_on_simulation_time_after_a_tab_switch(live):
    app, page, _ = live
    page.get_by_role("tab", name="Plots").click()  # shown once early, then hidden while the session goes on:
    page.get_by_label("Window").wait_for(timeout=PAGE_S * 1000)  # a hidden chart is 0 px wide and its x range drifted
    page.get_by_role("tab", name="Control").click()  # (static/viewer-extras.js, part 3)
    t_hidden = app.session.snapshot().time_s
    assert wait_until(lambda: app.session.snapshot().time_s > max(5.0, t_hidden + 4.0), 30)
    charts = page.evaluate("() => Object.keys((window.__viserTestpoints || {}).uplots || {}).length")
    assert charts == 3, "viser's window.__viserTestpoints.uplots (the charts viewer-extras.js re-spans) moved"

    def centred():  # each legend at the middle of the last-60-s window, in simulation time (not page seconds)
        now = app.session.snapshot().time_s
        ts = _legend_t(page)
        lo = max(0.0, now - 60.0)
        ok = len(ts) == 3 and all(abs(t - 0.5 * (lo + now)) < 0.15 * (now - lo) + 1.0 and t > 1.0 for t in ts)
        seen.append((ts, now))
        return ok

    for _ in range(2):
        page.get_by_role("tab", name="Plots").click()
        page.get_by_label("Window").wait_for(timeout=PAGE_S * 1000)
        time.sleep(1.0)
        seen = []
        assert wait_until(centred, every=0.5), seen[-1]  # read again while a lagging page catches up
        page.get_by_role("tab", name="Control").click()
        time.sleep(1.0)
    assert app.viewer.plots.history.n > 100


def _field(page, label):
    f = page.get_by_label(label)
    f.click()
    f.press("Control+a")
    return f


def test_threshold_typed_50_applies_once_and_only_on_enter(live):
    app, page, _ = live
    page.get_by_role("tab", name="Control").click()
    app.session.set_mode(threshold=0.0)
    n0 = len(app.session.log.events())
    f = _field(page, "Threshold S*")
    page.keyboard.type("5")
    time.sleep(0.5)
    assert app.session.snapshot().threshold == 0.0  # nothing applied while typing
    page.keyboard.type("0")
    time.sleep(0.5)
    assert app.session.snapshot().threshold == 0.0
    page.keyboard.press("Enter")
    assert wait_until(lambda: app.session.snapshot().threshold == 50.0)
    time.sleep(0.5)
    applied = [e for e in app.session.log.events()[n0:] if e.get("command") == "SetMode"]
    assert [e["threshold"] for e in applied] == [50.0]  # once, and never 5
    assert f.input_value() == "50"
    app.session.set_mode(threshold=0.0)


def test_arrow_keys_step_a_number_field_but_apply_only_on_enter(live):
    """ArrowUp/ArrowDown in the S* field step it by its step (0.05) in the field only; Enter applies the stepped
    value once.  Also fails if the step can no longer be read from Mantine's props (static/viewer-extras.js)."""
    app, page, _ = live
    n0 = _threshold_in_force(app, page, 0.0)
    f = page.get_by_label("Threshold S*")
    f.click()
    steps0 = page.evaluate("() => window.__ctrSteps || 0")
    for key in ("ArrowUp", "ArrowUp", "ArrowUp", "ArrowDown"):
        f.press(key)
    assert page.evaluate("() => window.__ctrSteps || 0") - steps0 == 4, "the field's step was not found"
    assert f.input_value() == "0.1"
    time.sleep(0.8)
    assert app.session.snapshot().threshold == 0.0  # shown, not applied
    f.press("Enter")
    assert wait_until(lambda: app.session.snapshot().threshold == 0.1)
    time.sleep(0.5)
    applied = [e for e in app.session.log.events()[n0:] if e.get("command") == "SetMode"]
    assert [e["threshold"] for e in applied] == [0.1]  # once
    app.session.set_mode(threshold=0.0)


def _threshold_in_force(app, page, value: float) -> int:
    """S* set to ``value`` and shown in the Control tab's field; the number of events recorded so far."""
    page.get_by_role("tab", name="Control").click()
    app.session.set_mode(threshold=value)
    assert wait_until(lambda: page.get_by_label("Threshold S*").input_value() == f"{value:g}")
    return len(app.session.log.events())


def test_a_refused_value_leaves_the_value_in_force(live):
    app, page, _ = live
    n0 = _threshold_in_force(app, page, 0.25)
    f = _field(page, "Threshold S*")
    page.keyboard.type("-3")
    page.keyboard.press("Tab")  # leaving the field commits it: out of range, refused, never clamped
    assert wait_until(lambda: f.input_value() == "0.25")
    time.sleep(0.5)
    assert app.session.snapshot().threshold == 0.25
    refused = [e for e in app.session.log.events()[n0:] if e["kind"] == "refused"]
    assert refused and "outside" in refused[0]["reason"] and refused[0]["values"]["value"] == -3
    assert page.get_by_text("the value in force is kept").count() >= 1
    app.session.set_mode(threshold=0.0)


def test_a_field_left_without_a_number_gets_the_value_in_force_back(live):
    app, page, _ = live
    n0 = _threshold_in_force(app, page, 0.25)
    for text in ("abc", ""):  # letters the field does not take, and a field cleared
        f = _field(page, "Threshold S*")
        page.keyboard.press("Delete")
        page.keyboard.type(text)
        page.keyboard.press("Tab")
        assert wait_until(lambda: f.input_value() == "0.25"), f.input_value()
    time.sleep(0.5)
    assert app.session.snapshot().threshold == 0.25
    assert not [e for e in app.session.log.events()[n0:] if e.get("command") == "SetMode"]  # nothing applied
    app.session.set_mode(threshold=0.0)


def test_keyboard_moves_the_target_not_the_camera(live):
    app, page, client = live
    app.session.set_target([0.0, -0.03, 0.045])
    page.evaluate(
        "() => { window.__kd = []; window.addEventListener('keydown', e => window.__kd.push(e.key + ' ' + e.target.tagName + ' ' + e.defaultPrevented)); }"
    )
    no_field = "() => !document.activeElement.matches('input, textarea, select, [contenteditable]')"

    def blurred():
        # a press in the 3D view takes the keyboard from any field.  The previous test's refused field gets its
        # value back from the server a moment later, and a lagging page handles a press late: press again while
        # a field still has the keyboard, as a user whose first click landed while the page was updating would
        if page.evaluate(no_field):
            return True
        page.mouse.click(400, 450)
        return False

    assert wait_until(blurred, every=1.0), page.evaluate("() => document.activeElement.outerHTML")
    cam0 = np.asarray(client.camera.position).copy()
    t0 = app.session.snapshot().target.copy()
    for key in ("ArrowRight", "ArrowRight", "ArrowRight", "ArrowUp", "PageUp", "PageUp"):
        page.keyboard.press(key)
    page.keyboard.press("Shift+ArrowLeft")  # ×5
    expect = t0 + np.array([3.0 - 5.0, 1.0, 2.0]) * 1e-3
    ok = wait_until(lambda: np.allclose(app.session.snapshot().target, expect, atol=1e-12))
    assert ok, (
        (app.session.snapshot().target - t0) * 1e3,
        page.evaluate(
            "() => [window.__ctrPresses, window.__kd, typeof window.__CTR_TELEOP__, document.activeElement.outerHTML]"
        ),
    )
    time.sleep(0.5)
    np.testing.assert_allclose(client.camera.position, cam0, atol=1e-9)  # the camera did not move


@pytest.mark.slow
def test_a_click_on_the_workspace_in_the_3d_view_goes_there_without_a_snap(live):
    """Maps tab: Compute the workspace, Show it in the 3D view; a real click on a connected cell of the half-plane
    (projected from the browser's own camera) drives the tip to that cell, stability-aware, without a snap."""
    app, page, client = live
    app.session.home()
    assert wait_until(lambda: app.session.snapshot().error_physical < 2e-4, 20)
    page.get_by_role("tab", name="Maps").click()
    page.get_by_role("button", name="Compute the workspace").click()
    v = app.viewer.maps.workspace
    assert wait_until(lambda: v.data is not None, 180), "the live workspace was not computed"
    page.get_by_label("Show it in the 3D view").click()
    assert wait_until(lambda: v.plane is not None)
    time.sleep(1.0)
    report_camera(client, page)  # project with the camera the page draws with
    phi = v.plane_phi
    d = v.data
    tip = app.session.snapshot().tip_physical
    # a connected cell on the screen (left of the panel), 10 mm or more from the tip, its gizmo and the robot
    R = z = x = y = None
    scale = canvas_scale(client, page)
    for i, j in np.argwhere(d["classes"] == 3):
        Rc, zc = (i + 0.5) * d["cell"], d["z0"] + (j + 0.5) * d["cell"]
        p = np.array([Rc * math.cos(phi), Rc * math.sin(phi), zc])
        px, py = project(client, p, scale)
        if 60 < px < 820 and 60 < py < 740 and np.linalg.norm(p - tip) > 10e-3 and Rc > np.hypot(*tip[:2]) + 5e-3:
            R, z, x, y = Rc, zc, px, py
            break
    assert R is not None, "no connected cell of the half-plane is on the screen"
    snaps = len(app.session.snapshot().snaps)
    near = d["cell"] * 1e3  # the click lands inside the cell: within a cell of its centre

    def landed():
        return abs(v.num_R.value - R * 1e3) < near and abs(v.num_z.value - z * 1e3) < near

    for _attempt in range(3):  # a lagging page may not have drawn the plane yet: a user would simply click again
        page.mouse.click(x, y)
        if wait_until(landed, PAGE_S / 3):
            break
    assert landed(), ((v.num_R.value, v.num_z.value), (R * 1e3, z * 1e3))
    target = v.target_for(v.num_R.value, v.num_z.value, phi)
    assert wait_until(lambda: np.allclose(app.session.snapshot().target, target, atol=1e-9))
    assert wait_until(lambda: app.session.snapshot().error_physical < 0.5e-3, 30), "the tip did not arrive"
    s = app.session.snapshot()
    assert len(s.snaps) == snaps and s.stability_aware
    page.get_by_label("Show it in the 3D view").click()
    assert wait_until(lambda: v.plane is None)


def test_a_robot_at_rest_is_not_sent_again(live):
    """Each scene update makes every open view render for a while (software WebGL: a frame is tens of ms): the
    meshes of a robot at rest, which still creeps by micrometres in its null space, are not sent again, and a
    moving robot's are sent in every frame that draws a new pose of it."""
    app, _, _ = live
    api = app.viewer.server.scene
    sent, poses = [], []
    real, draw = api._queue_scene_message, app.viewer.scene.draw

    def counting(message):
        if getattr(message, "name", "").startswith("/robot/tube"):
            sent.append(message.name)
        return real(message)

    def drawing(snap):  # the physical backbone each frame draws (it changes with the loop's display periods)
        poses.append(np.asarray(snap.backbone_physical).tobytes())
        return draw(snap)

    # From Reset (home, exactly), as a robot met after the earlier tests may still be unwinding in its null space
    # (~1 deg/s of psi_1 after the click test): that robot moves, and its meshes are rightly sent.
    app.session.reset()
    app.session.set_target([0.0, -0.03, 0.045])
    assert wait_until(lambda: app.session.snapshot().error_physical < 1e-6, 20)
    time.sleep(0.5)
    q0 = app.session.snapshot().q_physical.copy()
    api._queue_scene_message = counting
    try:
        time.sleep(2.0)
        at_rest = len(sent)
        crept = np.abs(app.session.snapshot().q_physical - q0).max()
        sent.clear()
        app.viewer.scene.draw = drawing
        app.session.set_target([0.01, -0.03, 0.05])  # 11 mm away
        arrived = wait_until(lambda: app.session.snapshot().error_physical < 1e-4)
        moving = len(sent)
    finally:
        api._queue_scene_message = real
        del app.viewer.scene.draw  # the class's method again
    n = app.session.snapshot().n
    new = sum(a != b for a, b in zip(poses, poses[1:]))  # frames that drew a pose the frame before did not
    assert crept < 1e-4, crept  # the test's premise: the robot is at rest (rad or m, per joint, over the 2 s)
    assert at_rest <= n, at_rest  # at most one redraw in 2 s (the creep passes 0.01 mm once)
    # Sent in every frame that draws a new pose, but for the last (it may have crept less than the 0.01 mm that
    # counts as a move).  Counted by poses, not frames or seconds: a loaded host's loop publishes fewer poses than
    # the view draws frames (one CI run: 8 frames, 5 poses), and the view cannot send what it was not given.
    assert arrived and new >= 2 and moving >= n * (new - 1), (moving, new, len(poses))


@pytest.mark.slow
def test_the_camera_follows_the_robot_and_reset_view_frames_it(live):
    """A target far up and to the side leaves the part of the view the panel leaves free: the camera is moved (not
    turned) to bring it back, and the tip with it; unticked, "Follow the robot" leaves the camera alone; Reset
    view puts the camera back on the framing of the robot as it stands."""
    from app.live.view.follow import box, view_coords

    app, page, client = live
    page.get_by_role("tab", name="Control").click()
    follow = app.viewer.scene.follow
    assert follow.on

    def where(p):
        c = client.camera
        return view_coords(c.position, c.wxyz, c.fov, c.image_width, c.image_height, p)

    app.session.set_target([0.0, -0.03, 0.045])
    assert wait_until(lambda: app.session.snapshot().error_physical < 1e-4, 20)
    time.sleep(1.5)
    report_camera(client, page)  # the page's own camera, not the pose the server computed for its last move
    moves, wxyz = follow.moves, np.asarray(client.camera.wxyz).copy()
    far = np.array([0.03, -0.02, 0.062])
    x, y = where(far)
    left, right, half = box(client.camera.image_width)
    assert not (left <= x <= right and abs(y) <= half), (x, y)  # the test's premise: it leaves the free part
    app.session.set_target(far)
    assert wait_until(lambda: follow.moves > moves)
    assert wait_until(lambda: app.session.snapshot().error_physical < 1e-4, 20)
    time.sleep(1.0)
    report_camera(client, page)

    def centred():
        xy = where(app.session.snapshot().tip_physical)
        return xy is not None and abs(xy[0] - (left + right) / 2) < 0.05 and abs(xy[1]) < 0.05

    assert wait_until(centred), where(app.session.snapshot().tip_physical)
    assert np.allclose(np.abs(np.dot(client.camera.wxyz, wxyz)), 1.0, atol=1e-6)  # moved, not turned

    page.get_by_label("Follow the robot").click()
    assert wait_until(lambda: not follow.on)
    moves, cam = follow.moves, np.asarray(client.camera.position).copy()
    app.session.set_target([0.0, -0.03, 0.045])
    assert wait_until(lambda: app.session.snapshot().error_physical < 1e-4, 20)
    time.sleep(1.0)
    assert follow.moves == moves and np.allclose(client.camera.position, cam, atol=1e-9)

    page.get_by_role("button", name="Reset view").click()
    pos, look = app.viewer.scene.framing(app.session.snapshot())
    assert wait_until(lambda: np.allclose(client.camera.position, pos, atol=1e-4)), (
        client.camera.position,
        pos,
    )
    assert np.allclose(client.camera.look_at, look, atol=1e-4)
    page.get_by_label("Follow the robot").click()
    assert wait_until(lambda: follow.on)


def test_refused_request_leaves_the_state_unchanged(live):
    app, page, _ = live
    before = app.session.snapshot()
    r = httpx.post(app.api_url + "api/target", json={"x": 5000.0, "y": 0.0, "z": 0.0})
    assert r.status_code == 422 and "1000" in str(r.json()["detail"])  # outside the ±1000 mm box
    r = httpx.post(
        app.api_url + "api/target", content=b'{"x": NaN, "y": 0, "z": 1}', headers={"content-type": "application/json"}
    )
    assert r.status_code == 422
    time.sleep(0.3)
    after = app.session.snapshot()
    np.testing.assert_array_equal(after.target, before.target)
    np.testing.assert_allclose(np.asarray(app.viewer.gizmo.position), before.target, atol=1e-9)
    assert after.time_s > before.time_s and after.failures == before.failures  # still running, no failure


def test_a_page_on_another_origin_cannot_drive_the_robot(live, tmp_path):
    """A real page from another origin (another port of 127.0.0.1) tries what a malicious site would: no-cors
    POSTs that need no preflight, and the viewer's websocket.  Nothing changes; the viewer refuses the socket."""
    import http.server
    import threading

    from app.live.server import free_port

    app, viewer_page, _client = live
    api = f"http://127.0.0.1:{app.api_port}"
    (tmp_path / "evil.html").write_text(
        "<script>\n"
        f"fetch('{api}/api/pause?paused=true', {{method: 'POST', mode: 'no-cors'}});\n"
        f"fetch('{api}/api/reset', {{method: 'POST', mode: 'no-cors'}});\n"
        f"fetch('{api}/api/target', {{method: 'POST', mode: 'no-cors', headers: {{'content-type': 'text/plain'}},"
        " body: JSON.stringify({x: 9, y: 9, z: 40})});\n"
        "window.wsState = 'pending';\n"
        f"const ws = new WebSocket('ws://127.0.0.1:{app.port}', ['viser-v' + '{__import__('viser').__version__}']);\n"
        "ws.onclose = (e) => { window.wsState = 'closed ' + e.code; };\n"
        "</script>"
    )
    port = free_port()
    handler = lambda *a: http.server.SimpleHTTPRequestHandler(*a, directory=str(tmp_path))  # noqa: E731
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", port), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    refused0 = sum(n for (kind, _), n in app.viewer.guard.refused.items() if kind == "handshake")
    with httpx.Client(base_url=api, timeout=10.0) as c:
        before = c.get("/api/state").json()
        try:
            page = viewer_page.context.new_page()  # the same browser, a tab on another origin
            page.goto(f"http://127.0.0.1:{port}/evil.html")
            assert wait_until(lambda: page.evaluate("window.wsState") != "pending")
            assert page.evaluate("window.wsState").startswith("closed")
            time.sleep(0.5)
            page.close()
        finally:
            httpd.shutdown()
        after = c.get("/api/state").json()
    assert not after["paused"] and after["target_mm"] == before["target_mm"]
    assert after["time_s"] > before["time_s"]  # not reset: time went on
    assert sum(n for (kind, _), n in app.viewer.guard.refused.items() if kind == "handshake") == refused0 + 1


@pytest.mark.parametrize("which", ["landing", "docs", "viewer"])
def test_no_request_leaves_the_machine(live, which):
    """Every page loads all it needs from this server: on a lab network without internet /docs still works."""
    app, viewer_page, _client = live
    url = {
        "landing": f"http://127.0.0.1:{app.api_port}/",
        "docs": f"http://127.0.0.1:{app.api_port}/docs",
        "viewer": f"http://127.0.0.1:{app.port}/",
    }[which]
    requests = []
    page = viewer_page.context.new_page()
    page.on("request", lambda r: requests.append(r.url))
    try:
        page.goto(url)
        if which == "docs":  # Swagger UI rendered the API from the local bundle
            page.get_by_text("/api/target").first.wait_for(timeout=20000)
        else:
            page.wait_for_load_state("networkidle", timeout=20000)
    finally:
        page.close()
    foreign = [u for u in requests if not u.startswith(("http://127.0.0.1:", "ws://127.0.0.1:", "data:", "blob:"))]
    assert requests and not foreign, foreign


@pytest.mark.slow
def test_maps_for_two_and_four_tubes(live):
    """Two tubes: the S and σ_C curves over θ_2; four tubes: the map of the pair chosen in the page."""
    from test_tubefile import robot

    app, page, _ = live
    api = app.api_url
    try:
        httpx.put(api + "api/robot", json=robot(2)).raise_for_status()
        page.get_by_role("tab", name="Maps").click()
        assert wait_until(
            lambda: app.viewer.maps.plot_curve_s.visible and len(app.viewer.maps.plot_curve_s.data[0]) > 40, 30
        )
        page.get_by_text("S over θ_2 (two tubes)").wait_for(timeout=PAGE_S * 1000)
        assert not app.viewer.maps.img_s.visible and not app.viewer.maps.dd_pair.visible
        S = app.viewer.maps.plot_curve_s.data[1]
        np.testing.assert_allclose(S, np.float32(app.viewer.heatmaps.map.stability[:, 0]))
        httpx.put(api + "api/robot", json=robot(4)).raise_for_status()
        assert wait_until(
            lambda: app.viewer.maps.dd_pair.visible and len(app.viewer.maps.dd_pair.options) == 3, 30
        )  # 2-3 2-4 3-4
        page.get_by_label("Map pair").click()
        page.get_by_role("option", name="θ_2 × θ_4").click()
        assert wait_until(lambda: app.viewer.heatmaps.map is not None and app.viewer.heatmaps.map.pair == (2, 4), 30)
        assert wait_until(lambda: "held: θ_3" in app.viewer.maps.md_maps.content)
        assert app.viewer.maps.img_s.visible and not app.viewer.maps.plot_curve_s.visible
    finally:
        httpx.put(api + "api/preset", json={"preset": "table3"}).raise_for_status()
        page.get_by_role("tab", name="Control").click()


@pytest.mark.slow
def test_hanging_a_mass_and_dragging_the_force_arrow(live, tmp_path):
    """The Tip load folder: Hang the mass bends the physical robot (the readout gives the deflection beside C_f·f),
    the force arrow's handle dragged with the mouse changes the force, Remove the load takes it off."""
    app, page, client = live
    assert wait_until(lambda: app.session.kernels.status == "ready", 300)  # the loaded model compiles at start
    app.session.set_target([0.0, -0.03, 0.045])
    assert wait_until(lambda: app.session.snapshot().error_physical < 1e-4, 20)
    page.get_by_role("tab", name="Control").click()
    page.get_by_text("Tip load").click()
    page.get_by_role("button", name="Hang the mass").click()
    f = np.array([0.0, -0.050 * 9.81, 0.0])
    assert wait_until(lambda: (s := app.session.snapshot()).load_deflection is not None and np.allclose(s.tip_force, f))
    assert wait_until(lambda: page.get_by_text("linear C_f·f").count() >= 1)
    snap = app.session.snapshot()
    assert np.linalg.norm(snap.load_deflection) > 1e-3  # 50 g bends this robot by millimetres
    time.sleep(1.0)
    page.screenshot(path=str(tmp_path / "load.png"))
    page.get_by_label("Drag a force arrow").click()
    assert wait_until(lambda: app.viewer.scene.load_handle.visible)
    app.viewer.events.clear()
    for attempt in range(3):
        time.sleep(1.0)
        drag_gizmo_x(app, client, page, pixels=40, handle=app.viewer.scene.load_handle)
        if wait_until(lambda: any(e[1] == "load-end" for e in app.viewer.events)):
            break
    assert any(e[1] == "load-end" for e in app.viewer.events), f"no drag of the arrow in {attempt + 1} tries"
    assert wait_until(lambda: app.session.snapshot().tip_force[0] > 0.05)  # dragged along +x: a +x force
    page.get_by_role("button", name="Remove the load").click()
    assert wait_until(lambda: app.session.snapshot().tip_force is None)
    page.get_by_label("Drag a force arrow").click()


def test_uploading_a_scene_mesh_draws_it_and_reports_the_clearance(live, tmp_path):
    """The Scene folder's upload button, with a real file chooser: the mesh is placed (mm, the offset typed),
    drawn, and the readout and /api/state give the clearance; a file that is not a mesh is refused in one line."""
    import trimesh

    app, page, _ = live
    app.session.set_target([0.0, -0.03, 0.045])
    assert wait_until(lambda: app.session.snapshot().error_physical < 1e-4, 20)
    tip = app.session.snapshot().tip_physical * 1e3
    trimesh.creation.box(extents=(10.0, 10.0, 4.0)).export(tmp_path / "wall.stl")
    (tmp_path / "junk.stl").write_bytes(b"not a mesh at all, just words" * 4)
    page.get_by_role("tab", name="Control").click()
    page.get_by_text("Scene (anatomy, obstacles)").click()
    page.get_by_role("button", name="Load a mesh (STL, OBJ, PLY)").wait_for(timeout=PAGE_S * 1000)
    with page.expect_file_chooser() as fc:
        page.get_by_role("button", name="Load a mesh (STL, OBJ, PLY)").click()
    fc.value.set_files(str(tmp_path / "junk.stl"))
    assert wait_until(lambda: page.get_by_text("scene file junk.stl: holds no triangles").count() >= 1)
    assert app.session.clearance.scene is None
    assert any(e["kind"] == "refused" and e["what"] == "scene upload" for e in app.session.log.events())
    app.viewer.control.vec_scene_offset.value = (tip[0] + 8.0, tip[1], tip[2])  # the wall's −x face 3 mm beside the tip
    with page.expect_file_chooser() as fc:
        page.get_by_role("button", name="Load a mesh (STL, OBJ, PLY)").click()
    fc.value.set_files(str(tmp_path / "wall.stl"))
    assert wait_until(lambda: app.session.clearance.latest is not None)
    assert app.session.clearance.scene.name == "wall.stl"
    assert 2.0 < app.session.clearance.latest.clearance_m * 1e3 < 3.0
    with httpx.Client(base_url=app.api_url, timeout=10.0) as c:
        assert 2.0 < c.get("/api/state").json()["clearance_mm"] < 3.0
    assert wait_until(lambda: page.get_by_text("clearance to wall.stl").count() >= 1)
    time.sleep(1.0)
    page.screenshot(path=str(tmp_path / "scene.png"))
    page.get_by_role("button", name="Remove the scene").click()
    assert wait_until(lambda: app.session.clearance.scene is None)


def test_the_tube_set_editor_checks_applies_and_downloads(live):
    """The Tubes tab: a bad edit is refused naming the tube and the field; a good one is checked (valid, can it
    snap) and applied (the robot restarts at home with it, in a new session log); the download link carries the
    text."""
    import base64

    app, page, _ = live
    page.get_by_role("tab", name="Tubes").click()
    box = page.locator("textarea").first  # the Tube file field
    box.wait_for(timeout=PAGE_S * 1000)
    text = box.input_value()
    assert "[[tube]]" in text and "outer_diameter_mm" in text
    bad = text.replace("outer_diameter_mm = 1.1", "outer_diameter_mm = -1.1", 1)
    box.fill(bad)
    box.press("Tab")
    page.get_by_role("button", name="Check").click()
    assert wait_until(lambda: page.get_by_text("tube 1").filter(has_text="outer_diameter_mm").count() >= 1)
    lines = text.splitlines()
    lines[0] = 'name = "editor robot"'
    good = "\n".join(lines)
    box.fill(good)
    box.press("Tab")
    page.get_by_role("button", name="Check").click()
    assert wait_until(lambda: page.get_by_text("Valid, 3 tubes").count() >= 1, 120)  # the check searches r too
    assert page.get_by_text("It can snap").count() >= 1  # the Table 3 tubes do snap
    href = page.get_by_text("Download this tube file").get_attribute("href")
    assert base64.b64decode(href.split(",", 1)[1]).decode() == good
    old_log = app.session.log.path
    page.get_by_role("button", name="Apply (restart at home, new log)").click()
    assert wait_until(lambda: app.session.snapshot().preset == "editor robot")
    assert app.session.log.path != old_log
    assert wait_until(lambda: app.session.log.rows > 0)
    first = app.session.log.table().slice(0, 1)  # the new log starts with the robot at home
    r0 = [first.column(f"q_model_r{i}").to_numpy()[0] for i in (1, 2, 3)]
    np.testing.assert_allclose(r0, [0.02, 0.02, 0.02], atol=1e-7)
    app.session.set_preset("table3")
    page.get_by_role("tab", name="Control").click()


def test_an_empty_scene_file_is_refused_each_time_it_is_chosen(live, tmp_path):
    """The same file chosen twice is uploaded twice (static/viewer-extras.js part 4), and an empty one is refused
    with its reason each time; the guard keeps no state for an upload without parts."""
    app, page, _ = live
    page.get_by_role("tab", name="Control").click()
    empty = tmp_path / "empty.stl"
    empty.write_bytes(b"")

    def refusals():
        return [e for e in app.session.log.events() if e["kind"] == "refused" and "empty.stl" in e["reason"]]

    for k in (1, 2):
        page.locator("input[type=file]").first.set_input_files(str(empty))
        assert wait_until(lambda: len(refusals()) == k), refusals()
    assert "holds no triangles" in refusals()[-1]["reason"]
    assert page.get_by_text("holds no triangles").count() >= 1
    assert app.guard._transfers == {}
