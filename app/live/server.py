"""`ctr-teleop serve`: one process with the Session's control thread, the viser view and the FastAPI service."""

from __future__ import annotations

import signal
import socket
import sys
import threading
import time

import uvicorn

from .api import make_api
from .session import Session
from .viewer import Viewer


class App:
    """Session + Viewer + API, started and stopped together.  Ports 0 pick free ports (read them back)."""

    def __init__(
        self,
        preset: str = "table3",
        host: str = "127.0.0.1",
        port: int = 8080,
        api_port: int = 8000,
        sessions_dir="sessions",
        light: bool = True,
    ):
        self.host = host
        self.session = Session(preset, sessions_dir)
        self.viewer = Viewer(self.session, host, port, light=light)
        self.port = self.viewer.port
        self.api_port = api_port or free_port(host)
        self.viewer_url = f"http://{_display_host(host)}:{self.port}/"
        self.api_url = f"http://{_display_host(host)}:{self.api_port}/"
        config = uvicorn.Config(
            make_api(self.session, self.viewer_url), host=host, port=self.api_port, log_level="warning", lifespan="off"
        )
        self._api = uvicorn.Server(config)
        self._api_thread = threading.Thread(target=self._api.run, name="ctr-api", daemon=True)

    def start(self) -> App:
        sys.setswitchinterval(5e-4)  # the control thread gets the GIL within 0.5 ms (the default 5 ms = one period)
        self.session.start()
        self.viewer.start()
        self._api_thread.start()
        t0 = time.monotonic()
        while not self._api.started:
            if not self._api_thread.is_alive() or time.monotonic() - t0 > 15:
                self.stop()
                raise RuntimeError(f"the API could not start on {self.host}:{self.api_port} (port in use?)")
            time.sleep(0.01)
        return self

    def stop(self) -> None:
        self._api.should_exit = True
        if self._api_thread.is_alive():
            self._api_thread.join(5.0)
        self.viewer.stop()
        self.session.stop()


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` now (the OS picks it)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _display_host(host: str) -> str:
    return "127.0.0.1" if host in ("0.0.0.0", "") else host


def serve(preset: str, host: str, port: int, api_port: int, sessions_dir: str) -> int:
    quit_ = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):  # explicit: background processes may ignore SIGINT
        signal.signal(sig, lambda *_: quit_.set())
    app = App(preset, host, port, api_port, sessions_dir).start()
    print(
        f"ctr-teleop: {preset} robot at home, stability-aware, control at {1 / app.session.snapshot().gains.dt:.0f} Hz",
        flush=True,
    )
    print(f"  3D view : {app.viewer_url}", flush=True)
    print(f"  API     : {app.api_url}  (docs {app.api_url}docs)", flush=True)
    print(f"  log     : {app.session.log.path}", flush=True)
    try:
        quit_.wait()
    finally:
        print("ctr-teleop: stopping", flush=True)
        app.stop()
        print(f"ctr-teleop: stopped; {app.session.log.rows} steps in {app.session.log.path}", flush=True)
    return 0
