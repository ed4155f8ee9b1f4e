"""The work pool: expensive requests run in worker processes, never on the control loop's interpreter.

A tube-set check of a 6-tube robot is minutes of solves, a map a second: done in the server's threads they take
the interpreter lock from the control thread.  Here they run in ``WORKERS`` processes of their own (``spawn``,
lower priority: ``nice`` +``NICE``), with the maps' kernels compiled for them by the startup (app/live/control/kernels.py).
The pool is bounded: at most ``CAPACITY`` tasks are running or waiting, and :meth:`WorkPool.submit` beyond that
raises :class:`Busy` (the API answers 429 with ``Retry-After``).  Used by the API's and the Tubes tab's tube
check and by the Maps tab (app/live/view/heatmaps.py).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor

WORKERS = 1  # the control thread keeps a core of the two to itself
CAPACITY = 3  # tasks running or waiting; one more is refused (Busy)
NICE = 10
RETRY_AFTER_S = 5


class Busy(RuntimeError):
    """As many expensive requests are running as the server takes; ``retry_after`` [s]: when to ask again."""

    def __init__(self, what: str, retry_after: int = RETRY_AFTER_S):
        super().__init__(f"the server is busy with as many expensive requests as it takes; {what} was not started")
        self.retry_after = retry_after


def _init() -> None:
    from app.live.control.memory import Trimmer, settle_allocators

    settle_allocators("pool")
    Trimmer().start()  # the exports' pieces freed inside the heap: without it a worker grew 3 MB a minute
    _exit_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the terminal's whole group: the server stops us
    try:
        os.nice(NICE)
    except OSError:
        pass


def _exit_with_parent(every_s: float = 1.0) -> None:
    """A worker whose server is gone (killed with SIGKILL, crashed) leaves too, instead of waiting for tasks that
    never come with a quarter of a gigabyte of kernels: a daemon thread checks the parent every ``every_s``."""
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(every_s)
            if os.getppid() != parent:  # re-parented: the server process has ended
                os._exit(0)

    threading.Thread(target=watch, name="ctr-pool-parent-watch", daemon=True).start()


class WorkPool:
    """A bounded process pool (module docstring); started lazily, on the first task."""

    def __init__(self, workers: int = WORKERS, capacity: int = CAPACITY):
        self.workers = workers
        self.capacity = capacity
        self._lock = threading.Lock()
        self._inflight = 0
        self._executor: ProcessPoolExecutor | None = None
        self._closed = False

    @property
    def inflight(self) -> int:
        return self._inflight

    def submit(self, what: str, fn, *args, **kwargs) -> Future:
        """Run ``fn(*args, **kwargs)`` (a module-level function: it is pickled) in a worker; Busy when full."""
        with self._lock:
            if self._closed:
                raise RuntimeError("the work pool is closed (the server is stopping)")
            if self._inflight >= self.capacity:
                raise Busy(what)
            if self._executor is None:
                self._executor = ProcessPoolExecutor(
                    self.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_init
                )
            self._inflight += 1
        try:
            fut = self._executor.submit(fn, *args, **kwargs)
        except Exception:
            self._release(None)
            raise
        fut.add_done_callback(self._release)
        return fut

    def run(self, what: str, fn, *args, **kwargs):
        """:meth:`submit` and wait for the result (raises what ``fn`` raised)."""
        return self.submit(what, fn, *args, **kwargs).result()

    def _release(self, _fut) -> None:
        with self._lock:
            self._inflight -= 1

    def close(self) -> None:
        """Stop: running tasks are cancelled with their processes (nothing they do is state the server keeps)."""
        with self._lock:
            self._closed = True
            ex, self._executor = self._executor, None
        if ex is not None:
            for p in list(getattr(ex, "_processes", {}).values()):
                p.terminate()
            ex.shutdown(wait=False, cancel_futures=True)
