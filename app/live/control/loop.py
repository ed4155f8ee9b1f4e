"""The real-time control loop: the one thread that writes robot state (in the spirit of MuJoCo's passive viewer,
the physics loop lives in one place with named timing constants and resynchronises when far behind).

Each period of dt = 5 ms: apply queued commands → one closed-loop period (ctr_core.simulate.control_period:
WDLS law eq 6 → plant → guarded Euler step) → append a log row → publish a Snapshot.  A step that fails is
reported (``last_error``, ``failures``) and the robot keeps its last good state.
"""

from __future__ import annotations

import collections
import os
import queue
import threading
import time
from dataclasses import asdict

import numpy as np

from app.live.control.commands import Command, Robot
from app.live.control.log import SessionLog
from app.live.control.period import Period, state_of
from app.live.control.snapshot import Snapshot, SnapshotBuilder
from ctr_core import __version__
from ctr_core.plant import LANDING_RULE
from ctr_core.tubes import TUBE_UNITS

CATCH_UP_S = 0.5  # a loop further behind the wall clock than this resynchronises rather than catching up
COMMAND_TIMEOUT_S = 2.0  # a caller waiting for its command gives up after this
STOP_TIMEOUT_S = 5.0
SPIN_S = 3e-4  # the last 0.3 ms before a period's start are waited by spinning (wait_until)
PUBLISH_S = 0.01  # a new Snapshot at most every 10 ms (3 for each frame of the 30 Hz view), or at once
# when commands were applied or the robot snapped
STEP_HISTORY = 2000  # step times kept for the percentiles


def wait_until(deadline: float) -> None:
    """Return at perf_counter() = ``deadline``: sleep to SPIN_S before it, then spin the rest.

    Measured on this project's 2-core VM, with nothing else running: a thread woken by Event.wait at 1 kHz was
    late (period over 1.5 ms) in 9 % of the periods, by time.sleep in 2.4 %, by time.sleep to 300 µs before the
    deadline and a spin after it in 0.3 % (the wake-up itself comes up to a millisecond late).  The spin holds the
    interpreter lock for less than the switch interval (0.5 ms), so no other thread is kept waiting for longer."""
    left = deadline - time.perf_counter()
    if left > SPIN_S:
        time.sleep(left - SPIN_S)
    while time.perf_counter() < deadline:
        pass


class _Pending:
    """A queued command and its fate: taken by the control thread (applied) or withdrawn by its caller, once.

    ``done``: set once it is applied (a threading.Event by default); ``slot``: where the fate is kept, a lock and a
    one-element state (a process-shared slot when the caller is another process, app/live/control/process.py)."""

    __slots__ = ("command", "done", "slot")

    def __init__(self, command: Command, done=None, slot=None):
        self.command = command
        self.done = threading.Event() if done is None else done
        self.slot = _LocalSlot() if slot is None else slot

    def take(self) -> bool:
        return self.slot.move(QUEUED, TAKEN)

    def withdraw(self) -> bool:
        return self.slot.move(QUEUED, WITHDRAWN)


QUEUED, TAKEN, WITHDRAWN = 1, 2, 3


class _LocalSlot:
    __slots__ = ("_lock", "state")

    def __init__(self):
        self._lock = threading.Lock()
        self.state = QUEUED

    def move(self, old: int, new: int) -> bool:
        with self._lock:
            if self.state != old:
                return False
            self.state = new
            return True


class LoopTiming:
    """When each control period started (perf_counter [s]), the last ``WINDOW_S`` of them in a ring, for the
    period statistics of /api/health; written by the control thread only (one float a period), read by anyone."""

    WINDOW_S = 10.0
    LATE = 1.5  # a period (start to start) longer than this many dt is late

    def __init__(self, capacity: int = 20_000):  # 10 s at 1 kHz, twice over
        self._starts = np.full(capacity, np.nan)
        self._dts = np.full(capacity, np.nan)
        self._i = 0

    def record(self, start: float, dt: float) -> None:
        i = self._i % self._starts.size
        self._starts[i] = start
        self._dts[i] = dt
        self._i += 1

    def stats(self, now: float | None = None) -> dict:
        """Periods [ms] over the last WINDOW_S: p50, p99, max, the late ones (> LATE·dt) and their share of the
        window's periods, and the steps made against the steps real time asked for (``realtime``)."""
        now = time.perf_counter() if now is None else now
        i = self._i
        k = min(i, self._starts.size)
        idx = (np.arange(i - k, i) % self._starts.size) if k else np.empty(0, int)
        starts, dts = self._starts[idx], self._dts[idx]  # in time order (a value written meanwhile is newer)
        keep = np.isfinite(starts) & (starts >= now - self.WINDOW_S)
        starts, dts = starts[keep], dts[keep]
        if starts.size < 2:
            return {"window_s": self.WINDOW_S, "periods": 0}
        per = np.diff(starts)
        asked = float(np.sum(dts[:-1]))
        late = int(np.sum(per > self.LATE * dts[:-1]))
        return {
            "window_s": self.WINDOW_S,
            "periods": int(per.size),
            "dt_ms": float(dts[-1]) * 1e3,
            "period_ms": {
                "p50": float(np.percentile(per, 50)) * 1e3,
                "p99": float(np.percentile(per, 99)) * 1e3,
                "max": float(per.max()) * 1e3,
            },
            "late_threshold_ms": self.LATE * float(dts[-1]) * 1e3,
            "late_periods": late,
            # of the window's periods (WINDOW_S / dt): three late periods in the first second of a start are not
            # "more than 1 % of 10 s"
            "late_share": late / max(float(per.size), self.WINDOW_S / float(dts[-1])),
            "realtime": min(1.0, asked / float(starts[-1] - starts[0])) if starts[-1] > starts[0] else 1.0,
        }


class ControlLoop:
    """Owns the :class:`Robot`, its log and the control thread; consumes Commands, produces Snapshots."""

    def __init__(self, robot: Robot, sessions_dir, max_step: float):
        self.robot = robot
        self.sessions_dir = sessions_dir
        self.max_step = max_step
        self._commands: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.step_times = collections.deque(maxlen=STEP_HISTORY)
        self.timing = LoopTiming()
        self.step_stamps = collections.deque(maxlen=1000)
        self._last_second = collections.deque()  # step stamps of the last second: the loop rate
        self.rate_hz = 0.0
        self.missed_deadlines = 0
        self.withdrawn = 0  # commands whose callers gave up waiting: withdrawn, never applied
        self.resyncs = 0
        self.priority = "not started"
        self.last_error: str | None = None  # the failure going on now (None once a step succeeds again)
        self.errors = collections.deque(maxlen=20)  # (time_s, message) of every failure, kept after they clear
        self.failures = 0
        self.crashed: str | None = None  # why the control thread stopped, if it did on its own
        self._log_retry = 0.0
        self.clearance = None  # the session's ClearanceMonitor (its newest value goes into the log)
        self.log: SessionLog | None = None
        self.snapshot: Snapshot | None = None
        self._published = 0.0
        self.on_publish = None  # called with each new Snapshot (the control process sends it to the server)
        self._builder = SnapshotBuilder(max_step)
        self.period = Period(self)  # what one period computes (period.py)
        self._described = None
        self._open_log()
        self.publish()

    # ------------------------------------------------------------------ what commands may call (control thread)
    def report(self, message: str) -> None:
        self._fail(message, count=False)

    def _fail(self, message: str, count: bool = True) -> None:
        if count:
            self.failures += 1
        self.last_error = message
        self.errors.append((self.robot.time, message))

    def problems(self) -> list[str]:
        """What is wrong now (empty when all is well): the log, the control steps, the control thread."""
        out = []
        if self.crashed:
            out.append(self.crashed)
        elif self._thread is not None and not self._thread.is_alive():
            out.append("the control thread is not running")
        if self.log is not None and self.log.error:
            out.append(self.log.error + "; the robot holds until it can be written")
        if self.last_error:
            out.append(self.last_error)
        return out

    def loop_stats(self) -> dict:
        """Step-time percentiles [ms] over the last 2000 steps, missed deadlines, and the loop rate."""
        st = np.array(list(self.step_times)) * 1e3  # list(): one C-level copy under the GIL
        pct = dict(zip(("p50", "p90", "p99"), np.percentile(st, (50, 90, 99)).tolist())) if st.size else {}
        stamps = np.array(list(self.step_stamps))
        gap = float(np.max(np.diff(stamps))) * 1e3 if stamps.size > 1 else float("nan")
        return {
            "steps": self.robot.step,
            "missed_deadlines": self.missed_deadlines,
            "resyncs": self.resyncs,
            "priority": self.priority,
            "max_gap_ms": gap,
            "step_time_ms": {**pct, "max": float(st.max()) if st.size else float("nan")},
            "loop_rate_hz": self.rate_hz,
        }

    def timing_stats(self) -> dict:
        return {**self.timing.stats(), "withdrawn_commands": self.withdrawn}

    def describe_robot(self) -> None:
        self._builder.describe(self.robot)
        self._described = self.robot

    def replace_robot(self, robot: Robot, new_log: bool = False) -> None:
        """A new robot (Reset, preset change) in the same session log, or a new log if ``new_log`` or a different
        tube count (its columns differ)."""
        old_n = self.robot.tubes.n
        self.robot = robot
        self.period.new_robot()
        if new_log or robot.tubes.n != old_n:
            self._open_log()

    # ------------------------------------------------------------------ thread
    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="ctr-control", daemon=True)
        self._thread.start()

    def run_here(self) -> None:
        """Run the periods in the calling thread until :meth:`request_stop` (the control process's main thread)."""
        self._thread = threading.current_thread()
        self._run()

    def request_stop(self) -> None:
        self._stop.set()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(STOP_TIMEOUT_S)
        self._thread = None
        self._drain()  # leftover commands would otherwise wait forever
        if self.log is not None:
            self.log.close()

    def submit(self, command: Command, wait: bool) -> None:
        """Queue a validated command (or, with no control thread, apply it at once in the caller's thread).

        ``wait``: return once the control thread has applied it; if it has not within COMMAND_TIMEOUT_S it is
        withdrawn (never applied later) and TimeoutError says so.  A command not waited for is always applied."""
        if not self.running:
            self._apply(command)
            self._builder.retarget(self.robot)
            self.publish()
            return
        pending = _Pending(command)
        self._commands.put(pending)
        if wait and not pending.done.wait(COMMAND_TIMEOUT_S):
            if pending.withdraw():
                self.withdrawn += 1
                raise TimeoutError(
                    f"the control loop did not apply the command within {COMMAND_TIMEOUT_S:g} s; it was withdrawn "
                    "and will not be applied"
                )
            pending.done.wait()  # taken by the loop just now: applied within the period

    def _raise_priority(self) -> str:
        """Ask the OS to schedule the control thread first (real-time FIFO, else a lower nice value).

        On a 2-core machine a software-rendering browser can take both cores; without this the loop misses
        deadlines.  Needs CAP_SYS_NICE (e.g. root); without it the loop simply runs at normal priority.
        """
        tid = threading.get_native_id()
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(10))
            return "SCHED_FIFO 10"
        except (AttributeError, PermissionError, OSError):
            pass
        try:
            os.setpriority(os.PRIO_PROCESS, tid, -10)
            return "nice -10"
        except (AttributeError, PermissionError, OSError):
            return "normal"

    def _run(self) -> None:
        try:
            self._periods()
        except BaseException as exc:  # a bug: say so everywhere (health, state, GUI) instead of dying silently
            self.crashed = f"the control thread stopped: {exc!r}"
            self.publish()
            raise

    def _periods(self) -> None:
        self.priority = self._raise_priority()
        next_t = time.perf_counter()
        while not self._stop.is_set():
            start = time.perf_counter()
            self.timing.record(start, self.robot.gains.dt)
            self.tick(time.time())
            next_t += self.robot.gains.dt  # a command may have changed dt (PUT /api/gains): from this period on
            now = time.perf_counter()
            if now > next_t:  # late: the next step runs at once, so simulated time catches up with the wall
                self.missed_deadlines += 1
                if now - next_t > CATCH_UP_S:  # far behind (the machine stalled): resynchronise instead
                    self.resyncs += 1
                    next_t = now
            wait_until(next_t)

    def _apply(self, command: Command) -> None:
        """Apply one command and record it in the events log."""
        try:
            command.apply(self)
        except Exception as exc:  # validated before enqueueing, so this is a bug: report, never die
            self._fail(f"command {type(command).__name__} failed: {exc!r}")
            self.log.event("failed", self.robot.time, error=repr(exc), **command.as_dict())
        else:
            if command.logged:
                self.log.event(command.event_kind, self.robot.time, **command.as_dict())

    def _drain(self) -> None:
        """Apply queued commands, publish a snapshot that shows them, then release their waiting callers."""
        done = []
        while True:
            try:
                pending = self._commands.get_nowait()
            except queue.Empty:
                break
            if not pending.take():  # withdrawn by its caller at its deadline: never applied
                continue
            self._apply(pending.command)
            done.append(pending.done)
        if done:
            self._builder.retarget(self.robot)
            self.publish()
            for ev in done:
                ev.set()

    # ------------------------------------------------------------------ one period
    def tick(self, wall: float | None = None) -> None:
        """One control period; ``wall``: when it started (time.time(), the log's wall_time; now by default)."""
        t0 = time.perf_counter()
        wall = time.time() if wall is None else wall
        self._drain()
        R = self.robot
        if self.log.error and t0 >= self._log_retry:  # the disk refused the last rows: try again twice a second
            self._log_retry = t0 + 0.5
            self.log.flush()
        if R.paused or self.log.error:  # a log that cannot be written holds the robot: no step goes unrecorded
            self._update_rate(time.perf_counter(), stepped=False)
            self.publish()
            return
        failures = self.failures
        try:
            values = self.period.step(R)
        except Exception as exc:  # keep the last good state and go on
            if self.last_error is None:  # the first of a run of failures: its full state, to replay it offline
                self.log.event("step_failed", R.time, error=f"{type(exc).__name__}: {exc}", **state_of(R))
            self._fail(f"t = {R.time:.3f} s: {exc}")
            self._update_rate(time.perf_counter(), stepped=False)
            self.publish()
            return
        if self.failures == failures:
            self.last_error = None  # the step went through: the failure is over (it stays in self.errors)
        dt_step = time.perf_counter() - t0
        values["step_time"] = dt_step
        values["wall_time"] = wall
        self.log.append(values)
        self.step_times.append(dt_step)
        now = time.perf_counter()
        self.step_stamps.append(now)
        self._update_rate(now, stepped=True)
        if not self.running or now - self._published >= PUBLISH_S or values["snap"]:
            self.publish()

    def _update_rate(self, now: float, stepped: bool) -> None:
        """Control steps per second over the last second (decays to 0 while paused or failing)."""
        recent = self._last_second
        if stepped:
            recent.append(now)
        while recent and now - recent[0] > 1.0:
            recent.popleft()
        self.rate_hz = (
            (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 1 and recent[-1] > recent[0] else 0.0
        )

    # ------------------------------------------------------------------ log and snapshot
    def _open_log(self) -> None:
        if self.log is not None:
            self.log.close()
        R = self.robot
        meta = {
            "session": "one folder per session: steps in part-*.parquet, events in events.jsonl (app/live/control/log.py)",
            "version": __version__,
            "preset": R.preset,
            "tubes": [dict(asdict(t)) for t in R.tubes.tubes],
            "tube_units": TUBE_UNITS,
            "gains": asdict(R.gains),
            "r_min_m": list(R.limits.r_min),
            "r_max_m": list(R.limits.r_max),
            "dt_s": R.gains.dt,
            "rk4_max_step_m": self.max_step,
            "landing_rule": LANDING_RULE,
        }
        self.log = SessionLog(self.sessions_dir, meta, R.tubes.n)
        self.log.event(
            "start", R.time, preset=R.preset, tubes=meta["tubes"], tube_units=TUBE_UNITS, gains=meta["gains"]
        )

    def publish(self) -> None:
        self._published = time.perf_counter()
        R = self.robot
        if self._described is not R:  # a new robot (start, reset, preset): describe it before its first step
            self.describe_robot()
        st = self.step_times
        stats = {
            "rate_hz": self.rate_hz,
            "step_time_ms": st[-1] * 1e3 if st else float("nan"),
            "last_error": self.last_error,
            "failures": self.failures,
            "problems": self.problems(),
        }
        self.snapshot = self._builder.build(R, stats, self.log)
        if self.on_publish is not None:
            self.on_publish(self.snapshot)
