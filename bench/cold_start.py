"""Benchmark: a first start — `ctr-teleop serve` with an empty numba cache, until its control loop runs.

    python bench/cold_start.py [--warm]

Starts ``python -m app.cli serve`` on free ports with NUMBA_CACHE_DIR pointing at a new empty folder (so every
kernel compiles, as on a fresh install), and polls GET /api/health every 0.1 s.  Prints the seconds from the
process start to (a) the API answering with the control loop running and (b) "kernels": "ready" (the background
compile done), and the terminal lines the server printed meanwhile.  ``--warm`` runs a second start on the cache
the first one filled, the usual case, as the baseline in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def health(port: int):
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health", timeout=0.5) as r:
            return json.loads(r.read())
    except OSError:
        return None


def start(cache: str, timeout: float = 600.0) -> dict:
    api = free_port()
    env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONUNBUFFERED="1")
    with tempfile.TemporaryDirectory() as sessions, tempfile.TemporaryFile("w+") as out:
        t0 = time.monotonic()
        cmd = [sys.executable, "-m", "app.cli", "serve", "--port", str(free_port()), "--api-port", str(api)]
        proc = subprocess.Popen(cmd + ["--sessions-dir", sessions], cwd=ROOT, env=env, stdout=out, stderr=out)
        running = ready = None
        try:
            while time.monotonic() - t0 < timeout and proc.poll() is None:
                h = health(api)
                if h and h.get("running") and running is None:
                    running = time.monotonic() - t0
                if h and h.get("kernels") == "ready":
                    ready = time.monotonic() - t0
                    break
                time.sleep(0.1)
        finally:
            proc.terminate()
            proc.wait(20)
        out.seek(0)
        return {"loop_running_s": running, "kernels_ready_s": ready, "output": out.read()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--warm", action="store_true", help="also start again on the filled cache")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as cache:
        cold = start(cache)
        print("cold start (empty numba cache):")
        print(f"  control loop running after {cold['loop_running_s']:.1f} s (target <= 15 s)")
        print(f"  all kernels ready after    {cold['kernels_ready_s']:.1f} s (the rest compiles in the background)")
        print("  the server printed:\n    " + cold["output"].strip().replace("\n", "\n    "))
        if args.warm:
            warm = start(cache)
            print(
                f"warm start (same cache): loop running after {warm['loop_running_s']:.1f} s, kernels ready after "
                f"{warm['kernels_ready_s']:.1f} s; cold / warm = {cold['loop_running_s'] / warm['loop_running_s']:.1f}x"
            )


if __name__ == "__main__":
    main()
