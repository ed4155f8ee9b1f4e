"""The FastAPI service over real HTTP, against a running App (control thread + viser + API in this process)."""

import httpx
import pytest
from browser import wait_until

from ctr_core.logschema import read_csv


@pytest.fixture
def client(app):
    with httpx.Client(base_url=app.api_url, timeout=10.0) as c:
        c.post("/api/reset")
        c.put(
            "/api/mode", json={"stability_aware": True, "compliance": "off", "threshold": 0.0, "priority": "tracking"}
        )
        yield c


def test_health_docs_landing_page(client, app):
    h = client.get("/api/health").json()
    assert h["status"] == "ok" and h["running"] and h["viewer_url"] == app.viewer_url
    assert client.get("/docs").status_code == 200
    spec = client.get("/openapi.json").json()
    for path in (
        "/api/health",
        "/api/state",
        "/api/target",
        "/api/mode",
        "/api/gains",
        "/api/trajectory",
        "/api/reset",
        "/api/log.csv",
        "/api/log.json",
    ):
        assert path in spec["paths"], path
    page = client.get("/").text
    assert "/docs" in page and "/api/log.csv" in page and "landing.js" in page
    assert client.get("/static/landing.js").status_code == 200


def test_state_has_the_documented_fields(client):
    s = client.get("/api/state").json()
    for key in (
        "time_s",
        "q",
        "target_mm",
        "tip_mm",
        "model_tip_mm",
        "stability",
        "sigma_c_mm_per_n",
        "stability_aware",
        "compliance",
        "threshold",
        "snaps",
    ):
        assert key in s, key
    assert s["preset"] == "table3" and s["compliance"] == "off" and s["stability_aware"] is True
    t0 = s["time_s"]
    assert wait_until(lambda: client.get("/api/state").json()["time_s"] > t0 + 0.2)  # it runs in real time


def test_target_moves_the_robot(client):
    r = client.post("/api/target", json={"x": 5.0, "y": -25.0, "z": 50.0})
    assert r.status_code == 200 and r.json()["target_mm"] == pytest.approx([5.0, -25.0, 50.0])
    assert wait_until(lambda: client.get("/api/state").json()["error_mm"] < 0.01, 15)
    s = client.get("/api/state").json()
    assert s["tip_mm"] == pytest.approx([5.0, -25.0, 50.0], abs=0.01)


@pytest.mark.parametrize(
    "method, path, body",
    [
        ("post", "/api/target", {"x": float("nan"), "y": 0, "z": 50}),
        ("post", "/api/target", {"x": 1e9, "y": 0, "z": 50}),
        ("post", "/api/target", {"x": 1, "y": 0}),
        ("post", "/api/target", {"x": "a", "y": 0, "z": 50}),
        ("put", "/api/mode", {"compliance": "sideways"}),
        ("put", "/api/mode", {"threshold": 1e6}),
        ("put", "/api/mode", {"unknown": True}),
        ("put", "/api/mode", {"priority": "compliance first"}),
        ("put", "/api/gains", {"a0": -5}),
        ("put", "/api/gains", {"zeta": 1}),
        ("post", "/api/trajectory", {"kind": "regulation", "point_mm": [0, 0]}),
        ("post", "/api/trajectory", {"kind": "torus", "duration_s": -1}),
        ("post", "/api/trajectory", {"kind": "spiral"}),
    ],
)
def test_refused_requests_change_nothing(client, method, path, body):
    before = client.get("/api/state").json()
    if body.get("x") != body.get("x"):  # NaN: httpx refuses to encode it, so send the JSON text Python writes
        r = client.request(
            method.upper(), path, content=b'{"x": NaN, "y": 0, "z": 50}', headers={"content-type": "application/json"}
        )
    else:
        r = getattr(client, method)(path, json=body)
    assert 400 <= r.status_code < 500
    assert "detail" in r.json()
    after = client.get("/api/state").json()
    for key in ("target_mm", "stability_aware", "compliance", "threshold", "gains", "preset", "trajectory"):
        assert after[key] == before[key], key


def test_malformed_body_is_a_422(client):
    r = client.post("/api/target", content=b"garbage", headers={"content-type": "application/json"})
    assert r.status_code == 422
    assert client.get("/api/health").json()["status"] == "ok"  # and the server is still there


def test_mode_gains_trajectory_and_log(client):
    s = client.put("/api/mode", json={"compliance": "max"}).json()
    assert s["compliance"] == "max" and s["stability_aware"] is True  # a subset changes only itself
    s = client.put("/api/mode", json={"stability_aware": False, "threshold": 0.1}).json()
    assert not s["stability_aware"] and s["threshold"] == 0.1 and s["compliance"] == "max"
    s = client.put("/api/gains", json={"aS": 12.0}).json()
    assert s["gains"]["aS"] == 12.0
    client.put("/api/gains", json={"aS": 10.0})
    s = client.post("/api/trajectory", json={"kind": "torus", "duration_s": 5}).json()
    assert s["trajectory"] == "torus"
    s = client.post("/api/trajectory", json={"kind": "none"}).json()
    assert s["trajectory"] is None
    s = client.post("/api/reset").json()
    assert s["snaps"] == 0 and s["q"]["r_mm"] == pytest.approx([20, 20, 20])
    r = client.get("/api/log.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    meta, cols, rows = read_csv(r.content)
    assert rows.shape[0] > 100 and meta["preset"] == "table3"
    j = client.get("/api/log.json").json()
    assert j["rows"] >= rows.shape[0] and j["columns"] == cols and len(j["data"]["time"]) == j["rows"]


def test_several_clients_see_one_robot(app, client):
    with httpx.Client(base_url=app.api_url, timeout=10.0) as other:
        client.post("/api/target", json={"x": 2.0, "y": -20.0, "z": 52.0})
        assert other.get("/api/state").json()["target_mm"] == pytest.approx([2.0, -20.0, 52.0])


def test_gui_handles_drive_the_same_session(app, client):
    """In-process GUI: setting a handle runs its callback, which enqueues the command for the control thread."""
    v = app.viewer.control
    v.cb_aware.value = False
    assert wait_until(lambda: client.get("/api/state").json()["stability_aware"] is False)
    v.dd_comp.value = "minimise"
    assert wait_until(lambda: client.get("/api/state").json()["compliance"] == "min")
    v.num_thr.value = 0.25
    assert wait_until(lambda: client.get("/api/state").json()["threshold"] == 0.25)
    v.num_gains["aS"].value = 11.0
    assert wait_until(lambda: client.get("/api/state").json()["gains"]["aS"] == 11.0)
    v.num_gains["aS"].value = 10.0
    # API changes show in the GUI (the render thread syncs the handles)
    client.put("/api/mode", json={"stability_aware": True})
    assert wait_until(lambda: v.cb_aware.value is True)
    assert app.viewer.frames_rendered > 0 and len(app.viewer.scene._tube_handles) == 3
