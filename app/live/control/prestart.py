"""The control process, started first: a warm start's critical path begins before the server's own imports.

`serve` calls :func:`prestart` before it imports anything heavy.  The child (app/live/control/child.py:child_main)
imports the mechanics and, when a family of kernels is already compiled (stamped in numba's cache,
ctr_core/warm.py), loads it, while the server imports its view and API and opens its ports.  The first
:class:`~app.live.control.process.LoopProcess` then :func:`take`\\ s this child and sends it its robot; anything not loaded
yet (a first start: nothing is stamped until the compile workers finish) is loaded then, as before.
A LoopProcess that finds none waiting (a Session made outside `serve`, a second one) starts one the same way.

Measured by `bench/realtime.py cold` (warm start: loop running).  Light on purpose: this module imports only the
standard library.
"""

from __future__ import annotations

import multiprocessing
import threading

SLOTS = 4096  # command slots, used round robin (app/live/control/process.py reads it from here)
CONTROL_FAMILIES = ("loop", "loaded", "landing", "reach", "entry")  # what the loop reaches (ctr_core/warm.py)

_lock = threading.Lock()
_waiting: Prestarted | None = None


class Prestarted:
    """A started control process waiting for its robot: its pipes, its command slots and the process.
    ``families``: those it loads before the robot comes, if they are compiled already."""

    def __init__(self, families=CONTROL_FAMILIES):
        ctx = multiprocessing.get_context("spawn")
        self.cmd_r, self.cmd = ctx.Pipe(duplex=False)
        self.out, self.out_w = ctx.Pipe(duplex=False)
        self.slots = ctx.Array("b", SLOTS, lock=True)
        self.proc = ctx.Process(
            target=_child, args=(self.cmd_r, self.out_w, self.slots, tuple(families)), name="ctr-control", daemon=True
        )
        self.proc.start()


def _child(cmd, out, slots, families) -> None:
    from app.live.control.child import child_main

    child_main(cmd, out, slots, preload=families)


def prestart() -> None:
    """Start the control process now (once); a later LoopProcess takes it."""
    global _waiting
    with _lock:
        if _waiting is None:
            _waiting = Prestarted()


def take() -> Prestarted | None:
    """The waiting control process, if one was started and is alive (each is taken once)."""
    global _waiting
    with _lock:
        p, _waiting = _waiting, None
    return p if p is not None and p.proc.is_alive() else None
