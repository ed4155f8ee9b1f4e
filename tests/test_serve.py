"""`ctr-teleop serve` as a real process: URLs printed, clean stop on SIGINT/SIGTERM, and kill -9 loses ≤ 1 s."""

import os
import re
import signal
import subprocess
import sys
import time

import httpx
import pytest

from app.live.server import free_port


def start(tmp_path):
    api = free_port()
    view = free_port()
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "app.cli",
            "serve",
            "--port",
            str(view),
            "--api-port",
            str(api),
            "--sessions-dir",
            str(tmp_path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    url = f"http://127.0.0.1:{api}"
    t0 = time.monotonic()
    while time.monotonic() - t0 < 300:
        try:
            if httpx.get(url + "/api/health", timeout=1).json()["running"]:  # both ports answer before that
                return p, url, view
        except httpx.HTTPError:
            pass
        if p.poll() is not None:
            raise AssertionError(p.stdout.read())
        time.sleep(0.1)
    p.kill()
    raise AssertionError("server did not come up")


def session_rows(tmp_path) -> int:
    """Steps on disk in the one session folder (Parquet parts, or the CSV journal a kill -9 left)."""
    from app.live.control.log import arrow_schema, read_session

    folders = list(tmp_path.glob("session-*"))
    assert len(folders) == 1 and folders[0].is_dir()
    return read_session(folders[0], arrow_schema(3)).num_rows


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.slow
def test_serve_stops_cleanly_and_loses_nothing(tmp_path, sig):
    p, url, view = start(tmp_path)
    httpx.post(url + "/api/target", json={"x": 5, "y": -25, "z": 50})
    time.sleep(0.5)
    steps = httpx.get(url + "/api/state").json()["step"]
    p.send_signal(sig)
    out, _ = p.communicate(timeout=60)  # a guard against a hang, not a timing (5.1 s once on a loaded 2-core host)
    assert p.returncode == 0, out
    assert f"http://127.0.0.1:{view}/" in out and url in out
    m = re.search(r"stopped; (\d+) steps", out)
    assert m, out
    assert session_rows(tmp_path) == int(m.group(1)) >= steps  # every step made is on disk


@pytest.mark.slow
def test_kill_9_loses_at_most_the_last_second(tmp_path):
    p, url, _ = start(tmp_path)
    time.sleep(1.0)
    steps = httpx.get(url + "/api/state").json()["step"]
    p.kill()  # SIGKILL: no handler, no flush
    p.wait(10)
    assert session_rows(tmp_path) >= steps - 200  # 200 steps = 1 s at dt = 5 ms
