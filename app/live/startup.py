"""The first seconds of `serve`: both ports answer while the kernels compile, and "ready" means ready.

    App.start ─► ports open at once: the 3D view shows the compile panel, the API answers /api/health "starting"
             └─► Kernels: every family of kernels the server can reach compiles in worker processes
                 (ctr_core/warm.py), two at a time, and is loaded here ─► Session, Viewer, API ─► the loop runs

Only the maps' kernels (they run in the work pool, app/live/pool.py, never on the loop's path) may still be
compiling once the loop runs; the page and /api/health say so until they are done.
"""

from __future__ import annotations

import sys
import threading
import time

from fastapi import FastAPI
from fastapi.responses import HTMLResponse, JSONResponse

from ctr_core import __version__
from ctr_core.warm import CORE_FAMILIES, Compiler, Family

FIRST_START = "first start only"
APP_FAMILIES = CORE_FAMILIES + (Family("meshes", "app.live.meshes:warm", "the tube meshes of the 3D view"),)
POOL_ONLY = ("maps",)  # compiled for the work pool's processes, never loaded by the server
SERVER_FAMILIES = ("entry", "meshes")  # what the view and the API call when the loop has a process of its own


class Kernels:
    """The server's kernels: compiled by a :class:`ctr_core.warm.Compiler`, loaded here but for ``POOL_ONLY``.

    ``status``: "ready" once every family is compiled, else what is being done; ``loop_ready``: every family the
    control loop, the view and the API can reach is loaded in this process.  On a warm cache everything is
    loaded at once and nothing is said."""

    def __init__(self, jobs: int | None = None, out=None, families=APP_FAMILIES, pool_only=POOL_ONLY, here=None):
        """``here``: the families this process loads (default: every one but ``pool_only``); a server whose loop
        runs in its own process (app/live/process.py) loads only what its view and API call (SERVER_FAMILIES)."""
        self.families = tuple(families)
        self.loop_families = tuple(f.name for f in self.families if f.name not in pool_only)
        self.here = self.loop_families if here is None else tuple(n for n in here if n in self.loop_families)
        self.compiler = Compiler(self.families, jobs, load=self.here)
        self._out = out or sys.stdout
        self._said = None
        self._watch: threading.Thread | None = None

    # ------------------------------------------------------------------ reading
    @property
    def loop_ready(self) -> bool:
        """Every family the server reaches is compiled, and those of this process are loaded."""
        return self.compiler.ready(self.loop_families)

    @property
    def ready(self) -> bool:
        return self.compiler.ready([f.name for f in self.families])

    @property
    def error(self) -> str | None:
        return self.compiler.error

    def compiled(self, name: str) -> bool:
        """Whether family ``name`` is compiled (a family this server does not have counts as compiled)."""
        return name not in self.compiler._jobs or self.compiler.compiled(name)

    @property
    def status(self) -> str:
        if self.ready:
            return "ready"
        p = self.compiler.progress()
        where = "" if not self.loop_ready else " (in the background)"
        if not p["compiling"]:
            return f"loading the compiled kernels ({p['done']} of {p['total']} ready)"
        return f"compiling kernels ({p['done']} of {p['total']}){where}, {FIRST_START}: {', '.join(p['compiling'])}"

    def progress(self) -> dict:
        """For /api/health: status, families done of total, what compiles now, seconds since the start."""
        p = self.compiler.progress()
        return {
            "status": "ready" if self.ready else ("background" if self.loop_ready else "compiling"),
            "done": p["done"],
            "total": p["total"],
            "compiling": p["compiling"],
            "elapsed_s": p["elapsed_s"],
            "text": self.status,
        }

    # ------------------------------------------------------------------ running
    def start(self) -> Kernels:
        self.compiler.start()
        self._watch = threading.Thread(target=self._announce, name="ctr-compile-notice", daemon=True)
        self._watch.start()
        return self

    def run(self) -> None:
        """Compile and load every family in the caller's thread (a Session made outside an App: scripts, tests)."""
        self.compiler.run()

    def wait_loop(self, timeout: float | None = None) -> bool:
        """Every family the server reaches is compiled and those of this process loaded (True), or ``timeout``."""
        return self.compiler.wait(self.loop_families, timeout)

    def wait_compiled(self, timeout: float | None = None) -> bool:
        """Every family the server reaches is compiled into the cache (another process may load it now)."""
        t_end = None if timeout is None else time.monotonic() + timeout
        while not all(self.compiler.compiled(n) for n in self.loop_families):
            if self.compiler.error or (t_end is not None and time.monotonic() > t_end):
                return False
            time.sleep(0.05)
        return True

    def stop(self) -> None:
        self.compiler.stop()

    def _announce(self) -> None:
        """One terminal line each time the progress changes, only while something compiles (not on a warm start)."""
        stop = self.compiler._stop
        while not stop.wait(0.25):
            p = self.compiler.progress()
            compiling = bool(p["compiling"])
            key = (p["done"], tuple(p["compiling"]))
            if compiling and key != self._said:
                self._said = key
                print(f"ctr-teleop: {self.status}", file=self._out, flush=True)
            if self.ready:
                if self._said is not None:
                    print(f"ctr-teleop: every kernel ready after {p['elapsed_s']:.1f} s", file=self._out, flush=True)
                return


# ---------------------------------------------------------------------------------------------- the API, starting
class Switch:
    """An ASGI app that forwards to ``app``, which can be replaced while serving (the starting API → the real)."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        await self.app(scope, receive, send)


def starting_api(kernels: Kernels, access, viewer_url: str | None) -> FastAPI:
    """What the API port answers while the kernels compile: /api/health "starting" with the progress, a landing
    page that says so, and 503 with Retry-After for everything else (nothing is accepted and queued)."""
    from .api import AccessGuard

    api = FastAPI(title="ctr-teleop (starting)", version=__version__, docs_url=None, redoc_url=None, openapi_url=None)
    api.add_middleware(AccessGuard, access=access)

    def health_body():
        k = kernels.progress()
        reasons = [kernels.error] if kernels.error else [k["text"]]
        return {
            "status": "starting",
            "reasons": reasons,
            "version": __version__,
            "viewer_url": viewer_url,
            "running": False,
            "time_s": None,
            "kernels": k,
            "loop": None,
        }

    @api.get("/api/health")
    def health():
        return health_body()

    @api.get("/")
    def index():
        k = kernels.progress()
        return HTMLResponse(
            "<!doctype html><meta charset=utf-8><meta http-equiv=refresh content=2><title>ctr-teleop: starting"
            f"</title><body style='font-family:sans-serif'><h1>ctr-teleop is starting</h1><p>{k['text']}</p>"
            f"<p>The 3D view: <a href='{viewer_url}'>{viewer_url}</a>. This page reloads itself.</p>"
        )

    @api.api_route("/{path:path}", methods=["GET", "POST", "PUT", "DELETE", "PATCH"])
    def starting(path: str):
        k = kernels.progress()
        return JSONResponse(
            status_code=503,
            content={"detail": f"the server is starting: {k['text']}; nothing was applied", "kernels": k},
            headers={"Retry-After": "2"},
        )

    return api


# ---------------------------------------------------------------------------------------------- the view, starting
class StartPanel:
    """The compile panel in the 3D view until the loop runs (a progress bar and what compiles)."""

    def __init__(self, server, kernels: Kernels):
        self.kernels = kernels
        g = server.gui
        self.title = g.add_markdown("**ctr-teleop** is starting")
        self.bar = g.add_progress_bar(0.0, animated=True)
        self.text = g.add_markdown(self._text())
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ctr-start-panel", daemon=True)
        self._thread.start()

    def _text(self) -> str:
        p = self.kernels.progress()
        return f"{self.kernels.status}. {p['elapsed_s']:.0f} s so far (about two minutes on a 2-core machine)."

    def _run(self) -> None:
        while not self._stop.wait(0.25):
            p = self.kernels.progress()
            self.bar.value = 100.0 * p["done"] / max(1, p["total"])
            self.text.content = self._text()

    def remove(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for h in (self.title, self.bar, self.text):
            h.remove()
