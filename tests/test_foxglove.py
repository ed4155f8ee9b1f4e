"""The live Foxglove bridge (app/live/foxglove/bridge.py): a real App with ``foxglove_port``, a real WebSocket client speaking
Foxglove's protocol (tests/foxglove_client.py), protobuf messages decoded from the schemas the server advertises."""

import json
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from browser import wait_until
from foxglove_client import FoxgloveClient
from websockets.exceptions import InvalidStatus

from app.live.api.access import Access
from app.live.foxglove import messages as fm
from app.live.server import App

TOKEN = "fox-token"
TOPICS = ["/robot", "/tf", "/joint_states", "/stability", "/compliance", "/events"]


@pytest.fixture(scope="module")
def fox(tmp_path_factory):
    a = App(port=0, api_port=0, sessions_dir=tmp_path_factory.mktemp("sessions"), token=TOKEN, foxglove_port=0)
    a.start()
    yield a
    a.stop()


def _client(app, **kw) -> FoxgloveClient:
    c = FoxgloveClient(f"ws://127.0.0.1:{app.bridge.port}/?token={TOKEN}", **kw)
    c.pump(5.0, until=lambda: len(c.channels) >= len(TOPICS))
    return c


def test_a_client_sees_the_robot_as_the_log_records_it(fox):
    c = _client(fox)
    try:
        assert c.server_info["name"] == "ctr-teleop" and "clientPublish" in c.server_info["capabilities"]
        schemas = {ch["topic"]: (ch["encoding"], ch["schemaName"]) for ch in c.channels.values()}
        assert schemas == {
            "/robot": ("protobuf", "foxglove.SceneUpdate"),
            "/tf": ("protobuf", "foxglove.FrameTransforms"),
            "/joint_states": ("protobuf", "foxglove.JointStates"),
            "/stability": ("json", "ctr_teleop.Stability"),
            "/compliance": ("json", "ctr_teleop.Compliance"),
            "/events": ("json", "ctr_teleop.Event"),
        }
        c.subscribe(TOPICS)
        c.pump(1.5)
        robots = c.messages("/robot")
        assert len(c.messages("/tf")) > 10  # 30 Hz
        assert 1 <= len(robots) < 10  # a robot at rest on its target is not sent again (its entities persist)
        su = next(m for _, m in reversed(robots) if m.entities)
        robot = su.entities[0]
        assert robot.id == "robot" and robot.frame_id == "base" and len(robot.lines) == 3
        ts = robot.timestamp.seconds + robot.timestamp.nanos * 1e-9  # the step's simulation time

        def table_through_ts():
            # a snapshot's time is the time after its step (the step's row is stamped with its start), so the row
            # at ts is the next step's: the log's table once it has that row
            t = fox.session.log.table()
            return t if t.column("time").to_numpy().max() >= ts else None

        table = wait_until(table_through_ts, 20.0)
        assert table is not None, "the log never recorded the step at the snapshot's time"
        k = int(np.argmin(np.abs(table.column("time").to_numpy() - ts)))
        assert table.column("time")[k].as_py() == pytest.approx(ts, abs=1e-9)
        logged_tip = [table.column(f"tip_physical_{a}")[k].as_py() for a in "xyz"]
        end = robot.lines[0].points[-1]  # tube 1, the innermost, ends at the tip
        np.testing.assert_allclose([end.x, end.y, end.z], logged_tip, atol=1e-6)  # the log stores float32
        d = fox.session.snapshot().outer_diameters
        assert [ln.thickness for ln in robot.lines] == pytest.approx(list(d))  # as wide as the tubes
        tf = c.messages("/tf")[-1][1].transforms
        assert [(t.parent_frame_id, t.child_frame_id) for t in tf] == [("world", "base"), ("base", "tip")]
        joints = {j.name: j.position for j in c.messages("/joint_states")[-1][1].joints}
        assert set(joints) == {f"{p}{j}{i}" for p in ("", "model/") for j in ("psi", "r") for i in (1, 2, 3)}
        stab = c.messages("/stability")[-1][1]
        assert stab["S"] > 0 and "S_star" in stab and stab["stability_aware"] is True
        comp = c.messages("/compliance")[-1][1]
        assert comp["sigma_c_mm_per_n"] == pytest.approx(comp["sigma_c_m_per_n"] * 1e3)
        # log time is the wall clock
        assert abs(c.received[-1][1] * 1e-9 - time.time()) < 5.0
    finally:
        c.close()


def test_a_target_published_on_target_moves_the_robot_and_refusals_are_events(fox):
    c = _client(fox)
    try:
        c.subscribe(["/events"])
        cid = c.advertise("/target")
        c.pump(0.3)
        goal = np.array([0.012, -0.006, 0.062])
        c.publish(cid, {"x": goal[0], "y": goal[1], "z": goal[2]})
        assert wait_until(lambda: np.linalg.norm(fox.session.snapshot().tip_physical - goal) < 0.5e-3, 20.0)
        np.testing.assert_allclose(fox.session.snapshot().target, goal)
        c.publish(cid, b"not json")
        c.publish(cid, b"[" * 100_000)  # nested deeper than Python's JSON parser recurses
        c.publish(cid, {"x": float("nan"), "y": 0.0, "z": 0.05})
        c.publish(cid, {"x": 5.0, "y": 0.0, "z": 0.05})  # outside the accepted box, as POST /api/target refuses it
        c.pump(2.0, until=lambda: len(c.status) >= 4)
        assert len(c.status) >= 4 and all(s["level"] == 1 for s in c.status)  # warnings
        reasons = [
            e["reason"] for e in fox.session.log.events() if e["kind"] == "refused" and "target" in e.get("what", "")
        ]
        assert sum("not JSON" in r for r in reasons) >= 2 and any("finite" in r for r in reasons)
        assert any("outside the accepted box" in r for r in reasons)
        c.pump(1.0)
        live = [m["reason"] for _, m in c.messages("/events") if m.get("kind") == "refused"]
        assert any("not JSON" in r for r in live)  # the events log, as it happens
        np.testing.assert_allclose(fox.session.snapshot().target, goal)  # nothing refused was applied
    finally:
        c.close()


def test_the_gate_applies_the_other_ports_rules(fox):
    port = fox.bridge.port
    with pytest.raises(InvalidStatus) as e:
        FoxgloveClient(f"ws://127.0.0.1:{port}/")  # no token
    assert e.value.response.status_code == 401
    with pytest.raises(InvalidStatus) as e:
        FoxgloveClient(f"ws://127.0.0.1:{port}/?token={TOKEN}", origin="http://evil.example")
    assert e.value.response.status_code == 403
    c = _client(fox, origin="https://app.foxglove.dev")  # the Foxglove web app
    assert len(c.channels) == len(TOPICS)
    c.close()
    assert fox.bridge.errors == 0 and fox.session.running


def test_the_handshake_rules_without_a_token():
    acc = Access.for_host("127.0.0.1", [8080, 8000, 8765])
    assert acc.foxglove_refusal({"host": "127.0.0.1:8765"}) is None
    assert acc.foxglove_refusal({"host": "localhost:8765", "origin": "https://app.foxglove.dev"}) is None
    assert acc.foxglove_refusal({"host": "evil.example:8765"})[0] == 400  # DNS rebinding
    assert acc.foxglove_refusal({"host": "127.0.0.1:8765", "origin": "null"})[0] == 403


def test_the_scene_mesh_and_the_ellipsoid_are_drawn_to_scale():
    box = SimpleNamespace(vertices=np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0]]), faces=np.array([[0, 1, 2]]))
    su = _decoded(fm.scene_entity(box, 1.5))
    tri = su.entities[0].triangles[0]
    assert su.entities[0].id == "scene" and [(p.x, p.y) for p in tri.points] == [(0, 0), (0.01, 0), (0, 0.01)]
    assert list(tri.indices) == [0, 1, 2]
    C = np.diag([2e-3, 1e-3, 5e-4])  # m/N
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90° about z
    snap = SimpleNamespace(time_s=0.0, compliance_f=R @ C @ R.T, tip_physical=np.array([0, 0, 0.05]))
    e = _decoded(
        fm.SceneUpdate(entities=[fm.SceneEntity(spheres=[fm.ellipsoid(snap.tip_physical, snap.compliance_f, 0.5)])])
    )
    e = e.entities[0].spheres[0]
    q = e.pose.orientation
    Rq = _rotation(q.x, q.y, q.z, q.w)
    axes = Rq @ np.diag([e.size.x, e.size.y, e.size.z]) / 2  # the semi-axes, columns
    np.testing.assert_allclose(np.abs(axes @ axes.T), np.abs(R @ (0.5 * C) ** 2 @ R.T), atol=1e-12)


def _decoded(msg):
    """An SDK message encoded, then decoded with protobuf from the schema the SDK advertises for it."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    schema = type(msg).get_schema()
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name)).FromString(msg.encode())


def _rotation(x, y, z, w):
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_events_reach_the_events_channel_as_they_happen(fox):
    c = _client(fox)
    try:
        c.subscribe(["/events"])
        c.pump(0.5)
        fox.session.set_mode(threshold=0.25)
        c.pump(3.0, until=lambda: any(m.get("kind") == "command" for _, m in c.messages("/events")))
        cmds = [m for _, m in c.messages("/events") if m.get("kind") == "command"]
        assert cmds and json.dumps(cmds[-1])  # the line of events.jsonl, as JSON
        assert Path(fox.session.log.path, "events.jsonl").read_text().count("\n") >= len(cmds)
    finally:
        fox.session.set_mode(threshold=0.0)
        c.close()
