"""The control loop in a process of its own: its period cannot depend on what the viewer, the API or the log do.

    server process                                        control process (main thread: the loop, SCHED_FIFO)
    Session ─ LoopProcess.submit ─ "cmd" (slot, command) ─► receiver thread ─► ControlLoop's command queue
    refusals, scene events, clearance ─ "event", "clear" ─►   SessionLog.event, the log's clearance column
    LoopProcess.snapshot ◄─ "snap" (Snapshot, acks, stats) ─ sender thread ◄─ ControlLoop.publish
    exports, events: the session folder on disk ◄─ "flush" ─► the log's writer (what is buffered, written now)

Why not the design card's thread: measured on this project's 2-core VM (``bench/realtime.py tabs --thread``, a
random operator at 200 Hz, two Chromium tabs), the same loop as a thread of the server had 1.37 % of its 5 ms
periods late (over 7.5 ms; p99 8.1 ms, max 31 ms), as a process 0.08 % (p99 5.0 ms, max 21 ms): the viewer's,
the API's and the log's threads hold the one interpreter lock the control thread needs, and a higher OS priority
cannot give a thread the lock.  A process has its own.

The loop is still the only writer of robot state; the server validates each command before it is sent (the
Session's setters) and reads the robot from the Snapshots the loop publishes.  A command has a slot in shared
memory: the loop takes it (applies it) or its caller withdraws it at its deadline, whichever comes first, under
one process-shared lock, so a command answered "not applied" is never applied later.
"""

from __future__ import annotations

import itertools
import json
import threading
import time
from pathlib import Path
from types import SimpleNamespace

from app.live.control import loop as _loop
from app.live.control import prestart
from app.live.control.child import SharedSlot
from app.live.control.commands import TARGET_LIMIT
from app.live.control.log import LogReading, arrow_schema, read_events, session_parts
from app.live.control.loop import QUEUED, WITHDRAWN
from ctr_core import presets

START_TIMEOUT_S = 300.0  # the control process loads its kernels (compiled by the server's startup) and starts
STOP_TIMEOUT_S = 15.0
SLOTS = prestart.SLOTS  # command slots, used round robin


# ---------------------------------------------------------------------------------------------- server side
class LoopProcess:
    """The server's handle on the control process: what Session needs of a ControlLoop (snapshot, submit, log,
    statistics, problems), with the loop running in the child.  ``robot`` is a read-only view for validation."""

    def __init__(self, robot_args: dict, sessions_dir, max_step: float, kernels: tuple = ()):
        # the one started by `serve` before its imports (app/live/control/prestart.py), else one started now
        child = prestart.take() or prestart.Prestarted(families=())
        cmd_r, self._cmd, self._out, out_w, self._slots, self._proc = (
            child.cmd_r, child.cmd, child.out, child.out_w, child.slots, child.proc,
        )  # fmt: skip
        self._cmd.send(("init", robot_args, str(sessions_dir), max_step, tuple(kernels)))
        cmd_r.close()
        out_w.close()
        self._send_lock = threading.Lock()
        self._next_slot = 0
        self._waiting: dict[int, threading.Event] = {}
        self._flushes: dict[int, list] = {}  # request → [threading.Event, (part, size) once the child answers]
        self._flush_ids = itertools.count()
        self._lock = threading.Lock()
        self.snapshot = None
        self.stats: dict = {}
        self.crashed: str | None = None
        self._started = threading.Event()
        self._stopped = threading.Event()
        self.robot = RobotView(self)
        self.log = LogView(self)
        self.clearance = None
        self._receiver = threading.Thread(target=self._receive, name="ctr-control-receiver", daemon=True)
        self._receiver.start()
        if not self._started.wait(START_TIMEOUT_S) or self.snapshot is None:
            self.stop()
            raise RuntimeError(self.crashed or "the control process did not start")
        self._clear_thread = None

    # ------------------------------------------------------------------ what Session reads
    @property
    def running(self) -> bool:
        return self.stats.get("running", False) and self._proc.is_alive() and self.crashed is None

    @property
    def last_error(self):
        return self.snapshot.last_error

    @property
    def failures(self) -> int:
        return self.snapshot.failures

    @property
    def errors(self):
        return [tuple(e) for e in self.stats.get("errors", [])]

    def problems(self) -> list[str]:
        if self.crashed:
            return [self.crashed]
        return list(self.snapshot.problems)

    def loop_stats(self) -> dict:
        return dict(self.stats.get("loop_stats", {}))

    def timing_stats(self) -> dict:
        return dict(self.stats.get("timing", {"window_s": 10.0, "periods": 0}))

    # ------------------------------------------------------------------ what Session does
    def start(self) -> None:
        self._send(("start",))
        self._clear_thread = threading.Thread(target=self._send_clearance, name="ctr-clearance-send", daemon=True)
        self._clear_thread.start()
        t0 = time.monotonic()
        while not self.stats.get("running") and time.monotonic() - t0 < 10 and self.crashed is None:
            time.sleep(0.01)

    def submit(self, command, wait: bool) -> None:
        if self.crashed:
            raise TimeoutError(f"{self.crashed}; the command was not applied")
        with self._lock:
            for _ in range(SLOTS):
                i = self._next_slot
                self._next_slot = (i + 1) % SLOTS
                if self._slots[i] != QUEUED and i not in self._waiting:
                    break
            else:
                raise TimeoutError("every command slot is queued: the control loop is not taking commands")
            self._slots[i] = QUEUED
            done = threading.Event()
            if wait:
                self._waiting[i] = done
        if getattr(command, "trajectory", None) is not None:
            self.robot._trajectory = command.trajectory
        self._send(("cmd", i, command))
        if not wait:
            return
        try:
            timeout = _loop.COMMAND_TIMEOUT_S  # the same deadline as ControlLoop.submit's, read at each call
            if done.wait(timeout):
                return
            if SharedSlot(self._slots, i).move(QUEUED, WITHDRAWN):
                raise TimeoutError(
                    f"the control loop did not apply the command within {timeout:g} s; it was withdrawn "
                    "and will not be applied"
                )
            done.wait(timeout)  # taken by the loop just now: applied within the period
        finally:
            with self._lock:
                self._waiting.pop(i, None)

    def event(self, kind: str, time_s: float, fields: dict) -> None:
        self._send(("event", kind, time_s, fields))

    def flush(self, timeout: float = 10.0) -> tuple[int, int | None]:
        """Have the log write what it buffers; returns (the part being written, its size in whole lines).  Once
        the control process has stopped its log is closed and whole on disk: (the last part, None)."""
        if self._stopped.is_set() or not self._proc.is_alive():
            parts = session_parts(self.log.path)
            return (parts[-1] if parts else 0), None
        req = next(self._flush_ids)
        with self._lock:
            ev, _ = self._flushes[req] = [threading.Event(), None]
        self._send(("flush", req))
        ev.wait(timeout)
        with self._lock:
            got = self._flushes.pop(req)[1]
        if got is None:
            raise TimeoutError("the control process did not flush its log")
        return got

    def stop(self) -> None:
        if self._proc.is_alive():
            try:
                self._send(("stop",))
            except OSError:
                pass
            self._stopped.wait(STOP_TIMEOUT_S)
            self._proc.join(STOP_TIMEOUT_S)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(5.0)
        try:
            self._cmd.close()
        except OSError:
            pass

    def _send(self, msg) -> None:
        with self._send_lock:
            self._cmd.send(msg)

    def _send_clearance(self) -> None:
        last = None
        while self._proc.is_alive() and not self._stopped.is_set():
            c = self.clearance
            v = c.value_m if c is not None else None
            if v != last and v is not None:
                last = v
                try:
                    self._send(("clear", float(v)))
                except OSError:
                    return
            time.sleep(0.05)

    # ------------------------------------------------------------------ receiving
    def _receive(self) -> None:
        try:
            while True:
                msg = self._out.recv()
                kind = msg[0]
                if kind == "snap":
                    _, snap, acks, stats = msg
                    self.snapshot = snap
                    if stats is not None:
                        self.stats = stats
                        self._started.set()
                    with self._lock:
                        for i in acks:
                            ev = self._waiting.get(i)
                            if ev is not None:
                                ev.set()
                elif kind == "flushed":
                    _, req, part, size = msg
                    with self._lock:
                        waiting = self._flushes.get(req)
                        if waiting is not None:
                            waiting[1] = (part, size)
                            waiting[0].set()
                elif kind == "stopped":
                    self.stats = {**self.stats, "running": False}
                    self._stopped.set()
                elif kind == "failed":
                    self.crashed = msg[1]
        except (EOFError, OSError):
            pass
        if not self._stopped.is_set() and self.crashed is None:
            self.crashed = f"the control process stopped (exit code {self._proc.exitcode})"
        self._stopped.set()
        self._started.set()
        with self._lock:
            for ev in [*self._waiting.values(), *(w[0] for w in self._flushes.values())]:
                ev.set()


class RobotView:
    """What the server's validation reads of the robot (the Commands' ``make``): from the latest Snapshot."""

    def __init__(self, lp: LoopProcess):
        self._lp = lp
        self._trajectory = None  # the last trajectory sent (the viewer draws its path while it plays)

    @property
    def _snap(self):
        return self._lp.snapshot

    @property
    def gains(self):
        return self._snap.gains

    @property
    def time(self) -> float:
        return self._snap.time_s

    @property
    def preset(self) -> str:
        return self._snap.preset

    @property
    def plant(self):
        return SimpleNamespace(snapping=self._snap.snapping)

    @property
    def tubes(self):
        return presets.get(self._snap.preset)

    @property
    def limits(self):
        return presets.limits(self._snap.preset)

    def target_box(self) -> float:
        return TARGET_LIMIT

    @property
    def trajectory(self):
        """The trajectory being played (the last one sent, while the loop says one plays)."""
        return self._trajectory if self._snap.trajectory else None


class LogView(LogReading):
    """The server's view of the session log the control process writes (same folder, read from disk)."""

    def __init__(self, lp: LoopProcess):
        self._lp = lp

    @property
    def path(self) -> Path:
        return Path(self._lp.snapshot.log_path)

    @property
    def n(self) -> int:
        return self._lp.snapshot.n

    @property
    def schema(self):
        return arrow_schema(self.n)

    @property
    def metadata(self) -> dict:
        meta = json.loads((self.path / "meta.json").read_text())
        return meta

    @property
    def rows(self) -> int:
        return self._lp.snapshot.log_rows

    @property
    def error(self):
        return self._lp.stats.get("log_error")

    @property
    def events_recorded(self) -> int:
        return self._lp.stats.get("events_recorded", 0)

    def event(self, kind: str, time_s: float, /, **fields) -> dict:
        self._lp.event(kind, time_s, fields)
        return {}

    def events(self) -> list[dict]:
        self._lp.flush()
        return read_events(self.path)

    def recent_events(self, k: int = 20) -> list[dict]:
        return read_events(self.path)[-k:]

    def flush(self) -> None:
        self._lp.flush()

    def _sync(self) -> tuple[int, int]:
        return self._lp.flush()
