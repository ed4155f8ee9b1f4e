"""Scene meshes and the robot's clearance to them (app/obstacles.py) against an independent computation: points
sampled on the tubes' surfaces (rings around the centreline, in the model's own frames) and the exact distance
from a point to an axis-aligned box, written here."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from app.obstacles import SceneError, SceneMesh, centreline_samples
from ctr_core import presets, solve

Q = np.array([0.4, -0.6, 0.2, 24e-3, 18e-3, 16e-3])


def box_distance(points, lo, hi):
    """Signed distance from points (m,3) to the box [lo, hi] (negative inside), exactly."""
    c, h = (lo + hi) / 2, (hi - lo) / 2
    d = np.abs(points - c) - h
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=1)
    inside = np.minimum(d.max(axis=1), 0.0)
    return outside + inside


def surface_points(st, tube_ends, diameters, ds=0.1e-3, rings=48):
    """Points on the robot's outer surface: circles of the outermost tube's radius around the centreline."""
    s = np.arange(0.0, st.backbone_s[-1], ds)
    pts = np.column_stack([np.interp(s, st.backbone_s, st.backbone[:, a]) for a in range(3)])
    k = np.clip(np.searchsorted(st.backbone_s, s), 0, len(st.backbone_s) - 1)
    R = st.backbone_rotations[k]  # the Bishop frame at (the node after) s: columns x, y span the cross-section
    rho = np.array([max(d / 2 for e, d in zip(tube_ends, diameters) if si <= e + 1e-12) for si in s])
    phi = np.linspace(0, 2 * np.pi, rings, endpoint=False)
    ring = np.cos(phi)[None, :, None] * R[:, None, :, 0] + np.sin(phi)[None, :, None] * R[:, None, :, 1]
    return (pts[:, None, :] + rho[:, None, None] * ring).reshape(-1, 3)


@pytest.fixture(scope="module")
def robot():
    ts = presets.get("table3")
    st = solve(ts, Q)
    ends = np.asarray(st.beta) + np.array([t.length for t in ts])
    return st, ends, np.array([t.outer_diameter for t in ts])


def placed_box(robot, gap):
    """A 10 × 10 × 4 mm box beside the robot's tip, ``gap`` [m] from its centreline along +x (at the tip height)."""
    st, _ends, _d = robot
    tip = st.tip_position
    lo = np.array([tip[0] + gap, tip[1] - 5e-3, tip[2] - 6e-3])
    hi = lo + np.array([10e-3, 10e-3, 4e-3])
    box = trimesh.creation.box(extents=hi - lo)
    box.apply_translation((lo + hi) / 2)
    return SceneMesh(box, "box"), lo, hi


@pytest.mark.parametrize("gap_mm", [3.0, 1.0, 0.4, -0.3])
def test_clearance_matches_sampled_tube_surfaces_against_an_exact_box_distance(robot, gap_mm):
    st, ends, dia = robot
    scene, lo, hi = placed_box(robot, gap_mm * 1e-3)
    c = scene.clearance(st.backbone, st.backbone_s, ends, dia)
    ref = box_distance(surface_points(st, ends, dia), lo, hi).min()
    assert abs(c.clearance_m - ref) < 1e-4, (c.clearance_m, ref)  # the 0.1 mm
    assert c.contact == (ref <= 0.0)
    # the points it names are where it says: the mesh point on the box, the robot point on the centreline
    assert abs(box_distance(c.mesh_point[None], lo, hi)[0]) < 1e-9
    assert np.linalg.norm(c.robot_point - st.tip_position) < 8e-3


def test_a_centreline_inside_a_closed_mesh_is_a_penetration_deeper_than_the_radius(robot):
    """A 10 × 10 × 4 mm box with the tip 1 mm inside its −x face: the centreline enters it.  The clearance is the
    deepest surface point's signed distance, as sampled."""
    st, ends, dia = robot
    lo = st.tip_position + np.array([-1e-3, -5e-3, -2e-3])
    hi = lo + np.array([10e-3, 10e-3, 4e-3])
    box = trimesh.creation.box(extents=hi - lo)
    box.apply_translation((lo + hi) / 2)
    c = SceneMesh(box).clearance(st.backbone, st.backbone_s, ends, dia)
    assert c.contact and c.inside and c.clearance_m < -dia[0] / 2
    ref = box_distance(surface_points(st, ends, dia), lo, hi).min()
    assert abs(c.clearance_m - ref) < 1e-4, (c.clearance_m, ref)


def test_no_contact_far_from_the_robot(robot):
    st, ends, dia = robot
    box = trimesh.creation.box(extents=(5e-3, 5e-3, 5e-3))
    box.apply_translation((0.1, 0.1, 0.1))
    c = SceneMesh(box).clearance(st.backbone, st.backbone_s, ends, dia)
    assert not c.contact and c.clearance_m > 0.09


def test_a_file_in_mm_is_placed_by_the_transform(tmp_path, robot):
    st, ends, dia = robot
    box = trimesh.creation.box(extents=(10.0, 10.0, 4.0))  # millimetres, centred at the origin
    path = tmp_path / "box.stl"
    box.export(path)
    tip = st.tip_position * 1e3
    offset = (tip[0] + 1.0 + 5.0, tip[1], tip[2] - 4.0)  # 1 mm beyond the tip along +x, as placed_box(1 mm)
    scene = SceneMesh.load(path, units="mm", offset_mm=offset)
    ref_scene, lo, hi = placed_box(robot, 1e-3)
    a = scene.clearance(st.backbone, st.backbone_s, ends, dia)
    b = ref_scene.clearance(st.backbone, st.backbone_s, ends, dia)
    assert a.clearance_m == pytest.approx(b.clearance_m, abs=1e-9)
    rotated = SceneMesh.load(path, units="mm", offset_mm=offset, rotate_deg=(0, 0, 90))
    np.testing.assert_allclose(np.ptp(rotated.mesh.vertices, axis=0), [10e-3, 10e-3, 4e-3], atol=1e-12)


def test_centreline_samples_take_the_outermost_radius(robot):
    st, ends, dia = robot
    pts, s, rho = centreline_samples(st.backbone, st.backbone_s, ends, dia)
    assert np.all(np.diff(s) <= 0.5e-3 + 1e-12)
    order = np.argsort(ends)
    for i, e in enumerate(np.sort(ends)):
        j = order[i]
        beyond = s > e + 1e-9
        assert np.all(rho[beyond] < dia[j] / 2 + 1e-15)  # past a tube's end, that tube is not the surface
    assert rho[0] == dia.max() / 2


@pytest.mark.parametrize(
    "make, kwargs, words",
    [
        (lambda p: None, {}, "cannot be read"),
        (lambda p: p.with_suffix(".xyz1").write_bytes(b"x"), {"suffix": ".xyz1"}, "not one of"),
        (lambda p: p.write_bytes(b"this is not an stl at all" * 3), {}, "not a readable STL mesh|holds no triangles"),
        (lambda p: p.write_bytes(b""), {}, "not a readable STL mesh|holds no triangles"),
        (lambda p: trimesh.creation.box(extents=(10, 10, 10)).export(p), {"units": "m"}, "wrong --scene-units"),
        (lambda p: trimesh.creation.box(extents=(10, 10, 10)).export(p), {"offset_mm": (0, np.nan, 0)}, "finite"),
        (lambda p: trimesh.creation.box(extents=(10, 10, 10)).export(p), {"units": "inch"}, "units must be one of"),
    ],
)
def test_bad_scene_files_get_one_clear_line(tmp_path, make, kwargs, words):
    kwargs = dict(kwargs)
    path = tmp_path / ("scene" + kwargs.pop("suffix", ".stl"))
    make(path)
    with pytest.raises(SceneError, match=words) as err:
        SceneMesh.load(path, **kwargs)
    assert "\n" not in str(err.value)


@pytest.mark.slow
def test_a_served_app_reports_clearance_and_contact_and_logs_them(tmp_path):
    """serve --scene: /api/state's clearance_mm follows the robot (over real HTTP), contact starts and ends as the
    robot moves into and out of the mesh, each an event, and the log's clearance column holds the values."""
    import httpx
    from browser import wait_until

    from app.live.server import App

    ts = presets.get("table3")
    home = solve(ts, [0, 0, 0, 0.02, 0.02, 0.02])
    tip = home.tip_position
    box = trimesh.creation.box(extents=(10.0, 10.0, 4.0))  # mm
    path = tmp_path / "wall.stl"
    box.export(path)
    # a wall 4 mm thick whose −x face is 3 mm beside the tip at home, at the tip's height
    scene = SceneMesh.load(path, offset_mm=(tip[0] * 1e3 + 3.0 + 5.0, tip[1] * 1e3, tip[2] * 1e3))
    app = App(port=0, api_port=0, sessions_dir=tmp_path / "s", scene=scene, foxglove_port=0).start()
    try:
        _the_foxglove_client_gets_the_scene(app, scene)
        with httpx.Client(base_url=app.api_url, timeout=10.0) as c:
            st = wait_until(lambda: (j := c.get("/api/state").json())["clearance_mm"] is not None and j, 10)
            assert st["scene"]["scene"] == "wall.stl" and not st["contact"]
            assert 3.0 - 0.6 < st["clearance_mm"] < 3.0  # 3 mm minus the outer tube's radius at the tip
            c.post("/api/target", json={"x": tip[0] * 1e3 + 4.0, "y": tip[1] * 1e3, "z": tip[2] * 1e3})
            st = wait_until(lambda: (j := c.get("/api/state").json())["contact"] and j, 20)
            assert st["clearance_mm"] < 0
            c.post("/api/target", json={"x": tip[0] * 1e3, "y": tip[1] * 1e3, "z": tip[2] * 1e3})
            assert wait_until(lambda: not c.get("/api/state").json()["contact"], 20)
        events = [e["kind"] for e in app.session.log.events()]
        assert "scene" in events and events.count("contact") >= 1 and events.count("contact_end") >= 1
        col = app.session.log.table().column("clearance").to_numpy()
        assert np.isfinite(col[-1]) and np.nanmin(col) < 0 < np.nanmax(col)
        with httpx.Client(base_url=app.api_url, timeout=10.0) as c:  # in contact again, then the scene removed
            c.post("/api/target", json={"x": tip[0] * 1e3 + 4.0, "y": tip[1] * 1e3, "z": tip[2] * 1e3})
            assert wait_until(lambda: c.get("/api/state").json()["contact"], 20)
        app.session.clearance.set_scene(None)
        ends = [e for e in app.session.log.events() if e["kind"] == "contact_end"]
        assert ends[-1]["reason"] == "the scene was removed" and ends[-1]["scene"] == "wall.stl"
        assert [e["kind"] for e in app.session.log.events()].count("contact") == len(ends)  # every contact ended
    finally:
        app.stop()


def _the_foxglove_client_gets_the_scene(app, scene):
    """A Foxglove client subscribing to /robot gets the scene mesh (app/live/foxglove/bridge.py), in metres, by index."""
    from foxglove_client import FoxgloveClient

    c = FoxgloveClient(f"ws://127.0.0.1:{app.bridge.port}/")
    try:
        c.pump(5.0, until=lambda: "/robot" in {ch["topic"] for ch in c.channels.values()})
        c.subscribe(["/robot"])
        c.pump(5.0, until=lambda: any(e.id == "scene" for _, m in c.messages("/robot") for e in m.entities))
        ent = next(e for _, m in c.messages("/robot") for e in m.entities if e.id == "scene")
        tri = ent.triangles[0]
        got = np.array([[p.x, p.y, p.z] for p in tri.points])
        np.testing.assert_allclose(got, scene.vertices, atol=1e-12)
        assert len(tri.indices) == 3 * len(scene.faces) == 36
    finally:
        c.close()


def test_simulate_with_a_scene_logs_the_clearance_of_every_step(tmp_path, capsys):
    import json

    from app.cli import main
    from ctr_core.logschema import read_csv

    ts = presets.get("table3")
    tip = solve(ts, [0, 0, 0, 0.02, 0.02, 0.02]).tip_position * 1e3
    trimesh.creation.box(extents=(10.0, 10.0, 4.0)).export(tmp_path / "wall.stl")
    out = tmp_path / "run"
    args = ["simulate", "--trajectory", "regulate", "--point", f"{tip[0] + 4},{tip[1]},{tip[2]}", "--duration", "0.5"]
    scene = ["--scene", str(tmp_path / "wall.stl"), "--scene-offset", f"{tip[0] + 8},{tip[1]},{tip[2]}"]
    assert main(args + scene + ["--out", str(out)]) == 0
    assert "min clearance" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scene"] == "wall.stl" and summary["min_clearance_mm"] < 0 and len(summary["contacts"]) == 1
    _meta, names, rows = read_csv((out / "log.csv").read_bytes())
    col = rows[:, names.index("clearance")]
    assert np.all(np.isfinite(col)) and col[0] > 2e-3  # starts 3 mm away, less the tube's radius
    assert main(args + ["--scene", str(tmp_path / "missing.stl"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "missing.stl: cannot be read" in err and "Traceback" not in err


def test_a_mesh_over_the_face_limit_is_refused(tmp_path, monkeypatch):
    import app.obstacles as ob

    trimesh.creation.icosphere(subdivisions=2, radius=5.0).export(tmp_path / "ball.stl")  # 320 faces
    monkeypatch.setattr(ob, "MAX_FACES", 100)
    with pytest.raises(SceneError, match="320 faces, more than 100"):
        SceneMesh.load(tmp_path / "ball.stl")
    monkeypatch.setattr(ob, "MAX_BYTES", 1000)
    with pytest.raises(SceneError, match="more than 0 MB"):
        SceneMesh.load(tmp_path / "ball.stl")
