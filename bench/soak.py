"""Soak: `ctr-teleop serve` under a random operator, browsers and exports for many minutes.

    python bench/soak.py [--minutes 10] [--browsers 2] [--seed 0]

Starts ``python -m app.cli serve`` (a real process, free ports, a temporary sessions folder), opens ``--browsers``
headless Debian chromium tabs on the viewer (tests/browser.py), and runs a seeded random operator through the API:
a new target every 0.2–1 s anywhere in (and beyond) the workspace, S*, gains, stability-aware and compliance mode
changed mid-motion, trajectories started and stopped, a preset switch every 2 minutes, the whole log exported as
CSV and JSON every 30 s.  Prints one line per minute:

    minute  rss_mb  steps  late  stall_ms  export_stall_ms  http_5xx  refused_422  failures  problems  api_p99_ms

``stall_ms``: the longest gap between two control steps in the minute, minus the 5 ms period (the loop's own
``max_gap_ms``, sampled every second over its last 1000 steps); ``export_stall_ms``: the same, right after an
export.  ``late``: missed deadlines in the minute.  ``api_p99_ms``: the 99th percentile of the operator's
requests in the minute (issue 23's bound: 50 ms during the soak with a tab).  At the end: RSS growth per minute (a
line fit), totals, the latencies by request (a preset switch re-solves the robot and rebuilds the view) and without
the preset switches, and whether the server stayed healthy.  The baseline in the same run is the first minute.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time

import httpx
import numpy as np

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.join(ROOT, "tests"))


def _percentiles(ms: list[float]) -> dict:
    return {"calls": len(ms), "p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99))} if ms else {}


def rss_mb(pid: int) -> float:
    """Resident memory [MB] of the server and every process it started (the control process, the work pool)."""
    import psutil

    try:
        p = psutil.Process(pid)
        return sum(q.memory_info().rss for q in [p, *p.children(recursive=True)]) / 2**20
    except psutil.Error:
        return float("nan")


def memory_parts(pid: int) -> dict[str, float]:
    """Resident memory [MB] by process and kind: ``<role>_anon`` (heap, stacks: what a leak grows) and
    ``<role>_file`` (mapped files: libraries, memory-mapped log parts) for the server and each process it started,
    named as :func:`_role` says (the control process is the first child; pool workers start on first use)."""
    import psutil

    from app.live.control.memory import status_rss

    out: dict[str, float] = {}
    try:
        p = psutil.Process(pid)
        procs = [("server", p)] + [(_role(q), q) for q in p.children(recursive=True)]
    except psutil.Error:
        return out
    for role, q in procs:
        fields = status_rss(q.pid)
        if not fields:
            continue
        for kind, key in (("anon", "RssAnon"), ("file", "RssFile")):
            out[f"{role}_{kind}"] = out.get(f"{role}_{kind}", 0.0) + fields.get(key, 0) / 2**20
    return out


def _role(q) -> str:
    """``tracker`` (multiprocessing's resource tracker) or ``child<pid>`` (the control process, a pool worker)."""
    try:
        cmd = " ".join(q.cmdline())
    except Exception:
        cmd = ""
    return "tracker" if "resource_tracker" in cmd else f"child{q.pid}"


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Operator:
    """A seeded random operator over HTTP; counts answers by class."""

    def __init__(self, api: str, seed: int):
        self.c = httpx.Client(base_url=api, timeout=10.0)
        self.rng = np.random.default_rng(seed)
        self.codes: dict[int, int] = {}
        self.calls: list[tuple[float, str, float]] = []  # (time.time() at the call, "METHOD /path", latency [ms])
        self.presets = ["table3", "table4", "table3-stiffness"]

    def call(self, method: str, path: str, **kw):
        """One request; its latency [ms] goes to ``latency_ms`` (the operator's commands, not the exports)."""
        t = time.perf_counter()
        try:
            r = self.c.request(method, path, **kw)
            self.codes[r.status_code] = self.codes.get(r.status_code, 0) + 1
            return r
        except httpx.HTTPError:
            self.codes[-1] = self.codes.get(-1, 0) + 1
            return None
        finally:
            ms = (time.perf_counter() - t) * 1e3
            self.calls.append((time.time() - ms * 1e-3, f"{method} {path}", ms))

    @property
    def latency_ms(self) -> list[float]:
        """Every call's latency [ms], in order."""
        return [ms for _, _, ms in self.calls]

    @property
    def latency_by_path(self) -> dict[str, list[float]]:
        """The same, by "METHOD /path"."""
        by: dict[str, list[float]] = {}
        for _, path, ms in self.calls:
            by.setdefault(path, []).append(ms)
        return by

    def act(self) -> None:
        rng = self.rng
        u = rng.random()
        if u < 0.6:
            p = rng.normal([0.0, 0.0, 60.0], [30.0, 30.0, 30.0])  # mm; some out of reach, some behind the plate
            self.call("POST", "/api/target", json={"x": p[0], "y": p[1], "z": p[2]})
        elif u < 0.7:
            self.call("PUT", "/api/mode", json={"threshold": float(rng.uniform(-0.2, 1.5))})
        elif u < 0.78:
            self.call("PUT", "/api/mode", json={"stability_aware": bool(rng.random() < 0.7)})
        elif u < 0.86:
            self.call("PUT", "/api/mode", json={"compliance": str(rng.choice(["off", "max", "min"]))})
        elif u < 0.92:
            self.call("PUT", "/api/gains", json={"aS": float(10 ** rng.uniform(-1, 3)), "aD": 10 ** rng.uniform(-3, 0)})
        elif u < 0.96:
            self.call("POST", "/api/trajectory", json={"kind": "torus", "duration_s": float(rng.uniform(2, 8))})
        elif u < 0.98:
            self.call("POST", "/api/trajectory", json={"kind": "none"})
        else:
            self.call("POST", "/api/target", json={"x": float("1e9"), "y": 0, "z": 0})  # refused with 422

    def preset(self, k: int) -> None:
        self.call("PUT", "/api/preset", json={"preset": self.presets[k % len(self.presets)]})


def browsers(url: str, count: int, stop: threading.Event, status: dict) -> None:
    from browser import ARGS, CHROMIUM  # tests/browser.py
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)  # a fresh temporary profile
        pages = [b.new_page(viewport={"width": 1280, "height": 800}) for _ in range(count)]
        for pg in pages:
            pg.goto(url)
        status["browsers"] = count
        k = 0
        while not stop.wait(45.0):  # every 45 s one tab is closed and opened again (a user reconnecting)
            pg = pages[k % count]
            pg.close()
            pages[k % count] = b.new_page(viewport={"width": 1280, "height": 800})
            pages[k % count].goto(url)
            status["reconnects"] = status.get("reconnects", 0) + 1
            status.setdefault("reconnect_times", []).append(time.time())
            k += 1
        b.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--browsers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    api_port, view_port = free_port(), free_port()
    sessions = tempfile.mkdtemp(prefix="ctr-soak-")
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--port", str(view_port), "--api-port", str(api_port)]
        + ["--sessions-dir", sessions],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    api = f"http://127.0.0.1:{api_port}"
    op = Operator(api, args.seed)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 300:
        r = op.call("GET", "/api/health")
        if r is not None and r.status_code == 200 and r.json()["running"]:
            break
        time.sleep(0.5)
    else:
        proc.kill()
        print("the server never became ready")
        return 1
    stop = threading.Event()
    status: dict = {}
    bt = None
    if args.browsers:
        bt = threading.Thread(target=browsers, args=(f"http://127.0.0.1:{view_port}/", args.browsers, stop, status))
        bt.start()
    print(f"soak: {args.minutes:g} min, {args.browsers} browser(s), seed {args.seed}, server pid {proc.pid}")
    print(
        "minute  rss_mb  steps  late  stall_ms  export_stall_ms  http_5xx  refused_422  failures  problems  api_p99_ms"
    )
    start = time.monotonic()
    minute = 0
    rows = []
    state0 = op.c.get("/api/state").json()
    last = {"late": state0["loop"]["missed_deadlines"], "steps": state0["loop"]["steps"], "codes": dict(op.codes)}
    stall = export_stall = 0.0
    next_act = next_export = next_sample = time.monotonic()
    preset_k = 0
    next_preset = start + 120.0
    while minute < args.minutes:
        now = time.monotonic()
        if now >= next_act:
            op.act()
            next_act = now + op.rng.uniform(0.2, 1.0)
        if now >= next_preset:
            preset_k += 1
            op.preset(preset_k)
            next_preset = now + 120.0
        if now >= next_export:
            for path in ("/api/log.csv", "/api/log.json"):
                with op.c.stream("GET", path) as r:
                    for _ in r.iter_bytes():
                        pass
                s = op.c.get("/api/state").json()  # the gap over the last 1000 steps includes the export
                export_stall = max(export_stall, (s["loop"]["max_gap_ms"] or 0.0) - 5.0)
            next_export = now + 30.0
        if now >= next_sample:
            s = op.c.get("/api/state").json()
            stall = max(stall, (s["loop"]["max_gap_ms"] or 0.0) - 5.0)
            next_sample = now + 1.0
        if now - start >= (minute + 1) * 60:
            minute += 1
            s = op.c.get("/api/state").json()
            h = op.c.get("/api/health").json()
            codes = op.codes
            d5 = sum(v for k, v in codes.items() if k >= 500 or k < 0) - sum(
                v for k, v in last["codes"].items() if k >= 500 or k < 0
            )
            d422 = codes.get(422, 0) - last["codes"].get(422, 0)
            minute_ms = op.latency_ms[last.get("calls", 0) :]
            api_p99 = float(np.percentile(minute_ms, 99)) if minute_ms else float("nan")
            late = s["loop"]["missed_deadlines"] - last["late"] if s["loop"]["steps"] >= last["steps"] else 0
            row = dict(
                minute=minute,
                rss_mb=rss_mb(proc.pid),
                steps=s["loop"]["steps"],
                late=late,
                stall_ms=stall,
                export_stall_ms=export_stall,
                http_5xx=d5,
                refused_422=d422,
                failures=s["failures"],
                problems=len(h["reasons"]),
            )
            rows.append(row)
            parts = memory_parts(proc.pid)
            row["parts"] = parts
            print(
                "        memory MB: " + ", ".join(f"{k} {v:.1f}" for k, v in sorted(parts.items())),
                flush=True,
            )
            print(
                f"{minute:6d}  {row['rss_mb']:6.1f}  {row['steps']:6d}  {late:4d}  {stall:8.1f}  "
                f"{export_stall:15.1f}  {d5:8d}  {d422:11d}  {row['failures']:8d}  {row['problems']:8d}  "
                f"{api_p99:10.1f}",
                flush=True,
            )
            last = {
                "late": s["loop"]["missed_deadlines"],
                "steps": s["loop"]["steps"],
                "codes": dict(codes),
                "calls": len(op.latency_ms),
            }
            stall = export_stall = 0.0
        time.sleep(0.02)
    stop.set()
    if bt is not None:
        bt.join(60)
    # the exports alone, on the whole log, with the operator and the browsers gone: the loop's longest gap
    op.call("POST", "/api/pause?paused=false")
    time.sleep(6.0)  # the gap window (the last 1000 steps) now holds no soak activity
    quiet_before = op.c.get("/api/state").json()["loop"]["max_gap_ms"]
    rows_now = op.c.get("/api/state").json()["log"]["rows"]
    t_exp = time.monotonic()
    sizes = {}
    for path in ("/api/log.csv", "/api/log.json"):
        with op.c.stream("GET", path) as r:
            sizes[path] = sum(len(b) for b in r.iter_bytes())
    t_exp = time.monotonic() - t_exp
    end_state = op.c.get("/api/state").json()
    quiet_export = end_state["loop"]["max_gap_ms"]
    h = op.c.get("/api/health").json()
    proc.terminate()
    proc.wait(30)
    shutil.rmtree(sessions, ignore_errors=True)  # the session log (tens of MB an hour): nothing stays in /tmp
    rss = np.array([r["rss_mb"] for r in rows])
    slope = float(np.polyfit(np.arange(len(rss)), rss, 1)[0]) if len(rss) > 2 else float("nan")
    half = rss[len(rss) // 2 :]
    keys = sorted({k for r in rows for k in r.get("parts", {})})
    late_rows = rows[len(rows) // 2 :]
    for k in keys:  # which process, and which kind of memory, grows over the second half
        v = [r["parts"][k] for r in late_rows if k in r.get("parts", {})]
        if len(v) > 2:
            print(
                f"second-half slope {k}: {np.polyfit(np.arange(len(v)), v, 1)[0]:+.2f} MB/min ({v[0]:.1f} -> {v[-1]:.1f})"
            )
    slope2 = float(np.polyfit(np.arange(len(half)), half, 1)[0]) if len(half) > 2 else float("nan")
    summary = {
        "minutes": minute,
        "rss_first_mb": float(rss[0]) if rss.size else None,
        "rss_last_mb": float(rss[-1]) if rss.size else None,
        "rss_growth_mb_per_min": slope,
        "rss_growth_second_half_mb_per_min": slope2,
        "max_stall_ms": max((r["stall_ms"] for r in rows), default=None),
        "max_export_stall_ms": max((r["export_stall_ms"] for r in rows), default=None),
        "late_steps": sum(r["late"] for r in rows),
        "http_5xx_or_dropped": sum(r["http_5xx"] for r in rows),
        "refused_422": sum(r["refused_422"] for r in rows),
        "api_ms": {
            "calls": len(op.latency_ms),
            "p50": float(np.percentile(op.latency_ms, 50)) if op.latency_ms else None,
            "p99": float(np.percentile(op.latency_ms, 99)) if op.latency_ms else None,
            "max": float(np.max(op.latency_ms)) if op.latency_ms else None,
        },
        # a preset switch re-solves the robot and rebuilds the view: its latencies apart from the rest
        "api_ms_by_request": {k: _percentiles(v) for k, v in sorted(op.latency_by_path.items())},
        "api_ms_without_preset_switches": _percentiles(
            [ms for k, v in op.latency_by_path.items() if k != "PUT /api/preset" for ms in v]
        ),
        "browser_reconnects": status.get("reconnects", 0),
        "quiet_gap_ms": quiet_before,
        "export_rows": rows_now,
        "export_mb": {k: round(v / 1e6, 1) for k, v in sizes.items()},
        "export_s": round(t_exp, 2),
        "quiet_export_gap_ms": quiet_export,
        "final_health": h["status"],
        "recent_errors": end_state["recent_errors"],
        "server_exit_code": proc.returncode,
    }
    print("summary: " + json.dumps(summary))
    return 0 if summary["http_5xx_or_dropped"] == 0 and h["status"] == "ok" else 1


if __name__ == "__main__":
    raise SystemExit(main())
