"""The server against hostile and unlucky clients: other web sites, raw websocket messages, huge bodies, a full
disk, busy ports, unusable sessions folders.  Each attack is made for real (HTTP, raw websockets) and must be
refused or survived with nothing changed."""

import errno
import os
import socket
import subprocess
import sys
import time

import httpx
import msgspec
import numpy as np
import pytest
import viser
from browser import wait_until
from conftest import run_steps
from websockets.sync.client import connect

from app.live.api import exports as exports_api
from app.live.control import formats
from app.live.server import App, free_port
from ctr_core.logschema import read_csv

EVIL = "http://evil.example"


@pytest.fixture
def api(app):
    with httpx.Client(base_url=app.api_url, timeout=10.0) as c:
        c.post("/api/pause?paused=false")
        c.post("/api/reset")
        yield c


# ---------------------------------------------------------------------- cross-site requests (HTTP)
@pytest.mark.parametrize("route", ["/api/pause?paused=true", "/api/reset", "/api/home", "/api/resync"])
@pytest.mark.parametrize(
    "headers",
    [{"Origin": EVIL}, {"Origin": "null"}, {"Sec-Fetch-Site": "cross-site"}],
    ids=["evil-origin", "null-origin", "sec-fetch-cross-site"],
)
def test_cross_site_posts_are_refused_and_change_nothing(api, route, headers):
    before = api.get("/api/state").json()
    r = api.post(route, headers=headers)
    assert r.status_code == 403 and "cross-site" in r.json()["detail"]
    after = api.get("/api/state").json()
    assert not after["paused"] and after["trajectory"] == before["trajectory"]


@pytest.mark.parametrize("route", ["/api/log.csv", "/api/log.json", "/api/log.parquet", "/api/events.json"])
def test_cross_site_gets_of_exports_are_refused_before_anything_is_built(api, app, route, monkeypatch):
    built = []  # the log's exports start in the server (app/live/api/exporting.py), the events are made there
    for module, name in ((exports_api, "export"), (formats, "events_json")):
        real = getattr(module, name)
        monkeypatch.setattr(module, name, lambda *a, _real=real, **k: built.append(1) or _real(*a, **k))
    for headers in ({"Origin": EVIL}, {"Sec-Fetch-Site": "cross-site"}):
        r = api.get(route, headers=headers)
        assert r.status_code == 403 and "cross-site" in r.json()["detail"]
    assert built == []  # refused at the door: the server made nothing
    for headers in ({}, {"Origin": app.viewer_url.rstrip("/")}, {"Sec-Fetch-Site": "same-site"}):
        assert api.get(route, headers=headers).status_code == 200  # a script, the viewer's page, its links
    assert len(built) == 3
    assert api.get("/api/state", headers={"Origin": EVIL}).status_code == 200  # cheap reads stay readable


def test_own_origins_and_plain_clients_pass(api, app):
    for origin in (app.api_url.rstrip("/"), app.viewer_url.rstrip("/"), None):
        h = {"Origin": origin} if origin else {}
        assert api.post("/api/pause?paused=true", headers=h).status_code == 200
        assert api.post("/api/pause?paused=false", headers=h).status_code == 200


def test_dns_rebinding_host_is_refused(api):
    for method, route in (("GET", "/api/state"), ("GET", "/api/log.csv"), ("POST", "/api/reset")):
        r = api.request(method, route, headers={"Host": "evil.example:8000"})
        assert r.status_code == 400 and "Host" in r.json()["detail"]


def test_the_viewer_port_serves_its_page_only_to_its_own_hosts(app):
    """DNS rebinding on the viewer's port: a foreign Host gets a 400 before the page, as on the API's."""
    with httpx.Client(base_url=app.viewer_url, timeout=10.0) as v:
        page = v.get("/")
        assert page.status_code == 200 and "__CTR_TELEOP__" in page.text
        for host in ("evil.example", f"evil.example:{app.port}", f"localhost.evil.example:{app.port}"):
            r = v.get("/", headers={"Host": host})
            assert r.status_code == 400 and "not one this server serves" in r.text, (host, r.status_code)
            assert "__CTR_TELEOP__" not in r.text


def test_huge_bodies_get_413_at_once(api):
    big = b'{"x": 1, "y": 2, "z": ' + b"1" * (2 << 20) + b"}"
    r = api.post("/api/target", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413

    def chunks():  # no Content-Length: counted as it arrives
        for _ in range(40):
            yield b" " * 65536

    r = api.post("/api/target", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413
    assert api.get("/api/health").json()["status"] == "ok"


@pytest.mark.parametrize(
    "route,body",
    [
        ("/api/target", {"x": "5", "y": 0, "z": 50}),
        ("/api/target", {"x": True, "y": 0, "z": 50}),
        ("/api/target", {"x": 0, "y": 0, "z": False}),
        ("/api/mode", {"threshold": "0.5"}),
        ("/api/mode", {"stability_aware": 1}),
        ("/api/mode", {"stability_aware": "true"}),
        ("/api/mode", {"threshold": 1e308}),
        ("/api/gains", {"aS": "10"}),
        ("/api/preset", {"preset": "table5"}),
    ],
)
def test_no_coercion_no_out_of_range(api, route, body):
    before = api.get("/api/state").json()
    method = api.post if route == "/api/target" else api.put
    r = method(route, json=body)
    assert r.status_code == 422, r.text
    after = api.get("/api/state").json()
    assert after["target_mm"] == before["target_mm"] and after["threshold"] == before["threshold"]
    assert after["stability_aware"] == before["stability_aware"] and after["preset"] == before["preset"]


def test_exports_stream_from_disk(api):
    time.sleep(0.5)
    with api.stream("GET", "/api/log.json") as r:
        assert r.status_code == 200 and "content-length" not in r.headers  # streamed, not built in memory
        data = b"".join(r.iter_bytes())
    j = msgspec.json.decode(data)
    assert j["rows"] and all(len(j["data"][c]) == j["rows"] for c in j["columns"])
    with api.stream("GET", "/api/log.csv") as r:
        body = b"".join(r.iter_bytes())
    meta, cols, rows = read_csv(body)
    assert rows.shape[0] >= j["rows"] and body.endswith(b"\n")  # whole lines only


# ---------------------------------------------------------------------- token (servers beyond loopback)
@pytest.mark.slow
def test_token_guards_api_and_viewer(tmp_path):
    a = App(port=0, api_port=0, sessions_dir=tmp_path, token="s3cret-token").start()
    try:
        with httpx.Client(base_url=a.api_url, timeout=10.0) as c:
            assert c.get("/api/state").status_code == 401
            assert c.post("/api/reset").status_code == 401
            assert c.get("/api/state", headers={"Authorization": "Bearer wrong"}).status_code == 401
            assert c.get("/api/state", headers={"Authorization": "Bearer s3cret-token"}).status_code == 200
            r = c.get("/view?token=s3cret-token", follow_redirects=False)
            assert r.status_code == 303 and r.headers["location"] == a.viewer_url
            assert "ctr_token=s3cret-token" in r.headers["set-cookie"] and "HttpOnly" in r.headers["set-cookie"]
            # a name for this machine that was not enumerated at start (a lab's DNS name): same-origin is fine
            own = {"Authorization": "Bearer s3cret-token", "Host": f"mylab-pc.local:{a.api_port}"}
            r = c.post("/api/pause?paused=false", headers={**own, "Origin": f"http://mylab-pc.local:{a.api_port}"})
            assert r.status_code == 200
            r = c.post("/api/pause?paused=false", headers={**own, "Origin": EVIL})
            assert r.status_code == 403
        assert a.open_url.endswith("/view?token=s3cret-token")
        origin = a.viewer_url.rstrip("/")
        assert _handshake(a, origin) == "refused"  # right origin, no cookie
        assert _handshake(a, origin, cookie="ctr_token=s3cret-token") == "open"
    finally:
        a.stop()


# ---------------------------------------------------------------------- raw websocket clients
def _ws(app, origin=None, cookie=None):
    headers = {"Origin": origin or app.viewer_url.rstrip("/")}
    if cookie:
        headers["Cookie"] = cookie
    return connect(
        f"ws://127.0.0.1:{app.port}",
        subprotocols=[f"viser-v{viser.__version__}"],
        additional_headers=headers,
        max_size=None,
        open_timeout=10,
    )


def _handshake(app, origin, cookie=None) -> str:
    with _ws(app, origin, cookie) as ws:
        t0 = time.monotonic()
        try:
            while time.monotonic() - t0 < 2.0:
                ws.recv(timeout=0.5)
        except TimeoutError:
            pass
        except Exception:
            return "refused" if ws.close_code == 1008 else f"closed {ws.close_code}"
        return "open"


def _send(ws, type_, **fields):
    ws.send(msgspec.msgpack.encode({"type": type_, **fields}))


CAMERA = dict(
    wxyz=[1.0, 0.0, 0.0, 0.0],
    position=[0.1, 0.1, 0.1],
    fov=1.0,
    near=0.01,
    far=10.0,
    image_height=600,
    image_width=800,
    look_at=[0.0, 0.0, 0.05],
    up_direction=[0.0, 0.0, 1.0],
)


def _hello(app, ws, camera=None):
    """What a page sends first (its camera): viser counts a client as connected from then on."""
    n = len(app.viewer.server.get_clients())
    _send(ws, "ViewerCameraMessage", **(camera or CAMERA))
    assert wait_until(lambda: len(app.viewer.server.get_clients()) > n)


def test_foreign_origin_websocket_is_closed_before_any_state(app):
    with _ws(app, EVIL) as ws:
        got = []
        try:
            while True:
                got.append(ws.recv(timeout=3))
        except Exception:
            pass
        assert ws.close_code == 1008 and len(got) == 0
    assert any(k[0] == "handshake" for k in app.viewer.guard.refused)


def test_a_client_cannot_replace_callbacks_or_send_nan(app, api):
    v, c = app.viewer, app.viewer.control
    pause = c.btn_pause._impl.uuid
    thr = c.num_thr._impl.uuid
    with _ws(app) as ws:
        _hello(app, ws)
        _send(ws, "GuiUpdateMessage", uuid=pause, updates={"update_cb": []})
        _send(ws, "GuiUpdateMessage", uuid=thr, updates={"sync_cb": "x"})
        _send(ws, "GuiUpdateMessage", uuid=thr, updates={"value": float("nan")})
        _send(ws, "GuiUpdateMessage", uuid=thr, updates={"value": "0.5"})
        _send(ws, "GuiUpdateMessage", uuid=thr, updates={"value": 50.0})  # beyond max: refused, never clamped
        _send(ws, "TransformControlsDragStartMessage", name="/target")
        _send(ws, "TransformControlsUpdateMessage", name="/target", wxyz=[1, 0, 0, 0], position=[float("nan"), 0, 0.05])
        _send(ws, "TransformControlsDragEndMessage", name="/target")
        _send(ws, "ShareUrlRequest")
        assert wait_until(lambda: sum(v.guard.refused.values()) >= 7)
        assert v.guard.restored >= 3  # the NaN, "0.5" and 50 for S*: the client is shown S* in force again
        # the controls still work for everyone: a normal click pauses, a normal value changes S*
        _send(ws, "GuiUpdateMessage", uuid=pause, updates={"value": True})
        assert wait_until(lambda: api.get("/api/state").json()["paused"])
        _send(ws, "GuiUpdateMessage", uuid=thr, updates={"value": 0.25})
        assert wait_until(lambda: api.get("/api/state").json()["threshold"] == 0.25)
    assert c.btn_pause._impl.update_cb and callable(c.num_thr._impl.sync_cb)
    assert np.all(np.isfinite(v.gizmo.position))
    reasons = {why for _, why in v.guard.refused}
    assert {
        "only a control's value may be updated",
        "not a finite number",
        "gizmo pose not finite or out of range",
    } <= reasons
    api.post("/api/pause?paused=false")
    api.put("/api/mode", json={"threshold": 0.0})


def test_a_nan_camera_is_dropped(app):
    with _ws(app) as ws:
        _hello(app, ws)
        cid = max(app.viewer.server.get_clients())
        _send(ws, "ViewerCameraMessage", **{**CAMERA, "position": [float("nan"), 0.0, 0.1]})
        time.sleep(0.3)
        assert np.all(np.isfinite(app.viewer.server.get_clients()[cid].camera.position))


def test_a_malformed_message_closes_only_its_own_connection(app, api):
    with _ws(app) as bad, _ws(app) as good:
        _hello(app, good)
        bad.send(b"\xc1 not msgpack")
        with pytest.raises(Exception):  # the server closes the bad connection, perhaps before the second message
            _send(bad, "NoSuchMessage")
            for _ in range(10_000):
                bad.recv(timeout=5)
        _send(good, "GuiUpdateMessage", uuid=app.viewer.control.btn_pause._impl.uuid, updates={"value": True})
        assert wait_until(lambda: api.get("/api/state").json()["paused"])
    api.post("/api/pause?paused=false")


def test_scene_clicks_reach_only_the_node_that_takes_them(app):
    """A click message is passed on only for the workspace's half-plane, with a finite ray (client_guard.py)."""
    click = dict(instance_index=None, screen_pos=[0.5, 0.5], modifier=None)
    with _ws(app) as ws:
        _hello(app, ws)
        _send(ws, "SceneNodeClickMessage", name="/plate", ray_origin=[0.1, 0, 0.1], ray_direction=[-1, 0, 0], **click)
        _send(
            ws, "SceneNodeClickMessage", name="/workspace", ray_origin=[float("nan"), 0, 0], ray_direction=[1, 0, 0],
            **click,
        )  # fmt: skip
        reasons = lambda: {why for (kind, why) in app.viewer.guard.refused if kind == "SceneNodeClickMessage"}  # noqa: E731
        assert wait_until(
            lambda: reasons() >= {"click on a node that takes none", "click ray not finite or out of range"}
        )


def test_gizmo_update_without_a_drag_is_dropped_and_the_gizmo_follows_the_api(app, api):
    v = app.viewer
    with _ws(app) as ws:
        _hello(app, ws)
        _send(ws, "TransformControlsUpdateMessage", name="/target", wxyz=[1, 0, 0, 0], position=[0.01, 0.0, 0.05])
        assert wait_until(lambda: ("TransformControlsUpdateMessage", "gizmo update outside a drag") in v.guard.refused)
        assert not v.scene.dragging
        api.post("/api/target", json={"x": 3.0, "y": -2.0, "z": 45.0})
        assert wait_until(lambda: np.allclose(v.gizmo.position, [0.003, -0.002, 0.045], atol=1e-9))
        # a real drag still moves the target
        _send(ws, "TransformControlsDragStartMessage", name="/target")
        _send(ws, "TransformControlsUpdateMessage", name="/target", wxyz=[1, 0, 0, 0], position=[0.004, 0.0, 0.05])
        _send(ws, "TransformControlsDragEndMessage", name="/target")
        assert wait_until(lambda: np.allclose(api.get("/api/state").json()["target_mm"], [4.0, 0.0, 50.0]))


def test_a_drags_messages_are_handled_in_their_order_with_their_own_poses(app, api):
    """Twenty drags of start, two updates and end sent back to back: the view handles each drag's messages in the
    order they came, each with the pose its message carried, ends not dragging, and the target is the last pose.
    (viser runs a plain callback later in a thread pool, where an end could overtake an update, or an update read
    a pose the render thread had put back after the end; app/live/view/scene.py's gizmo callback is awaited.)"""
    import time

    v = app.viewer

    def gizmo_events(since):
        return [
            (e[1], round(float(e[2][0]) * 1e3, 6))
            for e in list(v.scene.events)
            if e[0] >= since and e[1].startswith("gizmo-")
        ]

    with _ws(app) as ws:
        _hello(app, ws)
        for k in range(20):
            x1, x2 = 4.0 + k, 5.0 + k  # mm
            since = time.perf_counter()
            _send(ws, "TransformControlsDragStartMessage", name="/target")
            for x in (x1, x2):
                _send(
                    ws,
                    "TransformControlsUpdateMessage",
                    name="/target",
                    wxyz=[1, 0, 0, 0],
                    position=[x * 1e-3, 0.0, 0.05],
                )
            _send(ws, "TransformControlsDragEndMessage", name="/target")
            assert wait_until(lambda: len(gizmo_events(since)) >= 4)
            got = gizmo_events(since)
            x0 = got[0][1]  # the start carries the pose the gizmo had
            assert got == [("gizmo-start", x0), ("gizmo-update", x1), ("gizmo-update", x2), ("gizmo-end", x2)]
            assert not v.scene.dragging
            assert wait_until(lambda: np.allclose(api.get("/api/state").json()["target_mm"], [x2, 0.0, 50.0]))


# ---------------------------------------------------------------------- a full disk
def test_a_full_disk_holds_the_robot_says_so_and_loses_nothing(sess, monkeypatch):
    import app.live.control.log as logmod

    run_steps(sess, 60)
    sess.log.flush()
    real_write = os.write

    short = {"last": False}

    def full(fd, data):  # the disk takes part of what it is given, then refuses (ENOSPC)
        if fd != sess.log._fd:
            return real_write(fd, data)
        if short["last"] or len(data) < 8:
            short["last"] = False
            raise OSError(errno.ENOSPC, "No space left on device")
        short["last"] = True
        return real_write(fd, data[: len(data) // 2])

    monkeypatch.setattr(logmod.os, "write", full)
    run_steps(sess, 5)  # recorded: in the log's buffer until its writer writes them
    sess.log.flush()  # the writer's next flush (every FLUSH_S): the disk takes half a line, then refuses
    run_steps(sess, 1)  # the robot then holds
    s = sess.snapshot()
    assert sess.log.error and "No space left" in sess.log.error
    assert any("cannot be written" in p for p in s.problems)
    t_hold = s.time_s
    run_steps(sess, 20)
    assert sess.snapshot().time_s == t_hold  # held: no step that could not be recorded
    body = sess.log.part_path(sess.log._part, "csv").read_bytes()
    assert body.endswith(b"\n")  # the torn half-line was cut back
    monkeypatch.setattr(logmod.os, "write", real_write)
    sess._loop._log_retry = 0.0
    run_steps(sess, 10)
    sess.log.flush()
    assert sess.log.error is None and not sess.snapshot().problems
    assert sess.snapshot().time_s > t_hold
    _, _, rows = read_csv(formats.csv_bytes(sess.log))
    assert rows.shape[0] == sess.log.rows  # every recorded step is on disk, none twice
    t = rows[:, 0]
    assert np.all(np.diff(t) > 0)


def _disk_full(monkeypatch, log):
    """From now on the disk refuses every write to ``log``'s file (ENOSPC); returns a function that frees it."""
    import app.live.control.log as logmod

    real_write = os.write

    def full(fd, data):
        if fd == log._fd:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_write(fd, data)

    monkeypatch.setattr(logmod.os, "write", full)
    return lambda: monkeypatch.setattr(logmod.os, "write", real_write)


@pytest.fixture(scope="module")
def thread_app(tmp_path_factory):
    """A served App whose loop is a thread of this process, so a test can make its log's disk full."""
    a = App(port=0, api_port=0, sessions_dir=tmp_path_factory.mktemp("sessions"), process=False).start()
    yield a
    a.stop()


def test_health_reports_degraded_with_the_reason(thread_app, monkeypatch):
    app = thread_app
    api = httpx.Client(base_url=app.api_url, timeout=10.0)
    free = _disk_full(monkeypatch, app.session.log)
    assert wait_until(lambda: any("No space left" in r for r in api.get("/api/health").json()["reasons"]))
    h = api.get("/api/health").json()
    assert h["status"] == "degraded" and h["running"]
    time.sleep(0.1)  # the period whose row failed to write may still be publishing
    t = api.get("/api/state").json()["time_s"]
    time.sleep(0.3)
    assert api.get("/api/state").json()["time_s"] == t  # held
    free()
    assert wait_until(lambda: not any("No space" in r for r in api.get("/api/health").json()["reasons"]))
    assert wait_until(lambda: api.get("/api/state").json()["time_s"] > t)  # going again


def test_last_error_clears_when_the_failure_ends(sess, monkeypatch):
    import app.live.control.period as loopmod

    real = loopmod.control_period
    inject = {"fail": False}

    def failing_when_asked(*a, **k):
        # only this session's steps: the module's running app calls the same function from its own thread
        if inject["fail"] and a[1] is sess._loop.robot.plant:
            inject["fail"] = False
            raise RuntimeError("injected failure")
        return real(*a, **k)

    monkeypatch.setattr(loopmod, "control_period", failing_when_asked)
    run_steps(sess, 2)
    s = sess.snapshot()
    assert s.last_error is None and not s.problems, s.problems
    inject["fail"] = True
    run_steps(sess, 1)
    s = sess.snapshot()
    assert "injected failure" in (s.last_error or "") and sess.failures == 1, (s.last_error, s.problems)
    assert any("injected failure" in p for p in s.problems)
    run_steps(sess, 2)
    assert sess.snapshot().last_error is None and sess.failures == 1
    assert any("injected failure" in m for _, m in sess._loop.errors)  # kept in the history


# ---------------------------------------------------------------------- start-up faults (a real process)
def _serve(*args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "app.cli", "serve", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


@pytest.mark.parametrize("which", ["--port", "--api-port"])
@pytest.mark.slow
def test_a_busy_port_is_one_clear_error_and_no_file(tmp_path, which):
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    port = busy.getsockname()[1]
    try:
        other = "--api-port" if which == "--port" else "--port"
        r = _serve(which, str(port), other, str(free_port()), "--sessions-dir", str(tmp_path / "s"))
    finally:
        busy.close()
    assert r.returncode == 2, r.stdout + r.stderr
    assert f"port {port}" in r.stderr and "in use" in r.stderr and "Traceback" not in r.stderr + r.stdout
    assert not (tmp_path / "s").exists() or not any((tmp_path / "s").iterdir())


@pytest.mark.parametrize("kind", ["file", "under-a-file"])
def test_an_unusable_sessions_folder_is_one_clear_error(tmp_path, kind):
    f = tmp_path / "afile"
    f.write_text("x")
    target = f if kind == "file" else f / "sub"
    r = _serve("--port", str(free_port()), "--api-port", str(free_port()), "--sessions-dir", str(target))
    assert r.returncode == 2 and "session logs" in r.stderr and "Traceback" not in r.stderr + r.stdout


def test_the_page_shows_what_is_degraded(thread_app, monkeypatch):
    app = thread_app
    free = _disk_full(monkeypatch, app.session.log)
    md = app.viewer.md_problems
    assert wait_until(lambda: md.visible and "No space left" in md.content)
    free()
    assert wait_until(lambda: not md.visible)


@pytest.mark.slow
def test_a_server_beyond_loopback_warns_prints_its_address_and_a_token(tmp_path):
    p = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--host", "0.0.0.0", "--port", str(free_port())]
        + ["--api-port", str(free_port()), "--sessions-dir", str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    lines = []
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120:
            line = p.stdout.readline()
            lines.append(line)
            if line.strip().startswith("token"):
                break
    finally:
        p.terminate()
        p.wait(30)
    out = "".join(lines)
    assert "WARNING" in out and "beyond this machine" in out, out
    view = next(ln for ln in lines if "3D view" in ln)
    assert "/view?token=" in view and "0.0.0.0" not in view
    token = next(ln for ln in lines if ln.strip().startswith("token")).split()[2]
    assert len(token) >= 20 and token in view
