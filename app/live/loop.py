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

from ctr_core import __version__, logschema
from ctr_core.controller.guard import CLAMPED, HELD, NONFINITE_RATE
from ctr_core.joints import beta_from_r
from ctr_core.kinematics import WANT_COMPLIANCE, kernel
from ctr_core.kinematics.loaded import LOAD_MAX_ITER, LOAD_TOL, loaded_equilibrium
from ctr_core.plant import LANDING_RULE
from ctr_core.simulate import COMPLIANCE_MODES, control_period
from ctr_core.tubes import LEN

from .commands import Command, Robot
from .log import SessionLog
from .snapshot import DISPLAY_EVERY, EMPTY, Snapshot, SnapshotBuilder

CATCH_UP_S = 0.5  # a loop further behind the wall clock than this resynchronises rather than catching up
COMMAND_TIMEOUT_S = 2.0  # a caller waiting for its command gives up after this
STOP_TIMEOUT_S = 5.0
STEP_HISTORY = 2000  # step times kept for the percentiles
LOAD_ITERATIONS = 30  # Newton iterations a period may spend following the loaded equilibrium from the last one
LOAD_FIRST_ITERATIONS = 300  # … finding it afresh (the load ramped up from zero): one late period, now and then
LOAD_RETRY_STEPS = 200  # a lost loaded equilibrium (the robot would snap under the load) is sought again every 1 s
_ZERO3 = np.zeros(3)
_NO_GUESS = np.empty(0)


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
        self.step_stamps = collections.deque(maxlen=1000)
        self._last_second = collections.deque()  # step stamps of the last second: the loop rate
        self.rate_hz = 0.0
        self.missed_deadlines = 0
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
        self._builder = SnapshotBuilder(max_step)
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

    def describe_robot(self) -> None:
        self._builder.describe(self.robot)
        self._described = self.robot

    def replace_robot(self, robot: Robot, new_log: bool = False) -> None:
        """A new robot (Reset, preset change) in the same session log, or a new log if ``new_log`` or a different
        tube count (its columns differ)."""
        old_n = self.robot.tubes.n
        self.robot = robot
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

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(STOP_TIMEOUT_S)
        self._thread = None
        self._drain()  # leftover commands would otherwise wait forever
        if self.log is not None:
            self.log.close()

    def submit(self, command: Command, wait: bool) -> None:
        """Queue a validated command (or, with no control thread, apply it at once in the caller's thread)."""
        if not self.running:
            self._apply(command)
            self._builder.retarget(self.robot)
            self.publish()
            return
        done = threading.Event()
        self._commands.put((command, done))
        if wait and not done.wait(COMMAND_TIMEOUT_S):
            raise TimeoutError(f"the control loop did not apply the command within {COMMAND_TIMEOUT_S:g} s")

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
        dt = self.robot.gains.dt
        next_t = time.perf_counter()
        while not self._stop.is_set():
            self.tick()
            next_t += dt
            now = time.perf_counter()
            if now > next_t:  # late: the next step runs at once, so simulated time catches up with the wall
                self.missed_deadlines += 1
                if now - next_t > CATCH_UP_S:  # far behind (the machine stalled): resynchronise instead
                    self.resyncs += 1
                    next_t = now
            self._stop.wait(max(0.0, next_t - time.perf_counter()))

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
                command, ev = self._commands.get_nowait()
            except queue.Empty:
                break
            self._apply(command)
            done.append(ev)
        if done:
            self._builder.retarget(self.robot)
            self.publish()
            for ev in done:
                ev.set()

    # ------------------------------------------------------------------ one period
    def tick(self) -> None:
        t0 = time.perf_counter()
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
            values = self._control_step(R)
        except Exception as exc:  # keep the last good state and go on
            if self.last_error is None:  # the first of a run of failures: its full state, to replay it offline
                self.log.event("step_failed", R.time, error=f"{type(exc).__name__}: {exc}", **self._state_of(R))
            self._fail(f"t = {R.time:.3f} s: {exc}")
            self._update_rate(time.perf_counter(), stepped=False)
            self.publish()
            return
        if self.failures == failures:
            self.last_error = None  # the step went through: the failure is over (it stays in self.errors)
        dt_step = time.perf_counter() - t0
        values["step_time"] = dt_step
        self.log.append(logschema.flatten(values, R.tubes.n))
        self.step_times.append(dt_step)
        now = time.perf_counter()
        self.step_stamps.append(now)
        self._update_rate(now, stepped=True)
        self.publish()

    def _load_step(self, R: Robot, t: float) -> dict | None:
        """The physical robot under its tip load (None: no load): the exact equilibrium at the plant's joints
        (ctr_core/kinematics/loaded.py), from last period's as the guess.  A load that has no equilibrium near
        the robot (it would snap under it) is an event, and is sought again every LOAD_RETRY_STEPS."""
        if not np.any(R.load):
            R.load_x = None
            return None
        lost = R.load_lost_at >= 0
        if lost and (R.step - R.load_lost_at) % LOAD_RETRY_STEPS:
            return {"ok": False}
        n = R.tubes.n
        q = R.plant.q

        def equilibrium(guess, budget):
            return loaded_equilibrium(
                R.tubes.params, q[:n].copy(), q[n:].copy(), R.load, _ZERO3, self.max_step, guess, LOAD_TOL,
                LOAD_MAX_ITER, budget,
            )  # fmt: skip

        out = equilibrium(R.load_x, LOAD_ITERATIONS) if R.load_x is not None else None
        if out is None or not out[0]:  # no last equilibrium to follow, or it was lost: ramp the load up afresh
            out = equilibrium(_NO_GUESS, LOAD_FIRST_ITERATIONS)
        conv, it, x, _a0, tip0, _Rt, p_tip, node_s, node_p, node_R = out
        if not conv:
            R.load_x = None
            if not lost:
                R.load_lost_at = R.step
                self.log.event("load_lost", t, force_n=R.load.tolist(), q_physical=q.tolist())
            return {"ok": False}
        if lost:
            self.log.event("load_regained", t, force_n=R.load.tolist())
        R.load_lost_at = -1
        R.load_x = x
        return {"ok": True, "tip": p_tip, "unloaded_tip": tip0, "psi": x[:n].copy(), "nodes": (node_p, node_s),
                "frames": node_R, "iterations": int(it)}  # fmt: skip

    @staticmethod
    def _state_of(R: Robot) -> dict:
        """Everything a control period reads, at full precision (the log stores float32): q of model and plant,
        the target in force, gains, modes, the plant's branch state."""
        return {
            "q_model": R.q.tolist(),
            "q_physical": R.plant.q.tolist(),
            "target_m": R.target_now().tolist(),
            "gains": asdict(R.gains),
            "stability_aware": R.stability_aware,
            "compliance": R.compliance,
            "auto_resync": R.auto_resync,
            "snapping": R.plant.snapping,
            "coincident": R.plant.coincident,
            "preset": R.preset,
        }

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

    def _control_step(self, R: Robot) -> dict:
        """One control period: target → WDLS (eq 6) → plant → guarded Euler step.  Commits only if all succeed;
        returns the log row's values (ctr_core/logschema.py)."""
        n = R.tubes.n
        P = R.tubes.params
        g = R.gains
        t = R.time
        if R.trajectory is not None:
            tt = t - R.trajectory_t0
            target = np.asarray(R.trajectory(tt), dtype=np.float64)
            if tt >= R.trajectory.duration:  # playback ends; hold its last point as the operator target
                R.target, R.trajectory, R.trajectory_name = target, None, None
        else:
            target = R.target
        trajectory_name = R.trajectory_name or ""
        sign = COMPLIANCE_MODES[R.compliance]
        qn, info, ev, flags = control_period(
            P,
            R.plant,
            R.q,
            target,
            g.to_array(),
            R.limits.to_array(),
            R.stability_aware,
            sign,
            abs(g.aC),
            t,
            self.max_step,
            R.monitor,
            R.auto_resync,
            R.cache,
        )
        if R.held:  # after Reset: stay exactly at home until the operator gives the next command
            qn = R.q.copy()
            flags |= HELD
        if flags & NONFINITE_RATE:
            self._fail(f"t = {t:.3f} s: the control law gave a non-finite rate; the robot held still")
        R.guard = int(flags)
        display = R.step % DISPLAY_EVERY == 0 or ev is not None
        phys = self._builder.physical(R, display)
        load = self._load_step(R, t)
        self._builder.loaded(R, load, phys, display)
        tip_phys = load["tip"] if load is not None and load["ok"] else R.plant.tip
        sigma_model = info.sigma_c
        if not np.isfinite(sigma_model):  # compliance off: the controller did not need it
            sigma_model = (
                phys.sigma_c
                if R.plant.coincident
                else kernel(P, R.q, self.max_step, 0.0, WANT_COMPLIANCE, EMPTY, 1e-6).sigma_c
            )
        beta = beta_from_r(P[:, LEN].copy(), R.q[n:])
        err_m = float(np.linalg.norm(info.tip - target))
        err_p = float(np.linalg.norm(tip_phys - target))
        values = dict(
            time=t,
            target=target,
            q_model=R.q,
            q_physical=R.plant.q,
            alpha=info.alpha,
            beta=beta,
            tip_model=info.tip,
            tip_physical=tip_phys,
            tip_force=R.load,
            error_model=err_m,
            error_physical=err_p,
            stability=info.S,
            stability_physical=R.plant.stability,
            sigma_c=sigma_model,
            sigma_c_physical=phys.sigma_c,
            phi_rotation=info.phi_rotation,
            phi_translation=info.phi_translation,
            norm_qdot_r=info.norm_qdot_r,
            norm_qdot_s=info.norm_qdot_s,
            w_s=info.w_s,
            w_s_capped=info.w_s_capped,
            stability_aware=R.stability_aware,
            alpha_c=sign * abs(g.aC) if sign != 0.0 else 0.0,
            threshold=g.threshold,
            trajectory=trajectory_name,
            preset=R.preset,
            clamped=bool(flags & CLAMPED),
            snap=ev is not None,
            snapping=R.plant.snapping,
            guard=int(flags),
            reachable=R.monitor.reachable,
            out_of_reach=R.monitor.out_of_reach,
            clearance=self.clearance.value_m if self.clearance is not None else float("nan"),
            step_time=0.0,
        )
        self._builder.last = dict(
            tip_model=info.tip.copy(),
            error_model=err_m,
            error_physical=err_p,
            stability=float(info.S),
            sigma_c=float(phys.sigma_c),
            phi_rotation=float(info.phi_rotation),
            phi_translation=float(info.phi_translation),
            alpha=info.alpha.copy(),
            beta=beta,
            q_model=R.q.copy(),
        )
        if ev is not None:
            self.log.event("snap", t, **ev.to_dict())
            if R.auto_resync and not R.plant.snapping:
                self.log.event("resync", t, command="auto re-sync after the snap")
        R.q = qn
        R.time = t + g.dt
        R.step += 1
        return values

    # ------------------------------------------------------------------ log and snapshot
    def _open_log(self) -> None:
        if self.log is not None:
            self.log.close()
        R = self.robot
        meta = {
            "session": "one folder per session: steps in part-*.parquet, events in events.jsonl (app/live/log.py)",
            "version": __version__,
            "preset": R.preset,
            "tubes": [dict(asdict(t)) for t in R.tubes.tubes],
            "gains": asdict(R.gains),
            "r_min_m": list(R.limits.r_min),
            "r_max_m": list(R.limits.r_max),
            "dt_s": R.gains.dt,
            "rk4_max_step_m": self.max_step,
            "landing_rule": LANDING_RULE,
        }
        self.log = SessionLog(self.sessions_dir, meta, R.tubes.n)
        self.log.event("start", R.time, preset=R.preset, tubes=meta["tubes"], gains=meta["gains"])

    def publish(self) -> None:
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
