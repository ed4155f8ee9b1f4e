"""Session: one teleoperated robot, its real-time control thread, commands in and snapshots out.

    GUI / API callbacks ──validate, then enqueue a command──►  control thread (the only writer of robot state)
                                                              each dt: commands → controller → plant → log
    scene, plots, API  ◄──────── read the latest immutable Snapshot ──┘

Every public setter validates its input in the caller's thread and raises ValueError with a message (nothing is
changed then); valid commands are applied by the control thread at the start of its next step, and the setter
waits for that (``wait=True``) so a caller that reads the state afterwards sees its change.  A control step that
fails is reported in the snapshot (``last_error``) and the robot keeps its last good state.
"""

from __future__ import annotations

import collections
import math
import os
import queue
import threading
import time
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from ctr_core import __version__, presets, solve, warm_up
from ctr_core.controller import GAIN_RANGES, Gains
from ctr_core.guard import HELD, NONFINITE_RATE
from ctr_core.joints import beta_from_r
from ctr_core.kinematics import DEFAULT_STEP, WANT_BACKBONE, WANT_COMPLIANCE, kernel
from ctr_core.plant import LAND_BUDGET, LANDING_RULE, Plant
from ctr_core.reach import Monitor
from ctr_core.simulate import COMPLIANCE_MODES, ModelCache, control_period, home, reach_limit
from ctr_core.trajectories import Regulation, Torus
from ctr_core.tubes import LEN

from .session_log import SessionLog

CATCH_UP_S = 0.5  # a loop further behind the wall clock than this resynchronises rather than catching up
DISPLAY_EVERY = 5  # backbones for drawing every 5th step: 40 Hz at dt = 5 ms
EMPTY = np.empty(0, np.int64)
GAIN_NAMES = ("a0", "aD", "bT", "bR", "aJ", "aS", "aC", "kC")  # the Table 1 gains the GUI and API expose
TARGET_BOX = 2.0  # targets are accepted within ± this many times the longest backbone (Σ r_max) on each axis


@dataclass(frozen=True)
class Snapshot:
    """What the robot is doing now (SI units; read-only, replaced every step)."""

    time_s: float
    step: int
    preset: str
    n: int
    q_model: np.ndarray
    q_physical: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    target: np.ndarray
    tip_model: np.ndarray
    tip_physical: np.ndarray
    error_model: float
    error_physical: float
    stability: float
    stability_physical: float
    sigma_c: float  # physical robot [m/N]
    phi_rotation: float
    phi_translation: float
    stability_aware: bool
    compliance: str
    threshold: float
    gains: Gains
    paused: bool
    trajectory: str | None
    coincident: bool
    snaps: tuple
    backbone_physical: np.ndarray  # (k, 3) plate → tip
    backbone_physical_s: np.ndarray  # (k,) arc length [m]
    backbone_model: np.ndarray | None  # None while the model and the robot coincide
    backbone_model_s: np.ndarray | None
    tube_ends: np.ndarray  # (N,) arc length of each tube's distal end, d_i = β_i + L_i [m]
    outer_diameters: np.ndarray
    loop_rate_hz: float
    step_time_ms: float
    last_error: str | None
    failures: int
    log_path: str
    log_rows: int
    reachable: bool = True
    out_of_reach: float = 0.0  # [m] the model's remaining error when the target is out of reach, else 0
    snapping: bool = False  # a snap in transit (the plant's landing search is running)
    guard: int = 0  # the step guard's flags of the last step (ctr_core.guard)
    auto_resync: bool = False
    held: bool = False  # after Reset: held at home until the next target, trajectory or Home


@dataclass
class _Robot:
    """The mutable state the control thread owns."""

    preset: str
    tubes: object
    limits: object
    q: np.ndarray
    plant: Plant
    target: np.ndarray
    gains: Gains
    stability_aware: bool = True
    compliance: str = "off"
    trajectory: object = None
    trajectory_name: str | None = None
    trajectory_t0: float = 0.0
    paused: bool = False
    time: float = 0.0
    step: int = 0
    monitor: Monitor | None = None
    auto_resync: bool = False
    held: bool = False
    guard: int = 0
    cache: ModelCache = field(default_factory=ModelCache)


def _finite_vector(v, n, what):
    """A float64 copy of v (n,) (the caller's array is neither kept nor aliased), or ValueError."""
    try:
        a = np.array(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be {n} numbers, got {v!r}") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be {n} finite numbers, got {np.asarray(v).tolist()!r}")
    return a


class Session:
    """One robot under real-time WDLS control (dt = 5 ms by default) with a snapping physical plant."""

    def __init__(self, preset: str = "table3", sessions_dir="sessions", *, stability_aware: bool = True,
                 gains: Gains | None = None, max_step: float = DEFAULT_STEP):
        self.sessions_dir = sessions_dir
        self.max_step = max_step
        self._commands: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._snapshot: Snapshot | None = None
        self._step_times = collections.deque(maxlen=2000)
        self._step_stamps = collections.deque(maxlen=1000)
        self._last_second = collections.deque()  # step stamps of the last second: the loop rate
        self._rate_hz = 0.0
        self.missed_deadlines = 0
        self.resyncs = 0
        self.priority = "not started"
        self.last_error: str | None = None
        self.failures = 0
        self.log: SessionLog | None = None
        self._last_robot = None
        self._robot = self._new_robot(presets.get(preset).name, gains or Gains(), stability_aware, "off")
        self._open_log()
        self._publish()

    # ------------------------------------------------------------------ construction (control thread or init)
    def _new_robot(self, preset, gains, aware, compliance) -> _Robot:
        tubes = presets.get(preset)
        limits = presets.limits(preset)
        q = home(tubes.n)
        plant = Plant(tubes, q, max_step=self.max_step, budget=LAND_BUDGET)
        return _Robot(preset, tubes, limits, q, plant, plant.tip.copy(), gains, aware, compliance,
                      monitor=Monitor(reach_limit(limits)))

    def _open_log(self) -> None:
        if self.log is not None:
            self.log.close()
        R = self._robot
        meta = {"version": __version__, "preset": R.preset,
                "tubes": [{k: v for k, v in asdict(t).items()} for t in R.tubes.tubes],
                "gains": asdict(R.gains), "r_min_m": list(R.limits.r_min), "r_max_m": list(R.limits.r_max),
                "dt_s": R.gains.dt, "rk4_max_step_m": self.max_step, "landing_rule": LANDING_RULE,
                "units": "SI (m, rad, N); compliance column: 1 maximise, -1 minimise, 0 off"}
        self.log = SessionLog(self.sessions_dir, meta, R.tubes.n)

    # ------------------------------------------------------------------ public: reading
    def snapshot(self) -> Snapshot:
        return self._snapshot

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def current_trajectory(self):
        """The trajectory being played back (an immutable ctr_core.trajectories object), or None."""
        return self._robot.trajectory

    def loop_stats(self) -> dict:
        """Step-time percentiles [ms] over the last 2000 steps, missed deadlines, and the loop rate."""
        st = np.array(list(self._step_times)) * 1e3  # list(): one C-level copy under the GIL
        pct = {f"p{p}": float(np.percentile(st, p)) for p in (50, 90, 99)} if st.size else {}
        stamps = np.array(list(self._step_stamps))
        gap = float(np.max(np.diff(stamps))) * 1e3 if stamps.size > 1 else float("nan")
        return {"steps": self._robot.step, "missed_deadlines": self.missed_deadlines, "resyncs": self.resyncs,
                "priority": self.priority, "max_gap_ms": gap,
                "step_time_ms": {**pct, "max": float(st.max()) if st.size else float("nan")},
                "loop_rate_hz": self._rate_hz}

    # ------------------------------------------------------------------ public: commands (validate, then enqueue)
    def target_box(self) -> float:
        """Half-width [m] of the box of accepted targets: TARGET_BOX × the longest backbone Σ r_max."""
        return TARGET_BOX * reach_limit(self._robot.limits)

    def set_target(self, p, wait: bool = True) -> None:
        """Operator target p (3,) [m] in the base frame (ends trajectory playback).

        Any finite target within ± :meth:`target_box` on each axis is accepted, reachable or not: the robot does
        its best and the snapshot says whether it can get there (``reachable``, ``out_of_reach``)."""
        p = _finite_vector(p, 3, "target")
        box = self.target_box()
        if np.max(np.abs(p)) > box:
            raise ValueError(f"target {np.round(p * 1e3, 1).tolist()} mm lies outside the accepted box of "
                             f"±{box * 1e3:.0f} mm per axis (twice the longest backbone of this robot)")

        def apply(R):
            R.target = p
            R.trajectory, R.trajectory_name = None, None
            R.held = False
        self._submit(apply, wait)

    def resync(self, wait: bool = True) -> None:
        """Make the model take the physical robot's measured state (as a robot with tip sensing would): after a
        snap the controller then tracks from where the robot really is.  Refused while a snap is in transit."""
        if self._robot.plant.snapping:
            raise ValueError("the robot is snapping; re-sync once it has landed")

        def apply(R):
            if R.plant.snapping:
                self.last_error = "re-sync refused: the robot was snapping"
                return
            R.q = R.plant.resync()
            self._initial_last(R)
        self._submit(apply, wait)

    def set_mode(self, stability_aware: bool | None = None, compliance: str | None = None,
                 threshold: float | None = None, auto_resync: bool | None = None, wait: bool = True) -> None:
        for name, v in (("stability_aware", stability_aware), ("auto_resync", auto_resync)):
            if v is not None and not isinstance(v, (bool, np.bool_)):
                raise ValueError(f"{name} must be true or false, got {v!r}")
        if compliance is not None and compliance not in COMPLIANCE_MODES:
            raise ValueError(f"compliance must be one of {sorted(COMPLIANCE_MODES)}, got {compliance!r}")
        if threshold is not None:
            threshold = float(_finite_vector([threshold], 1, "threshold")[0])
            lo, hi = GAIN_RANGES["threshold"]
            if not lo <= threshold <= hi:
                raise ValueError(f"threshold S* must lie in [{lo:g}, {hi:g}], got {threshold}")

        def apply(R):
            if stability_aware is not None:
                R.stability_aware = bool(stability_aware)
            if compliance is not None:
                R.compliance = compliance
            if threshold is not None:
                R.gains = R.gains.replace(threshold=threshold)
            if auto_resync is not None:
                R.auto_resync = bool(auto_resync)
        self._submit(apply, wait)

    def set_gains(self, wait: bool = True, **changes) -> Gains:
        """Change any Gains fields (SI); returns the gains that will apply.  Unknown names raise ValueError."""
        known = {f.name for f in fields(Gains)}
        bad = set(changes) - known
        if bad:
            raise ValueError(f"unknown gain(s) {sorted(bad)}; known: {sorted(known)}")
        if "dt" in changes:
            raise ValueError("dt is fixed by the real-time loop")
        new = self._robot.gains.replace(**changes)  # validates (finite, signs)

        def apply(R):
            R.gains = R.gains.replace(**changes)
        self._submit(apply, wait)
        return new

    def set_preset(self, name: str, wait: bool = True) -> None:
        """Switch the tube set: the robot restarts at home and a new session log begins."""
        presets.get(name)  # raises ValueError for unknown names

        def apply(R):
            self._robot = self._new_robot(name, R.gains, R.stability_aware, R.compliance)
            self._robot.time = R.time
            self._robot.step = R.step
            self._robot.auto_resync = R.auto_resync
            self._open_log()
        self._submit(apply, wait)

    def play(self, kind: str, wait: bool = True, **params) -> None:
        """Play back a trajectory: 'torus' (major_radius, minor_radius, turns, z_offset [m], duration [s]) or
        'regulation' (point (3,) [m], duration [s]).  It starts from the robot's present state."""
        if kind == "torus":
            allowed = {"major_radius", "minor_radius", "turns", "z_offset", "duration"}
            bad = set(params) - allowed
            if bad:
                raise ValueError(f"unknown torus parameter(s) {sorted(bad)}; known: {sorted(allowed)}")
            traj = Torus(**params)
        elif kind == "regulation":
            if set(params) - {"point", "duration"} or "point" not in params:
                raise ValueError("regulation needs point (3 numbers, m) and optionally duration (s)")
            traj = Regulation(tuple(_finite_vector(params["point"], 3, "point")), params.get("duration", 10.0))
        else:
            raise ValueError(f"trajectory kind must be 'torus' or 'regulation', got {kind!r}")
        if traj.duration <= 0 or not math.isfinite(traj.duration) or traj.duration > 3600:
            raise ValueError("trajectory duration must be in (0, 3600] s")
        box = self.target_box()
        pts = np.array([traj(t) for t in np.linspace(0, traj.duration, 64)])
        if np.max(np.abs(pts)) > box:
            raise ValueError(f"the trajectory leaves the accepted box of ±{box * 1e3:.0f} mm per axis")

        def apply(R):
            R.trajectory, R.trajectory_name, R.trajectory_t0 = traj, kind, R.time
            R.held = False
            R.monitor = Monitor(reach_limit(R.limits))  # a fresh start, as simulate() makes
        self._submit(apply, wait)

    def stop_trajectory(self, wait: bool = True) -> None:
        def apply(R):
            if R.trajectory is not None:
                R.target = np.asarray(R.trajectory(R.time - R.trajectory_t0), float)
            R.trajectory, R.trajectory_name = None, None
        self._submit(apply, wait)

    def pause(self, paused: bool = True, wait: bool = True) -> None:
        def apply(R):
            R.paused = bool(paused)
        self._submit(apply, wait)

    def reset(self, wait: bool = True) -> None:
        """Put the robot back at home (ψ_L = 0, r = 20 mm) with the present settings; clears snaps.  It is held
        there exactly (the law's null-space terms would otherwise move it) until the next target, trajectory or
        Home, so a trajectory played after Reset starts from the same state as ``simulate``'s."""
        def apply(R):
            new = self._new_robot(R.preset, R.gains, R.stability_aware, R.compliance)
            new.time, new.step = R.time, R.step
            new.auto_resync, new.held = R.auto_resync, True
            self._robot = new
        self._submit(apply, wait)

    def home(self, wait: bool = True) -> None:
        """Drive the tip back to the home tip position under the controller (the robot moves; nothing jumps)."""
        tubes = self._robot.tubes
        tip = solve(tubes, home(tubes.n), jacobian=False, compliance=False, backbone=False,
                    max_step=self.max_step).tip_position
        self.set_target(tip, wait)

    # ------------------------------------------------------------------ the loop
    def start(self) -> None:
        """Start the real-time loop (after compiling every kernel, so no step waits for numba)."""
        if self.running:
            return
        warm_up()
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="ctr-control", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the loop and close the log (every recorded step is on disk afterwards)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self._thread = None
        self._drain()  # leftover commands would otherwise wait forever
        if self.log is not None:
            self.log.close()

    def step_once(self) -> None:
        """Run one control step in the caller's thread (only while the loop is not running; for tests/scripts)."""
        if self.running:
            raise RuntimeError("step_once() is for a session whose loop is not running")
        self._tick()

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

    def _loop(self) -> None:
        self.priority = self._raise_priority()
        dt = self._robot.gains.dt
        next_t = time.perf_counter()
        while not self._stop.is_set():
            self._tick()
            next_t += dt
            now = time.perf_counter()
            if now > next_t:  # late: the next step runs at once, so simulated time catches up with the wall
                self.missed_deadlines += 1
                if now - next_t > CATCH_UP_S:  # far behind (the machine stalled): resynchronise instead
                    self.resyncs += 1
                    next_t = now
            self._stop.wait(max(0.0, next_t - time.perf_counter()))

    def _submit(self, fn, wait: bool) -> None:
        done = threading.Event()
        if not self.running:
            fn(self._robot)  # no control thread: the caller is the only thread touching the robot
            self._publish()
            return
        self._commands.put((fn, done))
        if wait and not done.wait(2.0):
            raise TimeoutError("the control loop did not apply the command within 2 s")

    def _drain(self) -> None:
        """Apply queued commands, publish a snapshot that shows them, then release their waiting callers."""
        done = []
        while True:
            try:
                fn, ev = self._commands.get_nowait()
            except queue.Empty:
                break
            try:
                fn(self._robot)
            except Exception as exc:  # validated before enqueueing, so this is a bug: report, never die
                self.last_error = f"command failed: {exc!r}"
            done.append(ev)
        if done:
            self._publish()
            for ev in done:
                ev.set()

    def _tick(self) -> None:
        t0 = time.perf_counter()
        self._drain()
        R = self._robot
        if R.paused:
            self._update_rate(time.perf_counter(), stepped=False)
            self._publish()
            return
        try:
            row, ev = self._control_step(R)
        except Exception as exc:  # keep the last good state and go on
            self.failures += 1
            self.last_error = f"t = {R.time:.3f} s: {exc}"
            self._update_rate(time.perf_counter(), stepped=False)
            self._publish()
            return
        dt_step = time.perf_counter() - t0
        row[-1] = dt_step
        self.log.append(row)
        self._step_times.append(dt_step)
        now = time.perf_counter()
        self._step_stamps.append(now)
        self._update_rate(now, stepped=True)
        self._publish()

    def _update_rate(self, now: float, stepped: bool) -> None:
        """Control steps per second over the last second (decays to 0 while paused or failing)."""
        recent = self._last_second
        if stepped:
            recent.append(now)
        while recent and now - recent[0] > 1.0:
            recent.popleft()
        self._rate_hz = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 1 and \
            recent[-1] > recent[0] else 0.0

    def _control_step(self, R: _Robot):
        """One control period: target → WDLS (eq 6) → plant → guarded Euler step.  Commits only if all succeed."""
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
        sign = COMPLIANCE_MODES[R.compliance]
        qn, info, ev, flags = control_period(P, R.plant, R.q, target, g.to_array(), R.limits.to_array(),
                                             R.stability_aware, sign, abs(g.aC), t, self.max_step, R.monitor,
                                             R.auto_resync, R.cache)
        if R.held:  # after Reset: stay exactly at home until the operator gives the next command
            qn = R.q.copy()
            flags |= HELD
        if flags & NONFINITE_RATE:
            self.failures += 1
            self.last_error = f"t = {t:.3f} s: the control law gave a non-finite rate; the robot held still"
        R.guard = int(flags)
        alpha = info[16:16 + n].copy()
        tip_model = info[0:3].copy()
        pq = R.plant.q
        display = R.step % DISPLAY_EVERY == 0 or ev is not None
        phys = kernel(P, pq, self.max_step, 0.0, WANT_COMPLIANCE | (WANT_BACKBONE if display else 0), EMPTY, 1e-6)
        if display:
            self._bb_phys = (phys[15].copy(), phys[14].copy())
            if R.plant.coincident:
                self._bb_model = None
            else:
                m = kernel(P, R.q, self.max_step, 0.0, WANT_BACKBONE, EMPTY, 1e-6)
                self._bb_model = (m[15].copy(), m[14].copy())
        beta = beta_from_r(P[:, LEN].copy(), R.q[n:])
        err_m = float(np.linalg.norm(tip_model - target))
        err_p = float(np.linalg.norm(R.plant.tip - target))
        row = [t, *R.q, *pq, *alpha, *beta, *target, *tip_model, *R.plant.tip, err_m, err_p, info[4],
               R.plant.stability, phys[13], info[8], info[9], R.stability_aware, sign, g.threshold,
               R.trajectory_name or "", ev is not None, R.monitor.reachable, R.monitor.out_of_reach,
               R.plant.snapping, int(flags), 0.0]
        self._last = dict(tip_model=tip_model, error_model=err_m, error_physical=err_p,
                          stability=float(info[4]), sigma_c=float(phys[13]), phi_rotation=float(info[8]),
                          phi_translation=float(info[9]), alpha=alpha, beta=beta, q_model=R.q.copy())
        R.q = qn
        R.time = t + g.dt
        R.step += 1
        return row, ev

    def _target_now(self, R: _Robot) -> np.ndarray:
        if R.trajectory is None:
            return np.array(R.target, dtype=np.float64)
        return np.asarray(R.trajectory(R.time - R.trajectory_t0), dtype=np.float64)

    def _publish(self) -> None:
        R = self._robot
        if self._last_robot is not R:  # a new robot (start, reset, preset): describe it before its first step
            self._initial_last(R)
            self._last_robot = R
        last, bb_p, bb_m = self._last, self._bb_phys, self._bb_model
        st = self._step_times
        lens = R.tubes.params[:, LEN]
        self._snapshot = Snapshot(
            time_s=R.time, step=R.step, preset=R.preset, n=R.tubes.n, q_model=last["q_model"],
            q_physical=R.plant.q.copy(), alpha=last["alpha"], beta=last["beta"], target=self._target_now(R),
            tip_model=last["tip_model"], tip_physical=R.plant.tip.copy(), error_model=last["error_model"],
            error_physical=last["error_physical"], stability=last["stability"],
            stability_physical=R.plant.stability, sigma_c=last["sigma_c"], phi_rotation=last["phi_rotation"],
            phi_translation=last["phi_translation"], stability_aware=R.stability_aware, compliance=R.compliance,
            threshold=R.gains.threshold, gains=R.gains, paused=R.paused, trajectory=R.trajectory_name,
            coincident=R.plant.coincident, snaps=tuple(R.plant.events), backbone_physical=bb_p[0],
            backbone_physical_s=bb_p[1], backbone_model=None if bb_m is None else bb_m[0],
            backbone_model_s=None if bb_m is None else bb_m[1], tube_ends=last["beta"] + lens,
            outer_diameters=self._diameters, loop_rate_hz=self._rate_hz,
            step_time_ms=(st[-1] * 1e3 if st else float("nan")), last_error=self.last_error,
            failures=self.failures, log_path=str(self.log.path), log_rows=self.log.rows,
            reachable=R.monitor.reachable, out_of_reach=R.monitor.out_of_reach, snapping=R.plant.snapping,
            guard=R.guard, auto_resync=R.auto_resync, held=R.held)

    def _initial_last(self, R: _Robot) -> None:
        P = R.tubes.params
        out = kernel(P, R.q, self.max_step, 0.0, WANT_COMPLIANCE | WANT_BACKBONE, EMPTY, 1e-6)
        target = self._target_now(R)
        self._bb_phys = (out[15].copy(), out[14].copy())
        self._bb_model = None
        self._diameters = np.array([t.outer_diameter for t in R.tubes.tubes])
        self._last = dict(tip_model=out[2].copy(),
                    error_model=float(np.linalg.norm(out[2] - target)),
                    error_physical=float(np.linalg.norm(R.plant.tip - target)), stability=float(out[6]),
                    sigma_c=float(out[13]), phi_rotation=0.0, phi_translation=0.0, alpha=out[4].copy(),
                    beta=out[5].copy(), q_model=R.q.copy())
