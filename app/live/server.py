"""`ctr-teleop serve`: one process with the Session's control thread, the viser view and the FastAPI service."""

from __future__ import annotations

import gc
import os
import signal
import socket
import sys
import threading
import time

import uvicorn

from .access import Access, is_loopback
from .api import make_api
from .log import LogUnwritable, check_sessions_dir
from .session import Session
from .viewer import Viewer


class StartError(RuntimeError):
    """The server cannot start (a port in use, a sessions folder that cannot take logs); nothing was created."""


def _fixed_mmap_threshold(threshold: int = 128 * 1024) -> None:
    """glibc: serve every allocation above ``threshold`` bytes from its own mmap, returned to the system when
    freed.  By default glibc raises that threshold after the first large free, and the exports' pieces (MBs,
    made and freed every export) then fragment the heap: a 10-minute soak grew 44 MB a minute.  Elsewhere: nothing."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, threshold)  # M_MMAP_THRESHOLD (setting it also stops glibc adjusting it)
    except (OSError, AttributeError):
        pass


class App:
    """Session + Viewer + API, started and stopped together.  Ports 0 pick free ports (read them back).

    Both ports and the sessions folder are checked before anything is made (StartError names what is wrong), so
    a second server on the same ports leaves no file behind and a user never steers a robot on another port.
    ``token``: asked for by the API and the viewer (app/live/access.py); None on loopback means none, and any
    other host gets a new random token (``app.access.token``)."""

    def __init__(
        self,
        preset: str = "table3",
        host: str = "127.0.0.1",
        port: int = 8080,
        api_port: int = 8000,
        sessions_dir="sessions",
        light: bool = True,
        token: str | None = None,
        scene=None,
    ):
        self.host = host
        self.nice = _raise_process_priority()
        port = port or free_port(host)
        api_port = api_port or free_port(host)
        if port == api_port:
            raise StartError(f"the 3D view and the API need two different ports (both are {port})")
        for p, what, flag in ((port, "3D view", "--port"), (api_port, "API", "--api-port")):
            if not port_free(host, p):
                raise StartError(
                    f"port {p} on {host} ({what}) is in use, by another ctr-teleop?  Choose another with {flag}"
                )
        try:
            check_sessions_dir(sessions_dir)
        except LogUnwritable as exc:
            raise StartError(str(exc)) from None
        self.access = Access.for_host(host, [port, api_port], token)
        self.session = Session(preset, sessions_dir)
        if scene is not None:  # an app/obstacles.SceneMesh (--scene)
            self.session.set_scene(scene)
        self.viewer = Viewer(self.session, host, port, light=light, access=self.access, api_port=api_port)
        if self.viewer.port != port:  # taken between the check and the bind: viser moved on to another port
            self.viewer.stop()
            self.session.stop()
            raise StartError(f"port {port} on {host} (3D view) was taken while starting; choose another with --port")
        self.port = port
        self.api_port = api_port
        self.viewer_url = self.access.url(port)
        self.api_url = self.access.url(api_port)
        self._api = ApiServer(make_api(self.session, self.viewer_url, self.access), host, self.api_port)

    @property
    def open_url(self) -> str:
        """The link to give a user: the viewer itself, or (with a token) the API's /view, which sets the token
        cookie for both ports and redirects to the viewer."""
        if self.access.token is None:
            return self.viewer_url
        return f"{self.api_url}view?token={self.access.token}"

    def start(self) -> App:
        _fixed_mmap_threshold()
        sys.setswitchinterval(5e-4)  # the control thread gets the GIL within 0.5 ms (the default 5 ms = one period)
        gc.collect()
        gc.freeze()  # the ~200k objects of the start-up (numba, viser) are never scanned again: shorter GC pauses
        self.session.start()
        self.viewer.start()
        if not self._api.start():
            self.stop()
            raise StartError(f"the API could not start on {self.host}:{self.api_port} (port in use?)")
        return self

    def stop(self) -> None:
        self._api.stop()
        self.viewer.stop()
        self.session.stop()


class ApiServer:
    """A FastAPI app served by uvicorn in a daemon thread (the live app's API and the replay's)."""

    def __init__(self, api, host: str, port: int, name: str = "ctr-api"):
        config = uvicorn.Config(api, host=host, port=port, log_level="warning", lifespan="off")
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, name=name, daemon=True)

    def start(self, timeout: float = 15.0) -> bool:
        """Start serving; True once it listens, False if it stopped or did not within ``timeout`` seconds."""
        self._thread.start()
        t0 = time.monotonic()
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() - t0 > timeout:
                return False
            time.sleep(0.01)
        return True

    def stop(self) -> None:
        self._server.should_exit = True
        if self._thread.is_alive():
            self._thread.join(5.0)


def _raise_process_priority(nice: int = -5) -> int | None:
    """Ask for a lower nice value for this thread and so for every thread it starts from now on (Linux threads
    inherit it): the threads that hold the interpreter lock the control thread waits for then keep running while
    a browser on the same machine takes both cores.  Needs CAP_SYS_NICE (e.g. root); returns the value or None."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
        return nice
    except (AttributeError, PermissionError, OSError):
        return None


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` now (the OS picks it)."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def port_free(host: str, port: int) -> bool:
    """Whether a server could listen on host:port now (as uvicorn and viser do, with SO_REUSEADDR)."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
            s.listen(1)
        except OSError:
            return False
    return True


def serve(
    preset: str, host: str, port: int, api_port: int, sessions_dir: str, token: str | None = None, scene=None
) -> int:
    quit_ = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):  # explicit: background processes may ignore SIGINT
        signal.signal(sig, lambda *_: quit_.set())
    app = App(preset, host, port, api_port, sessions_dir, token=token, scene=scene).start()
    if not is_loopback(host):
        print(
            f"ctr-teleop: WARNING: listening on {host}, beyond this machine: anyone who can reach it and has the "
            "token below can drive the robot and read its logs",
            flush=True,
        )
    print(
        f"ctr-teleop: {preset} robot at home, stability-aware, control at {1 / app.session.snapshot().gains.dt:.0f} Hz",
        flush=True,
    )
    print(f"  3D view : {app.open_url}", flush=True)
    print(f"  API     : {app.api_url}  (docs {app.api_url}docs)", flush=True)
    if app.access.token is not None:
        print(f"  token   : {app.access.token}  (API: Authorization: Bearer <token>)", flush=True)
    print(f"  log     : {app.session.log.path}", flush=True)
    if scene is not None:
        print(f"  scene   : {scene.name}, {len(scene.mesh.faces)} faces (clearance in /api/state)", flush=True)
    try:
        quit_.wait()
    finally:
        print("ctr-teleop: stopping", flush=True)
        app.stop()
        print(f"ctr-teleop: stopped; {app.session.log.rows} steps in {app.session.log.path}", flush=True)
    return 0
