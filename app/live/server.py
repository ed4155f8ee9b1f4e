"""`ctr-teleop serve`: one process with the Session's control thread, the viser view and the FastAPI service."""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading
import time
from contextlib import contextmanager

import uvicorn

from app.live.api.access import Access, is_loopback
from app.live.api.routes import make_api
from app.live.api.starting import starting_api
from app.live.control.commands import LIVE_DT
from app.live.control.kernels import SERVER_FAMILIES, Kernels
from app.live.control.memory import Trimmer, settle_allocators
from app.live.control.session import Session
from app.live.view.client_guard import ClientGuard
from app.live.view.start_panel import StartPanel
from app.live.view.viewer import Viewer, make_server
from app.startcheck import StartError, check_start, free_port, server_ports
from ctr_core import presets


class App:
    """Session + Viewer + API, started and stopped together.  Ports 0 pick free ports (read them back).

    Both ports and the sessions folder are checked before anything is made (StartError names what is wrong), so
    a second server on the same ports leaves no file behind and a user never steers a robot on another port.
    ``token``: asked for by the API and the viewer (app/live/api/access.py); None on loopback means none, and any
    other host gets a new random token (``app.access.token``).

    :meth:`start` opens both ports at once: while the kernels compile (a first start, app/live/control/kernels.py) the
    view shows the compile panel and the API answers "starting"; the Session, its viewer and API follow once
    every kernel the loop can reach is loaded.  ``session`` and ``viewer`` are None until then.  ``process``: the
    control loop in a process of its own (app/live/control/process.py), else a thread of this one (tests that reach
    into the loop)."""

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
        dt: float | None = None,
        kernels: Kernels | None = None,
        process: bool = True,
        foxglove_port: int | None = None,
    ):
        self.host = host
        self.nice: int | None = None  # the raised priority of the App's threads (None: not allowed to raise it)
        port = port or free_port(host)
        api_port = api_port or free_port(host)
        if foxglove_port == 0:
            foxglove_port = free_port(host)
        ports = server_ports(port, api_port, foxglove_port)
        check_start(host, ports, sessions_dir)
        try:
            presets.get(preset)  # a bad name or tube file: refused now, not after the compile
        except ValueError as exc:
            raise StartError(str(exc)) from None
        if dt is not None and not LIVE_DT[0] <= dt <= LIVE_DT[1]:
            raise StartError(f"--dt must be a control period in [{LIVE_DT[0]:g}, {LIVE_DT[1]:g}] s, got {dt:g}")
        self._args = dict(preset=preset, sessions_dir=sessions_dir, light=light, scene=scene, dt=dt, process=process)
        self.access = Access.for_host(host, [p for p, _, _ in ports], token)
        self.kernels = kernels if kernels is not None else Kernels(here=SERVER_FAMILIES if process else None)
        self.session: Session | None = None
        self.viewer: Viewer | None = None
        with _raised_priority() as self.nice:  # viser's threads
            self.server = make_server(host, port, api_port, self.access)
        if self.server.get_port() != port:  # taken between the check and the bind: viser moved on to another port
            self.server.stop()
            raise StartError(f"port {port} on {host} (3D view) was taken while starting; choose another with --port")
        self.guard = ClientGuard(self.server, self.access, set()).install()
        self.port = port
        self.api_port = api_port
        self.viewer_url = self.access.url(port)
        self.api_url = self.access.url(api_port)
        self._switch = Switch(starting_api(self.kernels, self.access, self.viewer_url))
        self._api = ApiServer(self._switch, host, self.api_port)
        self._panel: StartPanel | None = None
        self._boot: threading.Thread | None = None
        self.ready = threading.Event()  # the loop runs (or boot_error says why it cannot)
        self.boot_error: str | None = None
        self._stopping = threading.Event()
        self._trimmer: Trimmer | None = None  # started with the server (start)
        self.foxglove_port = foxglove_port
        self.bridge = None  # the Foxglove bridge (app/live/foxglove/bridge.py), with --foxglove-port

    def _ellipsoid_force(self) -> float:
        return self.viewer.scene.ellipsoid_force if self.viewer is not None else 0.0

    @property
    def open_url(self) -> str:
        """The link to give a user: the viewer itself, or (with a token) the API's /view, which sets the token
        cookie for both ports and redirects to the viewer."""
        if self.access.token is None:
            return self.viewer_url
        return f"{self.api_url}view?token={self.access.token}"

    def start(self, wait: bool = True) -> App:
        """Open both ports and compile the kernels; the loop runs once they are loaded.  ``wait``: return only
        then (StartError if it cannot); else at once (``ready`` is set when the loop runs).

        The threads and processes started until then run at the App's raised priority; the caller's thread
        has its own back on return, so the work it does next (a test, a script, the browser it launches) is
        not raised with them (:func:`_raised_priority`)."""
        with _raised_priority():
            return self._start(wait)

    def _start(self, wait: bool) -> App:
        settle_allocators("server")
        self._trimmer = Trimmer().start()
        sys.setswitchinterval(5e-4)  # the control thread gets the GIL within 0.5 ms (the default 5 ms = one period)
        self._panel = StartPanel(self.server, self.kernels)
        if not self._api.start():
            self.stop()
            raise StartError(f"the API could not start on {self.host}:{self.api_port} (port in use?)")
        if self.foxglove_port is not None:
            from app.live.foxglove.bridge import Bridge

            try:
                self.bridge = Bridge(
                    lambda: self.session, self.host, self.foxglove_port, self.access, self._ellipsoid_force
                ).start()
            except OSError as exc:
                self.stop()
                raise StartError(str(exc)) from None
        self.kernels.start()
        self._boot = threading.Thread(target=self._run_boot, name="ctr-boot", daemon=True)
        self._boot.start()
        if wait:
            self.ready.wait()
            if self.boot_error is not None:
                self.stop()
                raise StartError(self.boot_error)
        return self

    def _run_boot(self) -> None:
        try:
            self._boot_session()
        except Exception as exc:  # the robot cannot be made: say so on both ports instead of dying silently
            self.boot_error = f"the server could not start: {exc}"
        finally:
            self.ready.set()

    def _boot_session(self) -> None:
        while not self.kernels.wait_compiled(0.25):  # compiled: the control process loads them beside us
            if self._stopping.is_set() or self.kernels.error:
                break
        if self.kernels.error:
            raise RuntimeError(self.kernels.error)
        if self._stopping.is_set():
            return
        a = self._args
        session = Session(a["preset"], a["sessions_dir"], kernels=self.kernels, process=a["process"])
        if a["dt"] is not None:
            session.set_gains(dt=a["dt"])
        if a["scene"] is not None:  # an app/obstacles.SceneMesh (--scene)
            session.set_scene(a["scene"])
        self.session = session
        # A loop in a process of its own: Session returned once that process had loaded every kernel the loop
        # reaches, so the robot moves now, and the API with it, while this process loads what its view calls
        # (the meshes: compiled already, a load from the cache).  A loop in a thread of this one waits for them.
        if a["process"] and not self._stopping.is_set():
            self._start_loop(session)
        if not self._wait_loop_kernels():
            return
        self._panel.remove()
        self.viewer = Viewer(
            session, self.host, self.port, light=a["light"], access=self.access, api_port=self.api_port,
            server=self.server, guard=self.guard,
        )  # fmt: skip
        gc.collect()
        gc.freeze()  # the ~200k objects of the start-up (numba, viser) are never scanned again: shorter GC pauses
        if not a["process"]:
            self._start_loop(session)
        self.viewer.start()

    def _start_loop(self, session: Session) -> None:
        session.start()
        self._switch.app = make_api(session, self.viewer_url, self.access)

    def _wait_loop_kernels(self) -> bool:
        """Until this process has loaded its families (True), or a stop (False; App.stop stops the session)."""
        while not self.kernels.wait_loop(0.25):
            if self._stopping.is_set():
                return False
        return not self._stopping.is_set()

    def stop(self) -> None:
        """Stop everything, at any moment (a compile in progress goes on in its worker and is cached)."""
        self._stopping.set()
        if self._trimmer is not None:
            self._trimmer.stop()
        self.kernels.stop()
        if self._boot is not None and self._boot.is_alive():
            self._boot.join(30.0)
        self._api.stop()
        if self.bridge is not None:
            self.bridge.stop()
        if self.viewer is not None:
            self.viewer.stop()
        else:
            if self._panel is not None:
                self._panel.remove()
            self.server.stop()
        if self.session is not None:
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


@contextmanager
def _raised_priority(nice: int = -5):
    """A lower nice value for this thread while inside, and so for every thread and process it starts there
    (Linux threads inherit it): the threads that hold the interpreter lock the control thread waits for then
    keep running while a browser on the same machine takes both cores.  Yields the value, or None where it may
    not be raised (it needs CAP_SYS_NICE, e.g. root).

    On leaving, the thread has its old value back: the caller's own work is not the server's.  Without that, a
    test process that had made an App ran all its later tests at −5 (ps showed a random-operator test at −5
    beside chromium's renderer at 0, which the tests' browser needs).  Linux: PRIO_PROCESS 0 is this thread."""
    try:
        before = os.getpriority(os.PRIO_PROCESS, 0)
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except (AttributeError, PermissionError, OSError):
        yield None
        return
    try:
        yield nice
    finally:
        os.setpriority(os.PRIO_PROCESS, 0, before)  # a higher nice value: always allowed


def serve(
    preset: str,
    host: str,
    port: int,
    api_port: int,
    sessions_dir: str,
    token: str | None = None,
    scene=None,
    dt: float | None = None,
    process: bool = True,
    foxglove_port: int | None = None,
) -> int:
    quit_ = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):  # explicit: background processes may ignore SIGINT
        signal.signal(sig, lambda *_: quit_.set())
    app = App(
        preset, host, port, api_port, sessions_dir, token=token, scene=scene, dt=dt, process=process,
        foxglove_port=foxglove_port,
    )  # fmt: skip
    app.start(wait=False)
    if not is_loopback(host):
        print(
            f"ctr-teleop: WARNING: listening on {host}, beyond this machine: anyone who can reach it and has the "
            "token below can drive the robot and read its logs",
            flush=True,
        )
    print(f"  3D view : {app.open_url}", flush=True)
    print(f"  API     : {app.api_url}  (docs {app.api_url}docs)", flush=True)
    if app.bridge is not None:
        q = "" if app.access.token is None else f"?token={app.access.token}"
        ws = f"ws://{app.access.url(app.bridge.port, '/')[7:]}{q}"
        print(f"  Foxglove: {ws}  (Foxglove app: Open connection → Foxglove WebSocket)", flush=True)
    if app.access.token is not None:
        print(f"  token   : {app.access.token}  (API: Authorization: Bearer <token>)", flush=True)
    t0 = time.monotonic()
    while not app.ready.wait(0.1) and not quit_.is_set():
        pass
    code = 0
    try:
        if app.boot_error is not None:
            print(f"ctr-teleop: {app.boot_error}", file=sys.stderr, flush=True)
            code = 2
        elif app.session is not None:
            rate = 1 / app.session.snapshot().gains.dt
            print(
                f"ctr-teleop: {preset} robot at home, stability-aware, control at {rate:.0f} Hz "
                f"(running {time.monotonic() - t0:.1f} s after the ports opened)",
                flush=True,
            )
            print(f"  log     : {app.session.log.path}", flush=True)
            if scene is not None:
                print(f"  scene   : {scene.name}, {len(scene.mesh.faces)} faces (clearance in /api/state)", flush=True)
            quit_.wait()
    finally:
        print("ctr-teleop: stopping", flush=True)
        app.stop()
        if app.session is not None:
            print(f"ctr-teleop: stopped; {app.session.log.rows} steps in {app.session.log.path}", flush=True)
        else:
            print("ctr-teleop: stopped before the robot started (kernel compiles go on and are cached)", flush=True)
    return code


class Switch:
    """An ASGI app that forwards to ``app``, which can be replaced while serving (the starting API → the real)."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        await self.app(scope, receive, send)
