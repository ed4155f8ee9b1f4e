"""The loop an operator can trust: kernels compiled in parallel workers before anything runs, both ports answering
while they compile, "ready" only when the loop runs, period statistics and a wall clock in the log, commands
withdrawn at their deadline, a 1 kHz rate, expensive work bounded in a process pool (app/live/control/kernels.py,
ctr_core/warm.py, app/live/control/loop.py, app/live/control/pool.py)."""

from __future__ import annotations

import io
import os
import time
import uuid

import httpx
import numpy as np
import pytest
from browser import wait_until
from conftest import run_steps as run

from ctr_core.warm import Compiler, Family

FAMILY_CODE = """
import os, time
CALLS = []
def slow():
    while not os.path.exists(os.environ["CTR_TEST_RELEASE"]):
        time.sleep(0.02)
    CALLS.append("slow")
def quick():
    CALLS.append("quick")
def fail():
    raise RuntimeError("this family cannot compile")
def held_here():  # loads slowly in the test's own process only; compiles at once in a worker
    while os.getpid() == int(os.environ["CTR_TEST_HOLD_PID"]) and not os.path.exists(os.environ["CTR_TEST_RELEASE"]):
        time.sleep(0.02)
def counted():
    time.sleep(0.5)  # long enough that the second program starts its worker before the first one stamps
    with open(os.environ["CTR_TEST_RELEASE"] + ".runs", "a") as f:
        f.write("ran\\n")
"""


@pytest.fixture
def fams(tmp_path, monkeypatch):
    """A module of warming functions the compile workers import (a unique name: stamps are per target)."""
    name = f"fam_{uuid.uuid4().hex[:8]}"
    (tmp_path / f"{name}.py").write_text(FAMILY_CODE)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    release = tmp_path / "release"
    monkeypatch.setenv("CTR_TEST_RELEASE", str(release))
    return name, release


def test_compiler_runs_families_in_workers_in_order_and_stamps_them(fams):
    name, release = fams
    slow = Family("slow", f"{name}:slow", "a slow one")
    after = Family("after", f"{name}:quick", "after the slow one", ("slow",))
    free = Family("free", f"{name}:quick", "independent")
    c = Compiler([slow, after, free], jobs=2, load=["slow", "after"]).start()
    assert wait_until(lambda: c.compiled("free"), 30)  # ran beside the slow one, in the second worker
    assert not c.compiled("slow") and not c.compiled("after")  # "after" waits for what it calls
    assert c.progress()["compiling"] == ["a slow one"]
    release.write_text("go")
    assert c.wait(["slow", "after"], 60) and c.ready(["slow", "after", "free"])
    assert c.error is None
    import importlib

    mod = importlib.import_module(name)
    assert mod.CALLS.count("slow") == 1 and mod.CALLS.count("quick") == 1  # loaded here only if asked ("after")
    again = Compiler([slow, after, free], jobs=2, load=["slow"])
    t0 = time.monotonic()
    again.run()  # stamped: no worker is started, "slow" is only loaded (already, in this process)
    assert time.monotonic() - t0 < 1.0 and again.ready(["slow", "after", "free"])


def test_a_family_that_cannot_compile_is_reported(fams):
    name, _ = fams
    c = Compiler([Family("bad", f"{name}:fail", "a broken one")], jobs=1)
    with pytest.raises(RuntimeError, match="a broken one"):
        c.run()


def test_two_programs_starting_at_once_compile_a_family_once(fams):
    """Two compilers (two servers or two test workers on an empty cache) each start a worker for the same family
    (neither finds it stamped): the workers take the family's lock, so the second waits for the first, finds the
    stamp it wrote and returns without running the family again."""
    name, release = fams
    fam = Family("counted", f"{name}:counted", "a family two programs want")
    a, b = Compiler([fam], jobs=1, load=[]).start(), Compiler([fam], jobs=1, load=[]).start()
    assert a.wait(["counted"], 60) and b.wait(["counted"], 60)
    assert a._jobs["counted"].proc is not None and b._jobs["counted"].proc is not None  # both started a worker
    assert a.error is None and b.error is None
    runs = (release.parent / "release.runs").read_text().splitlines()
    assert len(runs) == 1, f"the family ran {len(runs)} times"


@pytest.mark.slow
def test_both_ports_answer_while_compiling_and_health_is_never_ok_before_the_loop_runs(fams, tmp_path):
    from app.live.control.kernels import APP_FAMILIES, Kernels
    from app.live.server import App

    name, release = fams
    families = APP_FAMILIES + (Family("slow", f"{name}:slow", "a slow family"),)
    out = io.StringIO()
    app = App(port=0, api_port=0, sessions_dir=tmp_path / "s", kernels=Kernels(out=out, families=families))
    t0 = time.monotonic()
    app.start(wait=False)
    try:
        api = f"http://127.0.0.1:{app.api_port}"
        h = httpx.get(f"{api}/api/health", timeout=5).json()
        assert time.monotonic() - t0 < 5
        assert h["status"] == "starting" and not h["running"] and h["kernels"]["status"] == "compiling"
        assert h["kernels"]["total"] == len(families) and "a slow family" in h["kernels"]["compiling"]
        assert "compiling kernels" in h["reasons"][0]
        r = httpx.post(f"{api}/api/target", json={"x": 0, "y": 0, "z": 50}, timeout=5)
        assert r.status_code == 503 and r.headers["retry-after"] and "nothing was applied" in r.json()["detail"]
        assert "starting" in httpx.get(f"{api}/", timeout=5).text
        assert httpx.get(f"http://127.0.0.1:{app.port}/", timeout=5).status_code == 200  # the view's page
        assert app.session is None
        time.sleep(0.5)
        assert httpx.get(f"{api}/api/health", timeout=5).json()["status"] == "starting"  # still: never "ok" early
        release.write_text("go")
        assert app.ready.wait(60) and app.boot_error is None
        assert wait_until(lambda: httpx.get(f"{api}/api/health", timeout=5).json()["status"] == "ok", 10)
        h = httpx.get(f"{api}/api/health", timeout=5).json()
        assert h["running"] and h["kernels"]["status"] in ("ready", "background")
        r = httpx.post(f"{api}/api/target", json={"x": 0, "y": 0, "z": 50}, timeout=5)
        assert r.status_code == 200
        assert "compiling kernels (" in out.getvalue() and "a slow family" in out.getvalue()
    finally:
        app.stop()


@pytest.mark.slow
def test_the_robot_moves_while_the_server_still_loads_what_its_view_calls(fams, tmp_path, monkeypatch):
    """A warm start: the loop runs in its own process as soon as that process has its kernels; the server's own
    loads (the view's meshes: compiled already) do not hold it up, and the 3D view is built once they are done."""
    from app.live.control.kernels import APP_FAMILIES, SERVER_FAMILIES, Kernels
    from app.live.server import App

    name, release = fams
    monkeypatch.setenv("CTR_TEST_HOLD_PID", str(os.getpid()))
    families = APP_FAMILIES + (Family("view", f"{name}:held_here", "a family the view calls"),)
    kernels = Kernels(families=families, here=SERVER_FAMILIES + ("view",))
    app = App(port=0, api_port=0, sessions_dir=tmp_path / "s", kernels=kernels).start(wait=False)
    try:
        api = f"http://127.0.0.1:{app.api_port}"
        assert wait_until(lambda: httpx.get(f"{api}/api/health", timeout=5).json()["status"] == "ok", 60)
        h = httpx.get(f"{api}/api/health", timeout=5).json()
        assert h["running"] and h["kernels"]["status"] == "background" and "loading" in h["kernels"]["text"]
        assert app.viewer is None and not app.ready.is_set()  # the view waits for its load
        tip = httpx.get(f"{api}/api/state", timeout=5).json()["tip_mm"]
        r = httpx.post(f"{api}/api/target", json={"x": tip[0], "y": tip[1] + 2.0, "z": tip[2]}, timeout=5)
        assert r.status_code == 200
        assert wait_until(lambda: httpx.get(f"{api}/api/state", timeout=5).json()["tip_mm"][1] > tip[1] + 1.0, 10)
        release.write_text("go")
        assert app.ready.wait(30) and app.boot_error is None and app.viewer is not None
        assert httpx.get(f"{api}/api/health", timeout=5).json()["kernels"]["status"] in ("ready", "background")
    finally:
        app.stop()


def test_a_server_stopped_while_compiling_stops_at_once(fams, tmp_path):
    from app.live.control.kernels import APP_FAMILIES, Kernels
    from app.live.server import App

    name, release = fams
    families = APP_FAMILIES + (Family("slow", f"{name}:slow", "a slow family"),)
    app = App(port=0, api_port=0, sessions_dir=tmp_path / "s", kernels=Kernels(families=families)).start(wait=False)
    time.sleep(0.5)
    t0 = time.monotonic()
    app.stop()
    assert time.monotonic() - t0 < 5 and app.session is None
    assert not list((tmp_path / "s").glob("session-*"))  # no session was begun
    release.write_text("go")  # the worker finishes on its own (its compile is cached)


def test_an_app_raises_the_threads_it_starts_and_gives_its_caller_its_priority_back(tmp_path):
    """App raises the priority of its server threads (app/live/server.py: _raised_priority), never of the
    thread that made it: a script or test that goes on working after start() (and the browser it launches) runs
    at its own priority.  As root (CI) the App's threads are at App.nice (−5)."""
    import threading

    from app.live.server import App

    before = os.getpriority(os.PRIO_PROCESS, 0)
    old = {t.native_id for t in threading.enumerate()}
    app = App(port=0, api_port=0, sessions_dir=tmp_path / "s").start()
    try:
        assert os.getpriority(os.PRIO_PROCESS, 0) == before
        new = [t for t in threading.enumerate() if t.native_id not in old and t.is_alive()]
        assert new, "the App started no thread"
        if app.nice is not None:  # raised: CAP_SYS_NICE (root)
            nices = {t.name: os.getpriority(os.PRIO_PROCESS, t.native_id) for t in new}
            assert set(nices.values()) == {app.nice}, nices
    finally:
        app.stop()


def test_periods_and_lateness_are_measured_from_when_each_period_started():
    from app.live.control.loop import LoopTiming

    t = LoopTiming(capacity=100)
    starts = np.arange(50) * 0.005
    starts[30:] += 0.01  # one period 15 ms long: late
    for s in starts:
        t.record(s, 0.005)
    st = t.stats(now=starts[-1])
    assert st["periods"] == 49
    assert st["period_ms"]["p50"] == pytest.approx(5.0)
    assert st["period_ms"]["max"] == pytest.approx(15.0)
    assert st["late_periods"] == 1 and st["late_share"] == pytest.approx(1 / 2000)  # of a 10 s window at 5 ms
    assert st["late_threshold_ms"] == pytest.approx(7.5)
    assert st["realtime"] == pytest.approx(49 * 0.005 / (starts[-1] - starts[0]))  # 10 ms behind
    assert t.stats(now=starts[-1] + 20)["periods"] == 0  # nothing in the last 10 s


def test_every_logged_step_has_the_wall_clock_it_ran_at(sess):
    t0 = time.time()
    run(sess, 20)
    t1 = time.time()
    sess.log.flush()
    table = sess.log.table()
    wall = table.column("wall_time").to_numpy()
    assert table.schema.field("wall_time").type == "double"
    assert table.schema.field("wall_time").metadata[b"unit"] == b"s"
    assert np.all(np.diff(wall) >= 0) and t0 <= wall[-20] and wall[-1] <= t1


def test_a_command_not_applied_by_its_deadline_is_withdrawn_and_never_applied(tmp_path, monkeypatch):
    import app.live.control.loop as loop_mod
    from app.live.control.session import Session

    monkeypatch.setattr(loop_mod, "COMMAND_TIMEOUT_S", 0.3)
    s = Session("table3", tmp_path)
    blocked = {"n": 0}
    real_tick = s._loop.tick

    def stalled_tick(wall=None):  # one period that takes 1.5 s (a machine that stalls)
        if blocked["n"] == 0:
            blocked["n"] = 1
            time.sleep(1.5)
        real_tick(wall)

    s._loop.tick = stalled_tick
    s.start()
    try:
        before = s.snapshot().target.copy()
        with pytest.raises(TimeoutError, match="withdrawn and will not be applied"):
            s.set_target([5e-3, -25e-3, 50e-3])
        time.sleep(1.5)  # the loop runs again
        np.testing.assert_array_equal(s.snapshot().target, before)
        assert s.loop_timing()["withdrawn_commands"] == 1
        s.set_target([5e-3, -25e-3, 50e-3])  # the next one goes through
        np.testing.assert_allclose(s.snapshot().target, [5e-3, -25e-3, 50e-3])
        assert not [e for e in s.log.events() if e["kind"] == "target" and e.get("time_s", 0) < 0]
    finally:
        s.stop()


def test_health_reports_the_loop_and_the_control_rate_goes_to_1_khz(app):
    api = app.api_url
    h = httpx.get(f"{api}api/health", timeout=5).json()
    assert h["loop"]["dt_ms"] == pytest.approx(5.0) and h["loop"]["periods"] > 0
    assert set(h["loop"]["period_ms"]) == {"p50", "p99", "max"}
    for bad in (0.0005, 0.05, "0.001", None):
        r = httpx.put(f"{api}api/gains", json={"dt": bad}, timeout=5)
        assert r.status_code == 422 or (bad is None and r.status_code == 200)
    r = httpx.put(f"{api}api/gains", json={"dt": 0.001}, timeout=5)
    try:
        assert r.status_code == 200 and r.json()["dt_s"] == 0.001
        s0, t0 = app.session.snapshot().step, time.monotonic()
        time.sleep(1.0)
        steps = app.session.snapshot().step - s0
        assert steps > 0.5 * (time.monotonic() - t0) / 0.001  # about a thousand a second (the bench measures it)
        assert wait_until(lambda: httpx.get(f"{api}api/health", timeout=5).json()["loop"]["dt_ms"] == 1.0, 15)
    finally:
        assert httpx.put(f"{api}api/gains", json={"dt": 0.005}, timeout=5).status_code == 200


def test_expensive_requests_run_in_a_bounded_pool_and_a_full_pool_is_a_429(app):
    from app.live.control.pool import Busy, WorkPool

    pool = WorkPool(capacity=1)
    try:
        first = pool.submit("a nap", time.sleep, 1.0)
        with pytest.raises(Busy):
            pool.submit("another nap", time.sleep, 0.0)
        first.result(60)
        pool.run("a nap", time.sleep, 0.0)  # room again
    finally:
        pool.close()
    body = app.session.snapshot().preset
    text = httpx.get(f"{app.api_url}api/robot", timeout=5).text
    assert body
    cap = app.session.pool.capacity
    app.session.pool.capacity = 0
    try:
        r = httpx.post(f"{app.api_url}api/robot/check", content=text, headers={"content-type": "application/json"})
        assert r.status_code == 429 and int(r.headers["retry-after"]) > 0 and "busy" in r.json()["detail"]
    finally:
        app.session.pool.capacity = cap
    r = httpx.post(
        f"{app.api_url}api/robot/check", content=text, headers={"content-type": "application/json"}, timeout=300
    )
    assert r.status_code == 200 and r.json()["valid"]


def test_a_pool_worker_leaves_when_its_server_is_killed(tmp_path):
    """A server killed with SIGKILL cannot close its pool: its worker (a quarter of a gigabyte of kernels) must
    not wait forever for tasks that never come (app/live/control/pool.py: _exit_with_parent)."""
    import os
    import signal
    import subprocess
    import sys

    script = (
        "import os, sys, time\n"
        "from app.live.control.pool import WorkPool\n"
        "pool = WorkPool()\n"
        "print(pool.run('its pid', os.getpid), flush=True)\n"
        "time.sleep(600)\n"
    )
    server = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        worker = int(server.stdout.readline())
        os.kill(worker, 0)  # alive while its server is
        server.send_signal(signal.SIGKILL)
        server.wait(10)

        def gone():
            try:
                os.kill(worker, 0)
            except ProcessLookupError:
                return True
            try:  # a zombie (no parent reaps it in a container) is gone too
                return open(f"/proc/{worker}/stat").read().split()[2] == "Z"
            except OSError:
                return True

        assert wait_until(gone, 10), "the pool's worker outlived its server"
    finally:
        if server.poll() is None:
            server.kill()


def test_serve_runs_the_loop_in_a_process_of_its_own_and_withdraws_commands_across_it(tmp_path, monkeypatch):
    """The control process stopped (SIGSTOP: a machine that stalls) past a command's deadline: the caller is
    told it was withdrawn, and when the process runs again it does not apply it."""
    import os
    import signal

    import app.live.control.loop as loop_mod
    from app.live.control.process import LoopProcess
    from app.live.control.session import Session

    s = Session("table3", tmp_path, process=True)
    s.start()
    try:
        lp = s._loop
        assert isinstance(lp, LoopProcess) and lp._proc.pid != os.getpid()
        s.set_target([5e-3, -25e-3, 50e-3])  # applied: the caller returns once the loop has it
        np.testing.assert_allclose(s.snapshot().target, [5e-3, -25e-3, 50e-3])
        monkeypatch.setattr(loop_mod, "COMMAND_TIMEOUT_S", 0.3)
        os.kill(lp._proc.pid, signal.SIGSTOP)
        try:
            with pytest.raises(TimeoutError, match="withdrawn and will not be applied"):
                s.set_target([0.0, 0.0, 60e-3])
        finally:
            os.kill(lp._proc.pid, signal.SIGCONT)
        time.sleep(0.5)
        np.testing.assert_allclose(s.snapshot().target, [5e-3, -25e-3, 50e-3])  # never applied
        assert s.snapshot().step > 0 and s.running
        t = s.log.table()
        assert t.num_rows > 0 and np.all(np.diff(t.column("wall_time").to_numpy()) > 0)
    finally:
        s.stop()
    assert not lp._proc.is_alive() and lp._proc.exitcode == 0


def test_a_control_process_started_before_the_imports_becomes_the_loop(tmp_path):
    """`serve` starts the control process first (app/live/control/prestart.py); the Session's LoopProcess takes that one
    (the same pid), sends it its robot, and it runs the loop as a child started by the Session would."""
    from app.live.control import prestart
    from app.live.control.session import Session

    prestart.prestart()
    early = prestart._waiting
    assert early is not None and early.proc.is_alive()
    s = Session("table3", tmp_path, process=True)
    s.start()
    try:
        assert s._loop._proc is early.proc and prestart.take() is None  # taken, and only once
        s.set_target([5e-3, -25e-3, 50e-3])
        np.testing.assert_allclose(s.snapshot().target, [5e-3, -25e-3, 50e-3])
        assert wait_until(lambda: s.snapshot().step > 10, 10) and s.running
    finally:
        s.stop()
    assert not early.proc.is_alive() and early.proc.exitcode == 0


def test_the_state_is_strict_json_before_the_loop_has_stepped(sess):
    """A loop with no steps yet has NaN statistics (the control process's first quarter second): the state the
    API answers with holds null there, never NaN (which would make every answer a 422)."""
    import json

    from app.live.api.state import state_json

    assert np.isnan(sess.loop_stats()["step_time_ms"]["max"])
    body = state_json(sess)
    json.dumps(body, allow_nan=False)
    assert body["loop"]["step_time_ms"]["max"] is None


def test_in_real_time_the_landing_search_takes_a_share_of_the_period_not_a_count_of_solves():
    """A running loop sets the landing search's solves per period from the last search step's speed: about 40 %
    of the period, never above the nominal solves, never below a quarter of them.  Run step by step (the loop not
    running) it keeps the nominal count (tests/test_plant.py: the plant measures each search step it makes)."""
    from types import SimpleNamespace

    from app.live.control.commands import land_budget
    from app.live.control.period import Period
    from ctr_core.controller import Gains
    from ctr_core.kinematics import DEFAULT_STEP

    def paced(last_search, dt=0.005, running=True, period=None):
        period = period or Period(SimpleNamespace(_builder=None, max_step=DEFAULT_STEP, running=running))
        plant = SimpleNamespace(last_search=last_search, budget=land_budget(dt))
        period._pace_landing(SimpleNamespace(plant=plant, gains=Gains(dt=dt)))
        assert plant.last_search is None  # each measurement is used once
        return plant.budget

    assert land_budget(0.005) == 100 and land_budget(0.001) == 20
    assert paced((100, 0.004)) == 50  # 100 solves in 4 ms: 2 ms of the 5 ms period is 50
    assert paced((100, 0.010)) == 25  # a slower machine: no fewer than a quarter of the nominal 100
    assert paced((100, 0.001)) == 100  # a fast one: never more than the nominal
    assert paced((20, 0.002), dt=0.001) == 5  # at 1 kHz: 0.4 ms of the period, at least 5 of the nominal 20
    assert paced((100, 0.010), running=False) == 100  # step by step: deterministic, nominal
    assert paced(None) == 100  # nothing measured yet: nominal
    period = Period(SimpleNamespace(_builder=None, max_step=DEFAULT_STEP, running=True))
    assert paced((100, 0.008), period=period) == 25
    # a new robot (Reset, a preset) or a new rate starts with the nominal budget: the speed measured is kept
    assert paced(None, period=period) == 25 and paced(None, dt=0.001, period=period) == 5
