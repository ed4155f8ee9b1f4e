"""Live teleoperation under any sequence of commands (the per-period guarantees of ctr_core/controller/guard.py and
ctr_core/controller/reach.py, the real-time plant of ctr_core/plant.py), through the Session and through real HTTP.

Each of the first tests reproduces a defect seen when the app was used unscripted; the randomized operator at the
end drives the Session as an impatient user would."""

import math

import httpx
import numpy as np
import pytest
from conftest import run_steps

from app.cli import main as cli_main
from app.live.control import formats
from app.live.server import App
from ctr_core import presets, solve
from ctr_core.controller import GAIN_RANGES, MODE_PAPER_LIMITS, MODE_STABILITY, Gains, evaluate_model, wdls_step
from ctr_core.controller.guard import HELD, SHORTENED, advance
from ctr_core.logschema import read_csv
from ctr_core.plant import LAND_BUDGET, MAX_ITER, _Search
from ctr_core.simulate import simulate
from ctr_core.trajectories import Regulation, Torus

MM = 1e-3
DT = 0.005


def run(s, seconds):
    run_steps(s, int(round(seconds / DT)))


def log_rows(s):
    meta, cols, rows = read_csv(formats.csv_bytes(s.log))
    return cols, rows


# ------------------------------------------------------------------------------------------ 1. aware never snaps
def test_threshold_excursion_neither_snaps_nor_runs_away(sess):
    """Hold (1, 1, 55) mm, S* = 10 for 3 s, then S* = 0: the robot returns to the target, never snaps."""
    sess.set_target(np.array([1, 1, 55]) * MM)
    run(sess, 3.0)
    assert sess.snapshot().error_model < 1e-5
    sess.set_mode(threshold=10.0)
    run(sess, 3.0)
    sess.set_mode(threshold=0.0)
    run(sess, 3.0)
    s = sess.snapshot()
    assert s.snaps == () and s.coincident
    assert s.error_model < 1e-5 and s.error_physical < 1e-5  # regained (before: 32–34 mm, then a snap)
    cols, rows = log_rows(sess)
    assert np.all(rows[:, cols.index("stability")] > 0)
    psi = rows[:, cols.index("q_model_psi1") : cols.index("q_model_psi1") + 3]
    assert np.max(np.abs(psi)) < 2 * math.pi  # no wind-up (before: 12 turns)


def test_guard_never_steps_across_s_zero(table3):
    """An Euler step the unaware torus takes across S = 0 is shortened (or refused) by the aware guard."""
    res = simulate(table3, Torus(), duration=0.5, stability_aware=False)
    S = res.log["stability"]
    k = int(np.flatnonzero(S <= 0)[0]) - 1  # the last stable step; its Euler step crosses S = 0
    q, q1 = res.log["q_model"][k], res.log["q_model"][k + 1]
    qdot = (q1 - q) / DT
    g = Gains().to_array()
    lim = presets.limits("table3").to_array()
    target = res.log["target"][k]
    e = np.empty(0, np.int64)
    ev = evaluate_model(table3.params, q, g, MODE_STABILITY, 2e-3, e)
    assert ev.S == S[k]
    qn, frac, flags, _, _ = advance(table3.params, q, ev, qdot, target, g, lim, MODE_STABILITY, 2e-3, True, False)
    st = solve(table3, qn, jacobian=False, compliance=False, backbone=False)
    assert flags & (SHORTENED | HELD) and frac < 1.0
    assert st.stability > 0 and st.stable
    # stability-unaware, the same step is taken whole: the guard only acts in aware mode
    ev0 = evaluate_model(table3.params, q, g, 0, 2e-3, e)
    qu, fu, _, _, _ = advance(table3.params, q, ev0, qdot, target, g, lim, 0, 2e-3, False, False)
    assert solve(table3, qu, jacobian=False, compliance=False, backbone=False).stability <= 0


def test_a_joint_at_its_limit_can_leave_it(table3):
    """Eq 13 literally freezes r at a limit (weight ~1e13); the directional rule (Chan & Dubey) lets it go."""
    lim = presets.limits("table3").to_array()
    q = np.array([0.0, 0.0, 0.0, 0.040, 0.015, 0.015])  # r_1 at r_max
    st = solve(table3, q, jacobian=False, compliance=False, backbone=False)
    target = st.tip_position - np.array([0.0, 0.0, 0.01])  # 10 mm shorter: r must shrink
    g = Gains().to_array()
    e = np.empty(0, np.int64)
    _, qd, _, _ = wdls_step(table3.params, q, target, g, lim, MODE_STABILITY, 2e-3, e)
    _, qd_paper, _, _ = wdls_step(table3.params, q, target, g, lim, MODE_STABILITY | MODE_PAPER_LIMITS, 2e-3, e)
    assert qd[3] < -1e-3  # leaves the limit at > 1 mm/s
    assert abs(qd_paper[3]) < 1e-6  # the paper's weight holds it there
    # pushed further into the limit, it is locked, both ways
    _, qd_in, info, _ = wdls_step(
        table3.params, q, st.tip_position + np.array([0, 0, 0.02]), g, lim, MODE_STABILITY, 2e-3, e
    )
    assert qd_in[3] == 0.0 and info.limits_locked & 1  # r_1 locked


# ------------------------------------------------------------------------------------------ 2. no chatter
@pytest.mark.parametrize("point_mm", [(3, -37.69, 32.17), (0, -60, 20), (60, 60, 0)])
def test_out_of_reach_settles_still_and_says_so(table3, point_mm):
    res = simulate(table3, Regulation(tuple(np.array(point_mm) * MM), 6.0), stability_aware=True)
    q = res.log["q_model"][-200:]  # the last second
    d = np.abs(np.diff(q, axis=0))
    assert np.degrees(d[:, :3]).max() < 0.01 and d[:, 3:].max() < 1e-6  # < 0.01° and 0.001 mm per step
    s = res.summary
    assert s["reachable"] is False and s["snaps"] == 0
    assert s["out_of_reach_mm"] == pytest.approx(s["final_model_error_mm"])
    assert s["out_of_reach_mm"] > 0.5
    if point_mm != (60, 60, 0):  # (60, 60, 0) is farther than any backbone: certainly out of reach
        assert s["held_by"] == "" or "stability barrier" in s["held_by"]
    else:
        assert s["held_by"] == ""


def test_a_robot_held_by_the_stability_barrier_is_not_called_out_of_reach(table3):
    """(18, 0, 55) mm is reached at S* = 0 and 1; at S* = 2 the barrier holds the robot 24.7 mm short of it (S
    2.17 at the end): that is said as what it is, not as the target's being out of reach."""
    from ctr_core.controller import Gains

    reached = simulate(table3, Regulation((18e-3, 0.0, 55e-3), 10.0), gains=Gains(threshold=1.0))
    assert reached.summary["reachable"] and reached.summary["held_by"] == ""
    held = simulate(table3, Regulation((18e-3, 0.0, 55e-3), 10.0), gains=Gains(threshold=2.0))
    s = held.summary
    assert not s["reachable"] and s["out_of_reach_mm"] > 1.0
    assert s["held_by"].startswith("the stability barrier (S = ") and "S* = 2)" in s["held_by"]
    assert held.log["stability"][-1] >= 2.0


def test_cli_summary_reports_reach(tmp_path):
    import json

    out = tmp_path / "oor"
    assert (
        cli_main(
            ["simulate", "--trajectory", "regulate", "--point", "3,-37.69,32.17", "--duration", "3", "--out", str(out)]
        )
        == 0
    )
    s = json.loads((out / "summary.json").read_text())
    assert s["reachable"] is False and s["out_of_reach_mm"] == pytest.approx(s["final_model_error_mm"])
    _, header, _ = read_csv((out / "log.csv").read_bytes())
    assert "reachable" in header and "out_of_reach" in header


# ------------------------------------------------------------------------------------------ 3. no trap at home
@pytest.mark.parametrize("point_mm", [(0, 0, 60), (0, -10, 70), (0, -20, 60)])
def test_home_plane_targets_are_reached(sess, point_mm):
    """By symmetry the law commands no rotation at home for targets in its plane; the saddle escape gets out."""
    sess.set_target(np.array(point_mm) * MM)
    run(sess, 7.0)
    s = sess.snapshot()
    assert s.error_model < 1e-5 and s.reachable and s.snaps == ()  # before: 35 / 27 / 13 mm away forever


# ------------------------------------------------------------------------------------------ 4. reach reported
def test_reach_is_in_the_state_and_every_log_row(sess):
    sess.set_target(np.array([0, 0, 145]) * MM)  # farther than Σ r_max = 120 mm: certainly out of reach
    sess.step_once()
    assert not sess.snapshot().reachable
    run(sess, 2.0)
    s = sess.snapshot()
    assert not s.reachable and s.out_of_reach == pytest.approx(s.error_model)
    assert s.held_by == ""  # certainly out of reach: nothing holds it, the backbone is too short
    from app.live.api.state import state_json

    assert state_json(sess)["held_by"] is None
    cols, rows = log_rows(sess)
    assert rows[-1, cols.index("reachable")] == 0
    assert np.float32(rows[-1, cols.index("out_of_reach")]) == np.float32(
        s.error_model
    )  # float32 (app/live/control/log.py)
    sess.set_target(np.array([5, -25, 50]) * MM)
    run(sess, 2.0)
    assert sess.snapshot().reachable and sess.snapshot().out_of_reach == 0.0


# ------------------------------------------------------------------------------------------ 5. snaps in real time
def test_a_snap_is_searched_within_the_period_budget(table3):
    """The landing search spends at most LAND_BUDGET solves (plus one Newton run) per control period."""
    res = simulate(table3, Torus(), duration=1.0, stability_aware=False)
    assert res.summary["snaps"] == 2
    ev = res.snaps[0]
    k = int(round(ev.time / DT))
    q = res.log["q_model"][k]
    alpha = res.log["alpha"][k]
    search = _Search(q[:3], q[3:], alpha, [ev.q_before[:3]], q[:3] - ev.q_before[:3])
    spent = []
    for _ in range(100):
        done = search.step(table3.params, 2e-3, LAND_BUDGET)
        spent.append(search.last_spent)
        if done:
            break
    assert done and 2 <= len(spent) <= 10  # a few periods, never one long stall
    assert max(spent) <= LAND_BUDGET + MAX_ITER + 1  # ≈ 3 ms of solves at most: bench/app_loop.py times it
    found, psi, S, md, tip = search.result()
    np.testing.assert_allclose(np.r_[psi, q[3:]], ev.q_after, atol=1e-9)  # where the loop's robot landed


# ------------------------------------------------------------------------------------------ 7. never a wedge
@pytest.mark.parametrize("gain", [{"aS": 1e6}, {"kC": 1e5}, {"aC": 1e8}])
def test_extreme_gains_in_range_never_stop_the_loop(sess, gain):
    """Reset; target (10, 5, 60) mm; unaware, compliance max; 1 s; an extreme gain for 1.5 s; back: the loop
    steps every period throughout (before: 'lost its branch' on every step, 0 Hz)."""
    sess.set_mode(stability_aware=False, compliance="max")
    sess.set_target(np.array([10, 5, 60]) * MM)
    run(sess, 1.0)
    sess.set_gains(**gain)
    run(sess, 1.5)
    sess.set_gains(**{k: getattr(Gains(), k) for k in gain})
    run(sess, 1.0)
    s = sess.snapshot()
    assert s.failures == 0 and s.step == 700 and sess.log.rows == 700
    assert np.all(np.isfinite(s.q_model)) and np.all(np.isfinite(s.q_physical)) and not s.snapping


def test_gains_outside_their_range_are_refused(sess):
    for name, bad in (("a0", 1e50), ("aS", 1e300), ("aD", 0.0), ("kC", -1.0)):
        with pytest.raises(ValueError, match="valid range|negative"):
            sess.set_gains(**{name: bad})
    assert sess.snapshot().gains == Gains()
    lo, hi = GAIN_RANGES["aS"]
    assert sess.set_gains(aS=hi).aS == hi


# ------------------------------------------------------------------------------------------ 8. the command line
def test_negative_numbers_on_the_command_line(tmp_path):
    assert (
        cli_main(
            [
                "simulate",
                "--trajectory",
                "regulate",
                "--point",
                "-3,0,60",
                "--duration",
                "0.2",
                "--threshold",
                "-0.5",
                "--out",
                str(tmp_path / "neg"),
            ]
        )
        == 0
    )


# ------------------------------------------------------------------------------------------ playback, re-sync
def test_torus_after_reset_equals_simulate(sess, table3):
    """Reset holds the robot at home; Play then starts from simulate()'s state: the same run, step for step."""
    sess.set_mode(stability_aware=False)
    sess.set_target(np.array([5, -20, 50]) * MM)
    run(sess, 0.5)
    sess.reset()
    run(sess, 1.0)  # waiting after Reset changes nothing
    np.testing.assert_array_equal(sess.snapshot().q_model, [0, 0, 0, 0.02, 0.02, 0.02])
    start = sess.log.rows
    sess.play("torus")
    run(sess, 1.2)
    cols, rows = log_rows(sess)
    mine = rows[start : start + 240]
    ref = simulate(table3, Torus(), duration=1.2, stability_aware=False, limits=presets.limits("table3"))
    c0 = cols.index("q_model_psi1")
    np.testing.assert_allclose(mine[:, c0 : c0 + 6], ref.log["q_model"], atol=1e-12)
    p0 = cols.index("tip_physical_x")
    np.testing.assert_allclose(mine[:, p0 : p0 + 3], ref.log["tip_physical"], atol=1e-12)
    t0 = mine[0, cols.index("time")]
    assert [round(e.time - t0, 9) for e in sess.snapshot().snaps] == [round(e.time, 9) for e in ref.snaps]


def test_resync_after_a_snap_resumes_tracking(sess):
    sess.set_mode(stability_aware=False)
    sess.play("torus")
    run(sess, 0.45)  # the first snap (0.37 s) has landed
    s = sess.snapshot()
    assert len(s.snaps) == 1 and not s.coincident and not s.snapping
    sess.resync()
    s = sess.snapshot()
    assert s.coincident
    np.testing.assert_array_equal(s.q_model, s.q_physical)
    sess.set_mode(stability_aware=True)
    sess.set_target(np.array([5, -25, 50]) * MM)
    run(sess, 3.0)
    s = sess.snapshot()
    assert s.error_physical < 1e-5 and len(s.snaps) == 1  # the physical robot tracks again


def test_auto_resync_in_simulate(table3):
    res = simulate(table3, Torus(), duration=1.0, stability_aware=False, resync=True)
    L = res.log
    for ev in res.snaps:
        k = int(round(ev.landed_time / DT))
        np.testing.assert_array_equal(L["q_model"][k + 1], L["q_physical"][k])  # the model took it


# ------------------------------------------------------------------------------------------ through real HTTP
@pytest.fixture(scope="module")
def live(tmp_path_factory):
    a = App(port=0, api_port=0, sessions_dir=tmp_path_factory.mktemp("sessions")).start()
    with httpx.Client(base_url=a.api_url, timeout=10.0) as c:
        yield a, c
    a.stop()


def wait_for(c, pred, timeout=15.0):
    import time

    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        st = c.get("/api/state").json()
        if pred(st):
            return st
        time.sleep(0.05)
    raise AssertionError(f"state never satisfied the condition; last: {st}")


def test_http_reach_box_and_resync(live):
    app, c = live
    c.post("/api/reset")
    r = c.post("/api/target", json={"x": 0, "y": 0, "z": -20})  # behind the plate: accepted, out of reach
    assert r.status_code == 200
    st = wait_for(c, lambda s: s["reachable"] is False)
    assert st["out_of_reach_mm"] > 1.0
    r = c.post("/api/target", json={"x": 0, "y": 0, "z": 1e6})  # absurd: refused, with the box in the message
    assert r.status_code == 422 and "1000" in str(r.json()["detail"])  # the box of accepted targets, ±1000 mm
    r = c.put("/api/gains", json={"a0": 1e50})
    assert r.status_code == 422
    c.post("/api/target", json={"x": 0, "y": 0, "z": 60})  # in the home plane: reached
    st = wait_for(c, lambda s: s["model_error_mm"] is not None and s["model_error_mm"] < 0.01, timeout=30.0)
    assert st["reachable"] and st["snaps"] == 0 and st["failures"] == 0
    r = c.post("/api/resync")
    assert r.status_code == 200 and r.json()["coincident"]
    r = c.put("/api/mode", json={"auto_resync": True})
    assert r.status_code == 200 and r.json()["auto_resync"] is True
    c.put("/api/mode", json={"auto_resync": False})


def test_http_threshold_excursion(live):
    app, c = live
    c.post("/api/reset")
    c.post("/api/target", json={"x": 1, "y": 1, "z": 55})
    wait_for(c, lambda s: s["model_error_mm"] < 0.01)
    assert c.put("/api/mode", json={"threshold": 10}).status_code == 200
    import time

    time.sleep(3.0)
    c.put("/api/mode", json={"threshold": 0})
    st = wait_for(c, lambda s: s["model_error_mm"] < 0.01, timeout=20.0)
    assert st["snaps"] == 0 and st["failures"] == 0 and st["stability"] > 0


# ------------------------------------------------------------------------------------------ randomized operator
@pytest.mark.slow
def test_random_operator_aware_never_snaps(sess):
    """60 s of an impatient operator: random targets (reachable and not), S* in [0, 3], gains anywhere in their
    valid ranges, compliance modes, Home, Reset and re-sync, every 0.1–1.5 s, aware throughout: no snap, finite
    state, and a control step every period."""
    rng = np.random.default_rng(20261215)
    names = ["a0", "aD", "bT", "bR", "aJ", "aS", "aC", "kC"]
    steps = int(60.0 / DT)
    next_change = 0
    k = 0
    while k < steps:
        if k >= next_change:
            what = rng.choice(["target", "target", "far", "threshold", "gain", "mode", "home", "reset", "resync"])
            if what == "target":
                sess.set_target(rng.uniform([-40, -40, 20], [40, 40, 100]) * MM)
            elif what == "far":
                sess.set_target(rng.uniform([-200, -200, -50], [200, 200, 230]) * MM)
            elif what == "threshold":
                sess.set_mode(threshold=float(rng.uniform(0.0, 3.0)))
            elif what == "gain":
                name = str(rng.choice(names))
                lo, hi = GAIN_RANGES[name]
                if name == "aC":
                    val = float(rng.choice([-1, 1]) * 10 ** rng.uniform(0, math.log10(hi)))
                else:
                    val = float(10 ** rng.uniform(math.log10(max(lo, 1e-3)), math.log10(hi)))
                sess.set_gains(**{name: val})
            elif what == "mode":
                sess.set_mode(compliance=str(rng.choice(["off", "max", "min"])))
            elif what == "home":
                sess.home()
            elif what == "reset":
                sess.reset()
                sess.set_gains(**{n: getattr(Gains(), n) for n in names})
            else:
                sess.resync()
            next_change = k + int(rng.integers(20, 300))
        sess.step_once()
        k += 1
    s = sess.snapshot()
    assert s.snaps == () and s.failures == 0 and s.last_error is None
    assert s.stability_aware and np.all(np.isfinite(s.q_model)) and np.isfinite(s.error_model)
    cols, rows = log_rows(sess)
    assert rows.shape[0] == steps  # one row per period: the loop never stopped
    assert np.all(rows[:, cols.index("stability")] > 0) and np.all(rows[:, cols.index("stability_physical")] > 0)
    assert np.all(np.isfinite(rows[:, cols.index("q_model_psi1") : cols.index("q_model_psi1") + 6]))


def test_reusing_the_guards_model_evaluation_changes_nothing(table3):
    """control_period with a ModelCache (the guard's evaluation at q_next reused next period) gives bit-identical
    joints to evaluating every period afresh, and does reuse it."""
    from ctr_core.plant import Plant
    from ctr_core.simulate import ModelCache, control_period, home

    g = Gains().to_array()
    lim = presets.limits("table3").to_array()
    traj = Torus()
    runs = []
    for cache in (None, ModelCache()):
        q = home(3)
        plant = Plant(table3, q)
        qs = []
        hits = 0
        for k in range(300):
            if cache is not None and cache.get(table3.params, q, MODE_STABILITY, g, 2e-3) is not None:
                hits += 1
            q, info, _, _ = control_period(
                table3.params, plant, q, traj(k * DT), g, lim, True, 0.0, 300.0, k * DT, 2e-3, None, False, cache
            )
            qs.append(q)
        runs.append((np.array(qs), hits))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[1][1] > 250  # nearly every period reuses the guard's evaluation


def test_above_200_hz_the_gradients_are_never_older_than_200_hz_would_have_them(table3):
    """At dt = 1 ms a ModelCache lets the guard's candidates keep ∇S and ∇σ_C for at most 4 periods (GRADIENT_DT =
    5 ms, as old as at 200 Hz), and a full evaluation comes every 5th period.  The tip path of a stability-aware
    torus stays within 0.1 mm of a run that solves the gradients every period (0.03 mm measured), its lowest S is
    at least 90 % of that run's, and with σ_C minimised the mean tracking error is the same to 0.1 mm.  At 200 Hz nothing is reused."""
    from ctr_core.plant import Plant
    from ctr_core.simulate import GRADIENT_DT, ModelCache, control_period, gradient_periods, home

    assert gradient_periods(0.005) == 1 and gradient_periods(0.01) == 1 and gradient_periods(0.001) == 5
    gains = Gains(dt=0.001)
    g, lim, traj = gains.to_array(), presets.limits("table3").to_array(), Torus()
    for sign in (0.0, -1.0):
        runs = []
        for cache in (None, ModelCache()):
            q, ages, tips, S, err = home(3), [], [], [], []
            plant = Plant(table3, q)
            for k in range(1500):
                t = k * gains.dt
                q, info, _, _ = control_period(
                    table3.params, plant, q, traj(t), g, lim, True, sign, abs(gains.aC), t, 2e-3, None, False, cache
                )
                ages.append(cache.age if cache is not None else 0)
                tips.append(info.tip)
                S.append(info.S)
                err.append(info.error)
            runs.append((np.array(ages), np.array(tips), np.array(S), np.array(err)))
        (_, tips0, S0, err0), (ages, tips1, S1, err1) = runs
        assert ages.max() * gains.dt < GRADIENT_DT and np.array_equal(np.bincount(ages), [300] * 5)
        assert np.mean(err1[500:]) == pytest.approx(np.mean(err0[500:]), abs=0.1 * MM)
        assert S1.min() > 0.9 * S0.min() > 0
        if sign == 0.0:
            assert np.max(np.linalg.norm(tips1 - tips0, axis=1)) < 0.1 * MM


def test_a_target_is_copied_not_aliased(sess):
    p = np.array([5, -25, 50]) * MM
    sess.set_target(p)
    p[:] = 0.0  # the caller reuses its array: the robot's target must not change
    np.testing.assert_allclose(sess.snapshot().target, np.array([5, -25, 50]) * MM)


def test_simulate_can_run_the_papers_joint_limit_law(table3):
    """reproduce runs eq 13 literally; the option reaches the law (a run that leaves r at its limit differs)."""
    traj = Regulation((0.0, -45e-3, 60e-3), 1.5)  # drives r_3 toward its upper limit
    paper = simulate(table3, traj, paper_limits=True)
    ours = simulate(table3, traj)
    assert paper.config["joint_limit_weight"] == "eq 13 literally" and "Chan" in ours.config["joint_limit_weight"]
    assert not np.array_equal(paper.log["q_model"], ours.log["q_model"])
