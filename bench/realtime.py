"""Benchmark: the real-time loop of `ctr-teleop serve` as an operator meets it, timed from the session log's own
``wall_time`` column (when each control period started), so every figure can be checked against the log.

    python bench/realtime.py cold            # first start on an empty numba cache, then a warm start
    python bench/realtime.py warm [--pairs 5]  # warm starts: control process first against the old order
    python bench/realtime.py first-minutes [--tabs 2] [--dt 0.005]  # empty cache: ports, the first minutes
    python bench/realtime.py tabs [--seconds 60] [--tabs 2]   # 200 Hz, headless Chromium tabs, random operator
    python bench/realtime.py khz [--seconds 30] [--tabs 0]    # 1 kHz (dt = 1 ms)
    python bench/realtime.py checks          # eight concurrent tube checks of a 6-tube robot
    python bench/realtime.py foxglove [--pairs 3] [--seconds 60]  # the Foxglove bridge with a client subscribed

Each starts a real ``python -m app.cli serve`` on free ports with a temporary sessions folder.  ``cold``: seconds
from the process start to both ports answering HTTP, to the loop running (/api/health "ok"), to every kernel
ready; the warm start in the same run is the baseline (a moving robot: the first step logged).  The others print
the periods (start to start) from the log: p50, p99, max, the share over 1.5·dt (the health's "late") and over the
issue's bounds, the steps made against those real time asked for, the slowest step's compute time, and the HTTP
status counts (no 503 is the target); ``tabs`` and ``khz`` also run the same seconds with no tab as the baseline.
``foxglove``: interleaved pairs of ``serve`` without the bridge (the baseline) and with ``--foxglove-port`` and a
Foxglove client (tests/foxglove_client.py) subscribed to every channel; prints the server process's CPU (its own
threads, not the control process: % of one core) beside the periods, and the frames the client received.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``serve`` in a process of its own; ``api``: its API's base URL."""

    def __init__(self, cache: str | None = None, extra=(), early: bool = True):
        """``early`` False: ``serve`` as before app/live/control/prestart.py (the control process started by the Session,
        after the server's imports): the same-run baseline of ``warm``."""
        self.api_port, self.view_port = free_port(), free_port()
        self.sessions = tempfile.mkdtemp(prefix="ctr-rt-")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        if cache is not None:
            env["NUMBA_CACHE_DIR"] = cache
        self.out = tempfile.TemporaryFile("w+")
        self.t0 = time.monotonic()
        argv = ["serve", "--port", str(self.view_port), "--api-port", str(self.api_port)]
        argv += ["--sessions-dir", self.sessions, *extra]
        if early:
            cmd = [sys.executable, "-m", "app.cli", *argv]
        else:
            code = "import sys, app.live.control.prestart as p; p.prestart = lambda: None; from app.cli import main; "
            cmd = [sys.executable, "-c", code + f"sys.exit(main({argv!r}))"]
        self.proc = subprocess.Popen(
            cmd,
            cwd=ROOT,
            env=env,
            stdout=self.out,
            stderr=subprocess.STDOUT,
        )
        self.api = f"http://127.0.0.1:{self.api_port}"
        self.view = f"http://127.0.0.1:{self.view_port}/"
        self.client = httpx.Client(base_url=self.api, timeout=30)

    def health(self):
        try:
            return self.client.get("/api/health", timeout=2).json()
        except (httpx.HTTPError, ValueError):
            return None

    def wait_running(self, timeout: float = 900.0) -> float:
        while time.monotonic() - self.t0 < timeout:
            h = self.health()
            if h and h.get("running"):
                return time.monotonic() - self.t0
            if self.proc.poll() is not None:
                raise RuntimeError("serve exited:\n" + self.output())
            time.sleep(0.1)
        raise RuntimeError("the loop did not start")

    def output(self) -> str:
        self.out.seek(0)
        return self.out.read()

    def periods(self, since_wall: float = 0.0) -> dict:
        """The log's periods from ``wall_time`` (rows whose period started after ``since_wall``)."""
        from app.live.control.log import arrow_schema, read_session

        folder = next(Path(self.sessions).glob("session-*"))
        n = len(json.loads((folder / "meta.json").read_text())["tubes"])
        t = read_session(folder, arrow_schema(n))
        wall = t.column("wall_time").to_numpy()
        step = t.column("step_time").to_numpy()
        keep = wall >= since_wall
        return {"wall": wall[keep], "step": step[keep], "rows": int(keep.sum())}

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        shutil.rmtree(self.sessions, ignore_errors=True)


def summarise(wall: np.ndarray, step: np.ndarray, dt: float, bounds=()) -> str:
    per = np.diff(wall) * 1e3
    if per.size == 0:
        return "no periods"
    asked = (wall[-1] - wall[0]) / dt
    parts = [
        f"{per.size} periods",
        f"p50 {np.percentile(per, 50):.2f} ms",
        f"p99 {np.percentile(per, 99):.2f} ms",
        f"max {per.max():.1f} ms",
        f"late (>{1.5 * dt * 1e3:g} ms) {100 * np.mean(per > 1.5 * dt * 1e3):.2f} %",
    ]
    parts += [f">{b:g} ms {100 * np.mean(per > b):.2f} %" for b in bounds]
    parts += [f"steps/real-time {per.size / asked:.3f}", f"slowest step {step.max() * 1e3:.1f} ms"]
    return ", ".join(parts)


# ---------------------------------------------------------------------------------------------- cold start
def ports_answer(s: Server, timeout: float = 120) -> float:
    while time.monotonic() - s.t0 < timeout:
        try:
            httpx.get(s.view, timeout=1)
            httpx.get(s.api + "/api/health", timeout=1)
            return time.monotonic() - s.t0
        except httpx.HTTPError:
            time.sleep(0.05)
    return float("nan")


def cold(args) -> None:
    cache = tempfile.mkdtemp(prefix="ctr-numba-")
    try:
        for label in ("cold (empty numba cache)", "warm (the same cache)"):
            s = Server(cache)
            try:
                ports = ports_answer(s)
                first = s.health()
                running = s.wait_running()
                ready = None
                while time.monotonic() - s.t0 < 900:
                    h = s.health()
                    if h and h["kernels"]["status"] == "ready":
                        ready = time.monotonic() - s.t0
                        break
                    time.sleep(0.2)
                print(
                    f"{label}: both ports answer after {ports:.1f} s (health then: {first and first['status']}), "
                    f"loop running after {running:.1f} s, every kernel ready after {ready:.1f} s",
                    flush=True,
                )
                if label.startswith("cold"):
                    lines = [ln for ln in s.output().splitlines() if "kernel" in ln]
                    print("  the server printed:\n    " + "\n    ".join(lines), flush=True)
            finally:
                s.stop()
    finally:
        shutil.rmtree(cache, ignore_errors=True)


def warm(args) -> None:
    """Warm starts (the numba cache of this checkout), interleaved: the control process started first (what
    `serve` does) against started by the Session after the server's imports (the baseline)."""
    out = {True: [], False: []}
    for k in range(args.pairs):
        for early in (False, True):
            s = Server(early=early)
            try:
                ports = ports_answer(s)
                running = s.wait_running(120)
            finally:
                s.stop()
            out[early].append(running)
            label = "control process first" if early else "baseline (after imports)"
            print(f"  pair {k + 1}: {label}: ports {ports:.2f} s, loop running {running:.2f} s", flush=True)
    a, b = np.median(out[False]), np.median(out[True])
    print(
        f"warm start, loop running: baseline median {a:.2f} s, control process first median {b:.2f} s "
        f"({a / b:.2f}x; {args.pairs} interleaved pairs)"
    )


# ---------------------------------------------------------------------------------------------- first minutes
def first_minutes(args) -> None:
    """On an empty numba cache, ``args.tabs`` Chromium tabs open the 3D view as soon as it answers (a user who
    opens the page while the kernels compile) and stay open through the operator's first minutes."""
    from soak import browsers

    cache = tempfile.mkdtemp(prefix="ctr-numba-")
    s = Server(cache, extra=("--dt", repr(args.dt)))
    codes: dict[int, int] = {}
    stop, status = threading.Event(), {}
    th = None
    try:
        ports = ports_answer(s)
        if args.tabs:
            th = threading.Thread(target=browsers, args=(s.view, args.tabs, stop, status), daemon=True)
            th.start()
        running = s.wait_running()
        print(
            f"ports after {ports:.1f} s, loop running after {running:.1f} s (empty cache; "
            f"{status.get('browsers', 0)} of {args.tabs} tabs open by then)",
            flush=True,
        )
        w0 = time.time()

        def call(method, path, **kw):
            r = s.client.request(method, path, **kw)
            codes[r.status_code] = codes.get(r.status_code, 0) + 1
            return r

        call("POST", "/api/target", json={"x": 60, "y": 0, "z": 40})  # the workspace's edge
        time.sleep(4)
        call("POST", "/api/target", json={"x": 0, "y": 0, "z": 80})  # on the axis
        time.sleep(3)
        call("POST", "/api/reset")  # from home, as Fig. 4: the unaware torus snaps twice
        call("PUT", "/api/mode", json={"stability_aware": False})
        call("POST", "/api/trajectory", json={"kind": "torus", "duration_s": 10})
        time.sleep(11)
        torus_snaps = s.client.get("/api/state").json()["snaps"]  # read now: a reset starts the count again
        call("POST", "/api/reset")
        call("PUT", "/api/mode", json={"stability_aware": True, "compliance": "max"})
        call("POST", "/api/target", json={"x": 18, "y": 0, "z": 55})
        time.sleep(4)
        call("PUT", "/api/mode", json={"compliance": "min"})
        time.sleep(4)
        call("PUT", "/api/mode", json={"compliance": "off"})
        call("PUT", "/api/load", json={"mass_g": 50, "gravity": "-y"})
        time.sleep(4)
        call("DELETE", "/api/load")
        call("PUT", "/api/preset", json={"preset": "table4"})
        time.sleep(3)
        call("POST", "/api/target", json={"x": 40, "y": 0, "z": 110})
        time.sleep(4)
        snaps = s.client.get("/api/state").json()["snaps"]
        p = s.periods(w0)
        print(
            f"first minutes at dt {args.dt * 1e3:g} ms: " + summarise(p["wall"], p["step"], args.dt, (50.0,)),
            flush=True,
        )
        print(
            f"  snaps: {torus_snaps} in the unaware torus, {snaps} after it (stability-aware), "
            f"HTTP {dict(sorted(codes.items()))}, tabs {status.get('browsers', 0)}",
            flush=True,
        )
    finally:
        stop.set()
        if th is not None:  # the tabs close before the interpreter exits (a playwright torn down at exit crashed it)
            th.join(30)
        s.stop()
        shutil.rmtree(cache, ignore_errors=True)


# ---------------------------------------------------------------------------------------------- tabs and 1 kHz
def run_operator(s: Server, seconds: float, tabs: int, seed: int) -> dict:
    from soak import Operator, browsers

    op = Operator(s.api, seed)
    stop = threading.Event()
    status: dict = {}
    th = None
    if tabs:
        th = threading.Thread(target=browsers, args=(s.view, tabs, stop, status), daemon=True)
        th.start()
        t_wait = time.monotonic()
        while status.get("browsers") != tabs and time.monotonic() - t_wait < 60:
            time.sleep(0.2)
        time.sleep(5)  # the pages load and connect
    w0 = time.time()
    t_end = time.monotonic() + seconds
    lat = []
    rng = np.random.default_rng(seed)
    while time.monotonic() < t_end:
        t = time.perf_counter()
        op.act()
        lat.append(time.perf_counter() - t)
        time.sleep(float(rng.uniform(0.1, 0.3)))
    stop.set()
    if th is not None:
        th.join(30)
    p = s.periods(w0)
    p["codes"] = op.codes
    p["api_ms"] = np.array(lat) * 1e3
    p["slowest"] = sorted((ms, path, t - w0) for t, path, ms in op.calls)[-3:][::-1]
    p["reconnects"] = [t - w0 for t in status.get("reconnect_times", [])]
    return p


def tabs_bench(args, dt: float, bounds) -> None:
    extra = (["--dt", str(dt)] if dt != 0.005 else []) + (["--loop-thread"] if args.thread else [])
    for tabs in dict.fromkeys((0, args.tabs)):
        s = Server(None, extra)
        try:
            s.wait_running()
            time.sleep(3)
            p = run_operator(s, args.seconds, tabs, args.seed)
            print(
                f"loop {'thread' if args.thread else 'process'}, dt {dt * 1e3:g} ms, {tabs} tab(s), "
                f"{args.seconds:g} s: " + summarise(p["wall"], p["step"], dt, bounds)
            )
            print(
                f"  API latency p50 {np.percentile(p['api_ms'], 50):.1f} ms, p99 {np.percentile(p['api_ms'], 99):.1f} "
                f"ms; HTTP {dict(sorted(p['codes'].items()))}; slowest "
                + ", ".join(f"{path} {ms:.0f} ms (at {t:.1f} s)" for ms, path, t in p["slowest"])
                + "".join(f"; a tab reconnected at {t:.1f} s" for t in p["reconnects"]),
                flush=True,
            )
        finally:
            s.stop()


# ---------------------------------------------------------------------------------------------- Foxglove
def process_cpu_s(pid: int) -> float:
    """CPU seconds (user + system) of one process's own threads (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def foxglove_bench(args) -> None:
    from foxglove_client import FoxgloveClient

    topics = ["/robot", "/tf", "/joint_states", "/stability", "/compliance", "/events"]
    res: dict = {False: [], True: []}
    for pair in range(args.pairs):
        for bridge in (False, True):
            port = free_port()
            s = Server(None, ["--foxglove-port", str(port)] if bridge else [])
            client, stop, th = None, threading.Event(), None
            try:
                s.wait_running()
                time.sleep(3)
                if bridge:
                    client = FoxgloveClient(f"ws://127.0.0.1:{port}/")
                    client.pump(5.0, until=lambda: len(client.channels) >= len(topics))
                    client.subscribe(topics)

                    def pump():
                        while not stop.is_set():
                            client.pump(0.5)

                    th = threading.Thread(target=pump, daemon=True)
                    th.start()
                    time.sleep(2)
                c0, w0 = process_cpu_s(s.proc.pid), time.monotonic()
                p = run_operator(s, args.seconds, 0, args.seed + pair)
                cpu = 100 * (process_cpu_s(s.proc.pid) - c0) / (time.monotonic() - w0)
                stop.set()
                if th is not None:
                    th.join(5)
                got = ""
                if client is not None:
                    robot = sum(1 for t, _, _ in client.received if t == "/robot")
                    got = f"; client got {len(client.received)} messages, {robot / args.seconds:.1f} /robot frames/s"
                late = float(np.mean(np.diff(p["wall"]) > 1.5 * 0.005) * 100)
                res[bridge].append((cpu, late))
                print(
                    f"pair {pair + 1} {'bridge + client' if bridge else 'no bridge     '}: server CPU {cpu:5.1f} % of a "
                    f"core; " + summarise(p["wall"], p["step"], 0.005, (7.5, 25.0)) + got,
                    flush=True,
                )
            finally:
                if client is not None:
                    client.close()
                s.stop()
    a, b = np.array(res[False]), np.array(res[True])
    print(
        f"median server CPU: no bridge {np.median(a[:, 0]):.1f} %, bridge + client {np.median(b[:, 0]):.1f} % "
        f"(+{np.median(b[:, 0]) - np.median(a[:, 0]):.1f} points of a core; median of the pairs' differences "
        f"+{np.median(b[:, 0] - a[:, 0]):.1f}; target <= 2); late periods {np.median(a[:, 1]):.2f} % vs "
        f"{np.median(b[:, 1]):.2f} %"
    )


# ---------------------------------------------------------------------------------------------- tube checks
def checks(args) -> None:
    from test_tubefile import robot  # tests/test_tubefile.py: n nested tubes, shorter and more curved outward

    six = "a 6-tube robot"
    text = json.dumps(robot(6))
    s = Server(None)
    try:
        s.wait_running()
        time.sleep(3)
        w0 = time.time()
        codes: dict = {}
        times = []

        def one():
            t = time.monotonic()
            try:
                r = httpx.post(
                    s.api + "/api/robot/check", content=text, headers={"content-type": "application/json"}, timeout=600
                )
                codes[r.status_code] = codes.get(r.status_code, 0) + 1
            except httpx.HTTPError:
                codes[-1] = codes.get(-1, 0) + 1
            times.append(time.monotonic() - t)

        ths = [threading.Thread(target=one) for _ in range(8)]
        for t in ths:
            t.start()
        for t in ths:
            t.join()
        p = s.periods(w0)
        per = np.diff(p["wall"]) * 1e3
        print(
            f"8 concurrent checks of {six}: HTTP {codes}, answered in {min(times):.1f}–{max(times):.1f} s; loop: "
            + summarise(p["wall"], p["step"], 0.005)
            + f"; latest period {per.max() - 5.0:.2f} ms late",
            flush=True,
        )
    finally:
        s.stop()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=["cold", "warm", "first-minutes", "tabs", "khz", "checks", "foxglove"])
    ap.add_argument("--pairs", type=int, default=5, help="warm, foxglove: interleaved pairs")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--tabs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dt", type=float, default=0.005, help="first-minutes: the control period [s] (serve --dt)")
    ap.add_argument("--thread", action="store_true", help="the loop as a thread of the server (the baseline)")
    args = ap.parse_args(argv)
    if args.what == "cold":
        cold(args)
    elif args.what == "warm":
        warm(args)
    elif args.what == "first-minutes":
        first_minutes(args)
    elif args.what == "tabs":
        tabs_bench(args, 0.005, (6.0, 7.5, 25.0))
    elif args.what == "khz":
        if args.tabs == 2 and "--tabs" not in (argv or sys.argv):
            args.tabs = 1
        tabs_bench(args, 0.001, (1.5, 2.0))
    elif args.what == "foxglove":
        foxglove_bench(args)
    else:
        checks(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
