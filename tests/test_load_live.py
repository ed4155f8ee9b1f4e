"""A load on the live robot's tip (app/live: SetLoad, period.Period._load, PUT /api/load): the physical robot takes the
exact loaded equilibrium, the controller keeps the unloaded model, the log and the state say what the load does."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import run_steps as run

from ctr_core import solve

TARGET = [5e-3, -25e-3, 50e-3]


def test_a_hung_mass_bends_the_physical_robot_and_not_the_model(tmp_path):
    from app.live.control.session import Session

    free, loaded = Session("table3", tmp_path / "a"), Session("table3", tmp_path / "b")
    try:
        for s in (free, loaded):
            s.set_target(TARGET)
        run(free, 20)
        run(loaded, 20)
        loaded.set_load(mass_g=50, gravity="-y")
        run(free, 201)
        run(loaded, 201)  # 221 steps: the last one draws (DISPLAY_EVERY = 5), so the backbone is this step's
        a, b = free.snapshot(), loaded.snapshot()
        # the controller never sees the load: the model's joints are the same, bit for bit
        np.testing.assert_array_equal(a.q_model, b.q_model)
        f = np.array([0.0, -0.050 * 9.81, 0.0])
        np.testing.assert_allclose(b.tip_force, f, rtol=1e-15)
        exact = solve(loaded._loop.robot.tubes, b.q_physical, tip_force=f)
        np.testing.assert_allclose(b.tip_physical, exact.tip_position, atol=1e-12)
        np.testing.assert_allclose(b.load_deflection, exact.deflection, atol=1e-12)
        assert b.load_ok and np.linalg.norm(b.load_deflection) > 1e-4
        np.testing.assert_allclose(b.load_linear, exact.unloaded.compliance_force @ f, rtol=1e-9)
        assert b.error_physical == pytest.approx(np.linalg.norm(b.tip_physical - b.target), rel=1e-12)
        assert b.backbone_model is not None  # the unloaded robot is the ghost
        np.testing.assert_allclose(b.backbone_physical[-1], b.tip_physical, atol=1e-12)
        table = loaded.log.table()
        fy = table.column("tip_force_y").to_numpy()
        assert fy[0] == 0.0 and fy[-1] == pytest.approx(f[1], rel=1e-6)  # float32 in the log
        ty = table.column("tip_physical_y").to_numpy()
        assert ty[-1] == pytest.approx(b.tip_physical[1], abs=1e-8)
        cmds = [e for e in loaded.log.events() if e.get("command") == "SetLoad"]
        assert len(cmds) == 1 and cmds[0]["label"] == "50 g, gravity along -y"
        loaded.set_load(force=(0, 0, 0))
        run(loaded, 2)
        c = loaded.snapshot()
        assert c.tip_force is None and c.load_deflection is None
        np.testing.assert_array_equal(c.tip_physical, loaded._loop.robot.plant.tip)
    finally:
        free.stop()
        loaded.stop()


def test_a_mass_hung_back_from_the_tip_is_the_exact_interior_load_and_is_logged(sess):
    """The paper's §4.2 mass "approximately 4 mm from the tip": the physical robot is ``solve(...,
    load_from_tip=4 mm)``'s equilibrium, the arrow starts at the load's point, the log has the point."""
    from app.live.api.state import state_json

    sess.set_target(TARGET)
    run(sess, 20)
    sess.set_load(mass_g=50, gravity="-y", at_from_tip=4e-3)
    run(sess, 5)
    b = sess.snapshot()
    f = np.array([0.0, -0.050 * 9.81, 0.0])
    exact = solve(sess._loop.robot.tubes, b.q_physical, tip_force=f, load_from_tip=4e-3)
    np.testing.assert_allclose(b.tip_physical, exact.tip_position, atol=1e-12)
    at_tip = solve(sess._loop.robot.tubes, b.q_physical, tip_force=f)
    assert np.linalg.norm(exact.deflection) < np.linalg.norm(at_tip.deflection)  # a shorter lever arm
    chord = np.linalg.norm(b.tip_physical - b.load_point)  # on the loaded backbone, 4 mm of arc from the tip
    assert chord == pytest.approx(4e-3, abs=0.05e-3), b.backbone_physical_s[-4:]
    load = state_json(sess)["load"]
    assert load["at_mm_from_tip"] == pytest.approx(4.0) and load["equilibrium"] is True
    at = sess.log.table().column("load_at").to_numpy()
    assert at[0] == 0.0 and at[-1] == pytest.approx(4e-3, rel=1e-6)
    cmds = [e for e in sess.log.events() if e.get("command") == "SetLoad"]
    assert cmds[-1]["label"] == "50 g, gravity along -y, 4 mm from the tip"
    with pytest.raises(ValueError, match=r"outside \[0, 50\] mm"):
        sess.set_load(mass_g=50, at_from_tip=0.06)


def test_the_state_of_a_load_just_set_says_its_equilibrium_is_pending(sess):
    """Between the command and the next control period the load is in force but not yet solved: the state says
    so (CI caught /api/state failing in that window)."""
    from app.live.api.state import state_json

    run(sess, 2)
    sess.set_load(mass_g=50)
    load = state_json(sess)["load"]
    assert load == {"force_n": pytest.approx([0.0, -0.4905, 0.0]), "at_mm_from_tip": 0.0, "equilibrium": None}
    run(sess, 1)
    load = state_json(sess)["load"]
    assert load["equilibrium"] is True and load["deflection_norm_mm"] > 0.1


def test_a_load_the_robot_cannot_carry_is_reported_and_nothing_breaks(sess):
    sess.set_target(TARGET)
    run(sess, 5)
    sess.set_load(force=(0.0, 2.2, 2.2))  # 3.1 N: the loaded branch folds (found by ramping: 2 N still holds)
    run(sess, 3)
    snap = sess.snapshot()
    assert not snap.load_ok and snap.failures == 0 and snap.load_deflection is None
    np.testing.assert_array_equal(snap.tip_physical, sess._loop.robot.plant.tip)  # drawn unloaded
    lost = [e for e in sess.log.events() if e["kind"] == "load_lost"]
    assert len(lost) == 1 and lost[0]["force_n"] == [0.0, 2.2, 2.2]
    sess.set_load(mass_g=20)
    run(sess, 2)
    assert sess.snapshot().load_ok


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(force=(np.nan, 0, 0)), "finite"),
        (dict(force=(0, 0, 6.0)), "beyond ±5 N"),
        (dict(mass_g=-1), r"outside \[0, 510\] g"),
        (dict(mass_g=10, gravity="down"), "gravity must be one of"),
        (dict(mass_g=10, force=(0, 0, 1)), "either a force or a mass"),
    ],
)
def test_bad_loads_are_refused(sess, kwargs, words):
    with pytest.raises(ValueError, match=words):
        sess.set_load(**kwargs)
    assert sess._loop.robot.load.tolist() == [0.0, 0.0, 0.0]
    assert any(e["kind"] == "refused" and e["what"] == "set_load" for e in sess.log.events())


def test_the_api_hangs_and_removes_a_load(app):
    import httpx
    from browser import wait_until

    wait_until(lambda: app.session.kernels.status == "ready", timeout=300)  # the loaded model compiles at start
    with httpx.Client(base_url=app.api_url, timeout=10.0) as client:
        r = client.put("/api/load", json={"mass_g": 50.0, "gravity": "-y"})
        assert r.status_code == 200, r.text
        assert r.json()["load"]["force_n"] == pytest.approx([0.0, -0.4905, 0.0])
        wait_until(lambda: "deflection_norm_mm" in (client.get("/api/state").json()["load"] or {}))
        load = client.get("/api/state").json()["load"]
        assert load["equilibrium"] and load["deflection_norm_mm"] > 0.1
        bad = '{"force_n": [NaN, 0, 0]}'
        assert client.put("/api/load", content=bad, headers={"content-type": "application/json"}).status_code == 422
        r = client.put("/api/load", json={"force_n": [0.1, 0.0, -0.2]})  # a force in N, base frame
        assert r.status_code == 200, r.text
        assert r.json()["load"]["force_n"] == pytest.approx([0.1, 0.0, -0.2])
        assert client.put("/api/load", json={"force_n": [0, 0, 9]}).status_code == 422  # beyond ±5 N
        assert client.put("/api/load", json={"force_n": [0, 0]}).status_code == 422
        assert client.put("/api/load", json={"force_n": [0, 0, 0.1], "mass_g": 5}).status_code == 422
        assert client.put("/api/load", json={"mass_g": 50.0, "gravity": "-y"}).status_code == 200
        assert client.put("/api/load", json={"mass_g": 10, "gravity": "sideways"}).status_code == 422
        assert client.get("/api/state").json()["load"]["force_n"] == pytest.approx([0.0, -0.4905, 0.0])
        r = client.put("/api/load", json={"mass_g": 50.0, "at_mm_from_tip": 4})
        assert r.status_code == 200 and r.json()["load"]["at_mm_from_tip"] == pytest.approx(4.0), r.text
        assert client.put("/api/load", json={"mass_g": 50.0, "at_mm_from_tip": -1}).status_code == 422
        assert client.put("/api/load", json={"mass_g": 50.0, "at_mm_from_tip": 51}).status_code == 422
        assert client.delete("/api/load").json()["load"] is None
