"""The first seconds of `serve`: both ports answer while the kernels compile, and "ready" means ready.

    App.start ─► ports open at once: the 3D view shows the compile panel (app/live/view/start_panel.py), the API
             │   answers /api/health "starting" (app/live/api/starting.py)
             └─► Kernels: every family of kernels the server can reach compiles in worker processes
                 (ctr_core/warm.py), two at a time, and is loaded here ─► Session, Viewer, API ─► the loop runs

Only the maps' kernels (they run in the work pool, app/live/control/pool.py, never on the loop's path) may still be
compiling once the loop runs; the page and /api/health say so until they are done.
"""

from __future__ import annotations

import sys
import threading
import time

from ctr_core.warm import CORE_FAMILIES, Compiler, Family

FIRST_START = "first start only"
APP_FAMILIES = CORE_FAMILIES + (Family("meshes", "app.live.view.meshes:warm", "the tube meshes of the 3D view"),)
POOL_ONLY = ("maps",)  # compiled for the work pool's processes, never loaded by the server
SERVER_FAMILIES = ("entry", "meshes")  # what the view and the API call when the loop has a process of its own


class Kernels:
    """The server's kernels: compiled by a :class:`ctr_core.warm.Compiler`, loaded here but for ``POOL_ONLY``.

    ``status``: "ready" once every family is compiled, else what is being done; ``loop_compiled``: every family
    the control loop, the view and the API can reach is compiled (:meth:`wait_loop`: and loaded in this process).
    On a warm cache everything is loaded at once and nothing is said."""

    def __init__(self, jobs: int | None = None, out=None, families=APP_FAMILIES, pool_only=POOL_ONLY, here=None):
        """``here``: the families this process loads (default: every one but ``pool_only``); a server whose loop
        runs in its own process (app/live/control/process.py) loads only what its view and API call (SERVER_FAMILIES)."""
        self.families = tuple(families)
        self.loop_families = tuple(f.name for f in self.families if f.name not in pool_only)
        self.here = self.loop_families if here is None else tuple(n for n in here if n in self.loop_families)
        self.compiler = Compiler(self.families, jobs, load=self.here)
        self._out = out or sys.stdout
        self._said = None
        self._watch: threading.Thread | None = None

    # ------------------------------------------------------------------ reading
    @property
    def loop_compiled(self) -> bool:
        """Every family the server reaches is compiled (a loop in a process of its own can run; what this process
        still loads is a load from the cache, in the background)."""
        return all(self.compiler.compiled(n) for n in self.loop_families)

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
        where = "" if not self.loop_compiled else " (in the background)"
        if not p["compiling"]:
            return f"loading the compiled kernels ({p['done']} of {p['total']} ready)"
        return f"compiling kernels ({p['done']} of {p['total']}){where}, {FIRST_START}: {', '.join(p['compiling'])}"

    def progress(self) -> dict:
        """For /api/health: status, families done of total, what compiles now, seconds since the start."""
        p = self.compiler.progress()
        return {
            "status": "ready" if self.ready else ("background" if self.loop_compiled else "compiling"),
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
        while not self.loop_compiled:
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
