"""The control process's own side (started by app/live/control/prestart.py; the server's handle on it is
app/live/control/process.py): the loop in this main thread, a receiver thread for the server's messages, one
sender thread for the snapshots, acks and statistics.  See process.py's docstring for the picture.
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading
import time
from types import SimpleNamespace

from app.live.control.commands import Robot
from app.live.control.loop import ControlLoop, _Pending

STATS_EVERY_S = 0.25  # the loop's statistics come with the snapshots this often
CHILD_PRIORITY = 5  # SCHED_FIFO priority of the control process's threads (its loop thread asks for 10)
SWITCH_S = 5e-4  # this process's switch interval: the loop, woken, waits at most this long for the GIL


class SharedSlot:
    """One command's fate in the process-shared array (see loop._Pending): QUEUED → TAKEN or WITHDRAWN."""

    __slots__ = ("array", "i")

    def __init__(self, array, i: int):
        self.array, self.i = array, i

    def move(self, old: int, new: int) -> bool:
        with self.array.get_lock():
            if self.array[self.i] != old:
                return False
            self.array[self.i] = new
            return True


class _Ack:
    """loop._Pending's ``done`` for a command from the server: its slot goes back with the next snapshot."""

    __slots__ = ("sender", "i")

    def __init__(self, sender, i):
        self.sender, self.i = sender, i

    def set(self) -> None:
        self.sender.ack(self.i)


class _Sender:
    """The child's one writer of the pipe to the server: the newest snapshot, the acks, the statistics."""

    def __init__(self, conn, loop):
        self.conn, self.loop = conn, loop
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._snap = None
        self._acks: list[int] = []
        self._extra: list = []
        self._stop = threading.Event()
        self._stats_at = 0.0
        self.thread = threading.Thread(target=self._run, name="ctr-control-sender", daemon=True)
        self.thread.start()

    def snapshot(self, snap) -> None:
        self._snap = snap
        self._wake.set()

    def ack(self, i: int) -> None:
        with self._lock:
            self._acks.append(i)
        self._wake.set()

    def send(self, msg) -> None:
        with self._lock:
            self._extra.append(msg)
        self._wake.set()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self.thread.join(5.0)

    def stats(self) -> dict:
        L = self.loop
        log = L.log
        return {
            "running": L.running,
            "loop_stats": L.loop_stats(),
            "timing": L.timing_stats(),
            "errors": [list(e) for e in L.errors],
            "log_error": log.error if log is not None else None,
            "events_recorded": log.events_recorded if log is not None else 0,
        }

    def _run(self) -> None:
        while True:
            self._wake.wait(STATS_EVERY_S)
            self._wake.clear()
            with self._lock:
                snap, self._snap = self._snap, None
                acks, self._acks = self._acks, []
                extra, self._extra = self._extra, []
            now = time.monotonic()
            stats = None
            if now - self._stats_at >= STATS_EVERY_S or snap is not None and self._stats_at == 0.0:
                stats, self._stats_at = self.stats(), now
            try:
                if snap is not None or acks or stats is not None:
                    self.conn.send(("snap", snap or self.loop.snapshot, acks, stats))
                for msg in extra:
                    self.conn.send(msg)
            except (OSError, EOFError):
                return
            if self._stop.is_set():
                return


def child_main(cmd, out, slots, preload=()) -> None:
    """The control process (started by app/live/control/prestart.py): load the ``preload`` families already compiled, wait
    for the first message, ("init", robot_args, sessions_dir, max_step, kernels), load those kernels, make the
    robot and its log, and run the loop in this main thread."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the server stops us (Ctrl-C reaches the whole group)
    from app.live.control.memory import settle_allocators

    settle_allocators("control")
    sys.setswitchinterval(SWITCH_S)  # a spawned process starts at Python's 5 ms, a whole period at 200 Hz
    try:  # every thread of this process (sender, log writer) above the server and the browsers: one that holds
        # the interpreter lock the control thread waits for must not be preempted; the loop's own thread asks
        # for a higher priority still (loop.ControlLoop._raise_priority)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(CHILD_PRIORITY))
    except (AttributeError, PermissionError, OSError):
        pass
    from ctr_core.warm import CORE_FAMILIES, load_family, stamped

    try:
        for fam in CORE_FAMILIES:
            if fam.name in preload and stamped(fam):  # a warm cache: load now, while the server imports
                load_family(fam)
    except Exception:  # loaded again (or compiled) below, where a failure is reported
        pass
    try:
        msg = cmd.recv()
    except (EOFError, OSError):
        return
    if msg[0] != "init":
        return
    _, robot_args, sessions_dir, max_step, kernels = msg
    try:
        for fam in kernels:
            load_family(fam)
        robot = Robot.at_home(**robot_args)
        loop = ControlLoop(robot, sessions_dir, max_step)
    except Exception as exc:
        out.send(("failed", f"the control process could not start: {exc!r}"))
        return
    clearance = SimpleNamespace(value_m=float("nan"))
    loop.clearance = clearance
    sender = _Sender(out, loop)
    loop.on_publish = sender.snapshot
    loop.publish()
    start = threading.Event()
    receiver = threading.Thread(
        target=_receive, args=(cmd, loop, sender, slots, clearance, start), name="ctr-control-commands", daemon=True
    )
    receiver.start()
    start.wait()
    gc.collect()
    gc.freeze()  # numba's and numpy's start-up objects are never scanned again: a full collection took 0.2 s
    if not loop._stop.is_set():
        try:
            loop.run_here()
        except BaseException:
            pass
    loop._drain()
    loop.publish()
    loop.log.close()
    sender.stop()
    try:
        out.send(("stopped",))
    except (OSError, EOFError):
        pass


def _receive(cmd, loop: ControlLoop, sender: _Sender, slots, clearance, start: threading.Event) -> None:
    """The child's receiver thread: the server's messages ("cmd", "event", "clear", "flush", "start", "stop")
    until "stop" or a closed pipe, then the loop is asked to stop."""
    try:
        while True:
            msg = cmd.recv()
            kind = msg[0]
            if kind == "cmd":
                _, i, command = msg
                loop._commands.put(_Pending(command, _Ack(sender, i), SharedSlot(slots, i)))
                if not loop.running:
                    loop._drain()
            elif kind == "event":
                _, what, t, fields = msg
                loop.log.event(what, t, **fields)
            elif kind == "clear":
                clearance.value_m = msg[1]
            elif kind == "flush":
                loop.log.flush()
                part, size = loop.log._sync()
                sender.send(("flushed", msg[1], part, size))
            elif kind == "start":
                start.set()
            elif kind == "stop":
                break
    except (EOFError, OSError):
        pass
    loop.request_stop()
    start.set()
