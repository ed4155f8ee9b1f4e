"""A way out of a trap (ctr_core/controller/escape.py): a robot held between the stability barrier and a joint
limit plans a stable joint path to the unwound home and reaches the target from there.

The three traps below are where a seeded random stability-aware operator (targets in and out of reach, S* in
[0, 3], compliance modes) left the Table 3 robot before S* 0, compliance off and the target (1, 1, 55) mm: the
law alone settles 3.19 mm and 14.6 mm short, for good."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ctr_core import presets
from ctr_core.controller import Gains
from ctr_core.controller.escape import EVALS, WayOut, _stable_s, unwound_home
from ctr_core.controller.guard import WAY_OUT
from ctr_core.kinematics import DEFAULT_STEP
from ctr_core.simulate import simulate
from ctr_core.trajectories import Regulation

TARGET = (1e-3, 1e-3, 55e-3)
TRAPS = {  # ψ [deg], r [mm]
    "r1-limit": ((149.0, 10.0, 666.0), (40.0, 3.02, 18.26)),
    "r1-limit-wound": ((491.0, 630.0, 695.0), (40.0, 2.97, 18.32)),
    "r2-limit": ((221.0, 89.0, 175.0), (16.48, 1.0, 37.42)),
}


def _q(name):
    psi, r = TRAPS[name]
    return np.r_[np.radians(psi), np.array(r) * 1e-3]


def _runs(block):
    """Contiguous runs of True in a boolean array: [(start, stop)]."""
    edges = np.flatnonzero(np.diff(np.r_[0, block.astype(int), 0]))
    return list(zip(edges[::2], edges[1::2]))


@pytest.mark.parametrize("trap", sorted(TRAPS))
def test_a_trapped_robot_gets_out_through_the_unwound_home_and_reaches_the_target(table3, trap):
    gains = Gains(threshold=0.0)
    held = simulate(table3, Regulation(TARGET, 20.0), gains=gains, q0=_q(trap))
    s = held.summary
    assert not s["reachable"] and s["final_model_error_mm"] > 3.0
    assert s["held_by"].startswith("the stability barrier (S = ") and "'s limit" in s["held_by"]

    out = simulate(table3, Regulation(TARGET, 20.0), gains=gains, q0=_q(trap), way_out=True)
    s = out.summary
    assert s["reachable"] and s["final_model_error_mm"] < 0.01 and s["snaps"] == 0
    S, guard, q = out.log["stability"], out.log["guard"].astype(int), out.log["q_model"]
    assert np.all(S > 0.0)  # S* = 0 is kept on every step, the way out's included
    (a, b), *more = _runs((guard & WAY_OUT) > 0)
    assert not more  # one way out
    assert np.min(S[a:b]) > 0.045  # the path keeps S* + 0.05 at its checked points; between them a hair less
    end = q[b]  # where the way out left the robot: the unwound home
    rel = np.remainder(end[:3] - end[0] + math.pi, 2 * math.pi) - math.pi
    assert np.abs(rel).max() < 1e-9 and np.allclose(end[3:], 0.02)
    assert np.all(np.abs(end[:3] - q[a, :3]) <= math.pi + 1e-9)  # each tube turned by at most half a turn
    steps = np.abs(np.diff(q[a : b + 1], axis=0))
    assert steps[:, :3].max() <= math.radians(90.0) * 0.005 + 1e-12 and steps[:, 3:].max() <= 10e-3 * 0.005 + 1e-12


def test_a_hold_of_the_5ms_law_is_left_in_place_by_finer_steps(table3):
    """At S* = 2 the 5 ms law is held 24.7 mm short of (18, 0, 55) mm, every step cut by the no-overshoot rule;
    the same law at 2 or 1 ms reaches it with S ≥ 2.12.  So a held robot first takes 1 ms sub-steps, in place:
    it reaches the target without a retreat, S ≥ S* all along."""
    target = (18e-3, 0.0, 55e-3)
    held = simulate(table3, Regulation(target, 20.0), gains=Gains(threshold=2.0))
    assert not held.summary["reachable"] and held.summary["final_model_error_mm"] > 10.0
    assert np.all(held.log["guard"][-50:].astype(int) & 8)  # OVERSHOOT: the step is cut every period
    res = simulate(table3, Regulation(target, 20.0), gains=Gains(threshold=2.0), way_out=True)
    s = res.summary
    assert s["reachable"] and s["final_model_error_mm"] < 0.01 and s["snaps"] == 0
    assert np.all(res.log["stability"] >= 2.0)
    assert not np.any(res.log["guard"].astype(int) & WAY_OUT)  # no retreat was needed


def test_held_again_after_a_way_out_it_says_so():
    """Monitor.explain: once this target's way out has ended, a new hold says how, and no new one is planned."""
    from types import SimpleNamespace

    from ctr_core.controller.reach import Monitor

    info = SimpleNamespace(alpha=np.zeros(3), phi_rotation=0.9, phi_translation=0.1, S=2.17, limits_locked=1)
    for ended, said in (("done", "; a stable way out through home led back here"), ("x", "; no way out: x")):
        m = Monitor(0.12, plan_way_out=True)
        m.reachable, m.way_out_ended = False, ended
        m.explain(info, 2.0, True)
        assert m.held_by == "the stability barrier (S = 2.170, S* = 2) and r_1's limit" + said
        g = Gains(threshold=2.0).to_array()
        assert m.way_out_step(None, np.zeros(6), g, np.zeros((2, 3)), DEFAULT_STEP, True, 0.02) is None
        assert m.way_out is None


def test_the_planner_spends_at_most_its_budget_per_period_and_every_node_is_stable(table3):
    q = _q("r1-limit")
    lim = np.array([[1e-3] * 3, [40e-3] * 3])
    w = WayOut(table3.params, q, unwound_home(q, np.full(3, 0.02)), 0.0, lim, DEFAULT_STEP)
    assert w.floor == pytest.approx(0.05)
    calls = 0
    while w.state == "planning":
        before = w.evals
        w.work()
        assert w.evals - before <= EVALS
        calls += 1
    assert w.state == "following" and calls > 1
    assert np.allclose(w.path[0], q) and np.allclose(w.path[-1], w.goal)
    assert all(_stable_s(table3.params, p, DEFAULT_STEP) > w.floor for p in w.path)
    assert np.all(w.path[:, 3:] >= 1e-3) and np.all(w.path[:, 3:] <= 40e-3)
    below_zero = WayOut(table3.params, q, w.goal, -1.0, lim, DEFAULT_STEP)  # S* < 0: the path still keeps S > 0
    assert below_zero.floor == pytest.approx(0.05) and below_zero.bound == 0.0


def test_a_way_out_to_an_unstable_goal_gives_up_and_says_why(table3, monkeypatch):
    """No path exists into an unstable goal (tube 2 turned half a turn against the others): the planner stops at
    its node budget, having spent at most EVALS solves per period, and the way out is "failed" with the reason."""
    import ctr_core.controller.escape as escape

    monkeypatch.setattr(escape, "MAX_NODES", 120)
    q = _q("r1-limit")
    lim = np.array([[1e-3] * 3, [40e-3] * 3])
    goal = np.array([0.0, math.pi, 0.0, 0.02, 0.02, 0.02])
    assert _stable_s(table3.params, goal, DEFAULT_STEP) == -math.inf
    w = WayOut(table3.params, q, goal, 0.0, lim, DEFAULT_STEP)
    for _ in range(100_000):
        before = w.evals
        w.work()
        assert w.evals - before <= EVALS
        if w.state != "planning":
            break
    assert w.state == "failed" and w.reason == "no stable path found in 120 nodes" and w.path is None
    assert w.next_q(0.005) is None


def test_the_unwound_home_turns_each_tube_by_at_most_half_a_turn():
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = np.r_[rng.uniform(-20, 20, 3), rng.uniform(1e-3, 40e-3, 3)]
        g = unwound_home(q, np.full(3, 0.02))
        assert np.all(np.abs(g[:3] - q[:3]) <= math.pi + 1e-12)
        assert np.allclose(np.remainder(g[:3] - g[0] + 0.5, 2 * math.pi) - 0.5, 0.0, atol=1e-12)
        assert g[0] == q[0] and np.all(g[3:] == 0.02)


def _trap_session(sess, name):
    """Put a stepped Session's robot (model and physical) at one of TRAPS, S* 0, target (1, 1, 55) mm."""
    from ctr_core.plant import Plant
    from ctr_core.simulate import ModelCache

    sess.set_mode(stability_aware=True, threshold=0.0)
    R = sess._loop.robot  # the test's thread is the loop's (the Session is stepped, not running)
    R.q = _q(name)
    R.plant = Plant(R.tubes, R.q.copy(), max_step=DEFAULT_STEP)
    R.cache = ModelCache()
    sess.set_target(TARGET)


def test_a_live_session_plans_follows_and_logs_the_way_out(sess):
    """The live loop has the way out on: the finer steps first, then the plan, its events, the state's line."""
    from conftest import run_steps

    from app.live.api.state import state_json

    _trap_session(sess, "r1-limit")
    notes = set()
    for _ in range(400):
        run_steps(sess, 10)
        notes.add(state_json(sess)["way_out"])
    kinds = [e["kind"] for e in sess.log.events()]
    assert kinds.count("way_out_fine") == 1  # the finer steps first: held again, then the plan
    assert kinds.index("way_out_fine") < kinds.index("way_out_planning")
    assert kinds.count("way_out_planning") == 1 and kinds.count("way_out_path") == 1
    end = [e for e in sess.log.events() if e["kind"] == "way_out_end"]
    assert len(end) == 1 and end[0]["how"] == "done"
    assert any(n and n.startswith("held: planning a stable way out") for n in notes)
    assert any(n and n.startswith("retreating through home along a stable path") for n in notes)
    st = state_json(sess)
    assert st["way_out"] is None and st["reachable"] and st["model_error_mm"] < 0.01


def test_with_the_way_out_off_a_held_robot_stays_held_and_the_switch_is_in_the_api(app):
    """PUT /api/mode {"way_out": false}: the held robot stays held, no way out is planned; a non-boolean is a 422."""
    import httpx

    api = f"http://127.0.0.1:{app.api_port}"
    with httpx.Client(base_url=api, timeout=30.0) as c:
        assert c.get("/api/state").json()["way_out_on"] is True
        assert c.put("/api/mode", json={"way_out": "yes"}).status_code == 422
        r = c.put("/api/mode", json={"way_out": False})
        assert r.status_code == 200 and r.json()["way_out_on"] is False
        c.put("/api/mode", json={"way_out": True})
        assert c.get("/api/state").json()["way_out_on"] is True


def test_a_session_with_the_way_out_off_stays_held(sess):
    from conftest import run_steps

    from app.live.api.state import state_json

    _trap_session(sess, "r1-limit")
    sess.set_mode(way_out=False)
    run_steps(sess, 3000)
    st = state_json(sess)
    assert not st["reachable"] and st["held_by"].startswith("the stability barrier") and st["way_out"] is None
    assert "led back" not in st["held_by"]
    assert not [e for e in sess.log.events() if e["kind"].startswith("way_out")]


@pytest.mark.slow
def test_after_random_aware_commands_a_reachable_target_is_reached_again(tmp_path):
    """The issue's pass: 45 s of random stability-aware commands (targets in and out of reach, S* in [0, 3],
    compliance modes), then S* 0, compliance off and (1, 1, 55) mm.  This seed left the law alone 3.19 mm short
    for good (S = 0.114, r_1 at 40 mm); the live loop gets out and reaches it."""
    from conftest import run_steps

    from app.live.control.session import Session

    rng = np.random.default_rng(14)
    s = Session("table3", tmp_path)
    try:
        t = 0.0
        while t < 45.0:
            k = int(rng.integers(4))
            if k == 0:
                s.set_target(rng.uniform([-0.05, -0.05, 0.0], [0.05, 0.05, 0.09]))
            elif k == 1:
                s.set_target(np.array([0, 0, 0.06]) + rng.uniform([-0.025, -0.025, -0.02], [0.025, 0.025, 0.02]))
            elif k == 2:
                c = str(rng.choice(["off", "max", "min"]))
                s.set_mode(stability_aware=True, compliance=c, threshold=float(rng.uniform(0, 3)))
            else:
                s.set_mode(stability_aware=True, threshold=float(rng.uniform(0, 3)))
            n = int(rng.integers(100, 600))
            run_steps(s, n)
            t += n * 0.005
        s.set_mode(stability_aware=True, compliance="off", threshold=0.0)
        s.set_target(TARGET)
        run_steps(s, 8000)  # 40 s
        snap = s.snapshot()
        assert snap.reachable and snap.error_model < 1e-5 and snap.snaps == ()
        assert any(e["kind"] == "way_out_path" for e in s.log.events())
    finally:
        s.stop()


def test_a_held_period_is_remembered_not_repeated_and_changes_nothing(table3):
    """control_period with a ModelCache skips the guard's search in a period whose inputs (q, target, gains, mode)
    are those of a period that held: the r1-limit trap in compliance min mode stands still from period 831.
    Joints, flags, S, σ_C, errors and the plant are bit-identical to a run without a cache, before and after a new
    target ends the hold."""
    from ctr_core.controller.reach import Monitor
    from ctr_core.plant import Plant
    from ctr_core.simulate import ModelCache, control_period, reach_limit

    class Counting(ModelCache):
        hits = []  # the periods whose hold was remembered

        def held(self, P, key):
            flags = super().held(P, key)
            if flags is not None:
                Counting.hits.append(k)
            return flags

    gains = Gains(threshold=0.0)
    g, lim = gains.to_array(), presets.limits("table3").to_array()
    runs = []
    for cache in (None, Counting()):
        q = _q("r1-limit")
        plant = Plant(table3, q.copy(), max_step=DEFAULT_STEP)
        monitor = Monitor(reach_limit(presets.limits("table3")), gains.dt, plan_way_out=False)
        rows = []
        for k in range(1300):
            target = np.array(TARGET if k < 1100 else (5e-3, -5e-3, 50e-3))
            args = (target, g, lim, True, -1.0, abs(gains.aC), k * gains.dt, DEFAULT_STEP, monitor, False, cache)
            q, info, _, flags = control_period(table3.params, plant, q, *args)
            rows.append(np.r_[q, flags, info.S, info.sigma_c, info.error, plant.q])
        runs.append(np.array(rows))
    np.testing.assert_array_equal(runs[0], runs[1])
    q = runs[1][:, :6]
    assert np.all(q[900:1100] == q[1099]) and not np.all(q[1100:] == q[1099])  # held, then moving again
    hits = set(Counting.hits)
    assert set(range(900, 1100)) <= hits  # every held period was remembered, not searched again
    assert not hits & set(range(1100, 1150))  # a new target is a new search (the robot moves again)
