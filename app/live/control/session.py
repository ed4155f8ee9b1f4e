"""Session: one teleoperated robot — the façade that validates requests and turns them into Commands.

    GUI / API callbacks ──validate → Command (commands.py) ──►  ControlLoop (loop.py), the only writer of state
                                                                each dt: commands → controller → plant → log
    scene, plots, API  ◄──────── read the latest immutable Snapshot (snapshot.py) ──┘

Every public setter validates its input in the caller's thread and raises ValueError with a message (nothing is
changed then); valid commands are applied by the control thread at the start of its next step, and the setter
waits for that (``wait=True``) so a caller that reads the state afterwards sees its change.
"""

from __future__ import annotations

import functools

import numpy as np

from app.live.control import commands as C
from app.live.control.clearance import ClearanceMonitor
from app.live.control.kernels import Kernels
from app.live.control.loop import ControlLoop
from app.live.control.pool import WorkPool
from app.live.control.process import LoopProcess
from app.live.control.snapshot import Snapshot
from ctr_core import presets, solve, tubefile
from ctr_core.controller import OPERATOR_GAINS, Gains
from ctr_core.kinematics import DEFAULT_STEP
from ctr_core.simulate import home
from ctr_core.snapcheck import snap_check

GAIN_NAMES = OPERATOR_GAINS  # the Table 1 gains the GUI and API expose (ctr_core/controller/gains.py)


def solvable_at_home(tubes, limits) -> None:
    """ValueError unless the robot's model gives a finite tip, S and Jacobian at home (ψ_L = 0, r at home): a
    tube file within every documented range can still describe a robot the model cannot integrate (6 tubes of
    curvature 1e4 /m), and such a robot is refused before it replaces the one being driven."""
    q = home(tubes.n, limits)
    try:
        st = solve(tubes, q, compliance=False, backbone=False)
        finite = np.all(np.isfinite(st.tip_position)) and np.isfinite(st.stability) and np.all(np.isfinite(st.jacobian))
    except ValueError as exc:
        raise ValueError(
            f"this robot cannot be solved at home (r = {(q[tubes.n :] * 1e3).round(2).tolist()} mm): {exc}"
        ) from None
    if not finite:
        raise ValueError(
            f"this robot cannot be solved at home (r = {(q[tubes.n :] * 1e3).round(2).tolist()} mm): its model gives "
            "non-finite values (S, tip or Jacobian); its curvatures are too high for the model's 2 mm RK4 step or its "
            "tubes cannot bend together"
        )


def preset_key(preset: str) -> str:
    """The preset name for ``preset``: a name, or a tube file's path (loaded and registered under its name)."""
    tubes = presets.get(preset)  # ValueError (a TubeFileError names the tube and the field) if it cannot be
    if preset.lower().endswith((".toml", ".json")):
        solvable_at_home(tubes, presets.limits(preset))
        return presets.adopt(tubes, presets.limits(preset))
    return preset


def _recorded(fn):
    """A setter whose refusals (ValueError) are recorded in the events log before they propagate."""

    @functools.wraps(fn)
    def setter(self, *args, **kwargs):
        try:
            return fn(self, *args, **kwargs)
        except ValueError as exc:
            self.refused(fn.__name__, str(exc), args=list(args), **kwargs)
            raise

    return setter


class Session:
    """One robot under real-time WDLS control (dt = 5 ms by default) with a snapping physical plant."""

    def __init__(
        self,
        preset: str = "table3",
        sessions_dir="sessions",
        *,
        stability_aware: bool = True,
        gains: Gains | None = None,
        max_step: float = DEFAULT_STEP,
        kernels: Kernels | None = None,
        process: bool = False,
    ):
        """``kernels``: the server's (app/live/control/kernels.py), loaded before the Session is made; by default every
        kernel is compiled (or loaded from numba's cache) here, so no control step ever waits for numba.
        ``process``: run the control loop in a process of its own (app/live/control/process.py; `serve` does), else in a
        thread of this one (scripts, tests: :meth:`step_once` steps it by hand)."""
        self.sessions_dir = sessions_dir
        self.max_step = max_step
        if kernels is None:
            kernels = Kernels()
            kernels.run()
        self.kernels = kernels
        self.pool = WorkPool()  # tube checks and maps, in worker processes (app/live/control/pool.py)
        key = preset_key(preset)
        robot = dict(
            preset=key, gains=gains or Gains(), aware=stability_aware, compliance="off", max_step=max_step,
            tubes=presets.get(key), limits=presets.limits(key),
        )  # fmt: skip
        if process:  # the loop in a process of its own (app/live/control/process.py): what `serve` runs
            fams = tuple(f for f in kernels.families if f.name in kernels.loop_families and f.target.startswith("ctr"))
            self._loop = LoopProcess(robot, sessions_dir, max_step, fams)
        else:
            self._loop = ControlLoop(C.Robot.at_home(**robot), sessions_dir, max_step)
        self.clearance = ClearanceMonitor(self)  # the scene mesh, if any, and the clearance to it (clearance.py)
        self._loop.clearance = self.clearance

    # ------------------------------------------------------------------ reading
    def snapshot(self) -> Snapshot:
        return self._loop.snapshot

    @property
    def log(self):
        return self._loop.log

    @property
    def running(self) -> bool:
        return self._loop.running

    @property
    def last_error(self) -> str | None:
        return self._loop.last_error

    def problems(self) -> list[str]:
        """What is wrong now (empty when all is well): the log cannot be written, control steps fail, or the
        control thread has stopped (after :meth:`start`)."""
        return self._loop.problems()

    @property
    def errors(self):
        """(time_s, message) of the last 20 failures, kept after they clear."""
        return self._loop.errors

    @property
    def failures(self) -> int:
        return self._loop.failures

    def current_trajectory(self):
        """The trajectory being played back (an immutable ctr_core.trajectories object), or None."""
        return self._loop.robot.trajectory

    def loop_stats(self) -> dict:
        """Step-time percentiles [ms] over the last 2000 steps, missed deadlines, and the loop rate."""
        return self._loop.loop_stats()

    def loop_timing(self) -> dict:
        """The control periods of the last 10 s (app/live/control/loop.py LoopTiming.stats): p50/p99/max [ms], the
        share of late ones, the steps made against those real time asked for, commands withdrawn."""
        return self._loop.timing_stats()

    def target_box(self) -> float:
        """Half-width [m] of the box of accepted targets (commands.TARGET_LIMIT)."""
        return self._loop.robot.target_box()

    # ------------------------------------------------------------------ commands (validate, then enqueue)
    def refused(self, what: str, reason: str, **values) -> None:
        """Record a refused command in the events log (the setters below do it themselves; the API and the
        viewer call this for what they refuse before it reaches the Session)."""
        values.pop("wait", None)
        self._loop.log.event("refused", self.snapshot().time_s, what=what, reason=reason, values=values)

    def _submit(self, command: C.Command, wait: bool) -> None:
        self._loop.submit(command, wait)

    @_recorded
    def set_target(self, p, wait: bool = True) -> None:
        """Operator target p (3,) [m] in the base frame (ends trajectory playback).

        Any finite target within ± :meth:`target_box` on each axis is accepted, reachable or not: the robot does
        its best and the snapshot says whether it can get there (``reachable``, ``out_of_reach``)."""
        self._submit(C.SetTarget.make(p, self._loop.robot), wait)

    @_recorded
    def nudge_target(self, d, wait: bool = True) -> None:
        """Move the target by d (3,) [m] from wherever it is when the control thread applies it (at most
        commands.MAX_NUDGE per axis)."""
        self._submit(C.NudgeTarget.make(d), wait)

    @_recorded
    def set_load(
        self, force=None, mass_g=None, gravity: str = "-y", at_from_tip: float = 0.0, wait: bool = True
    ) -> None:
        """Put a load on the physical robot: a force (3,) [N, base frame], or a mass [g] hung under gravity along
        one of the base axes ("-y" by default: the paper's §4.2 set-up has the base y axis vertical), at_from_tip
        [m] of arc length back from the tip along the inner tube (0: on the tip; the paper hung its 50 g about
        4 mm from the tip).  A zero force (or 0 g) removes it.  The physical robot takes the exact loaded
        equilibrium with its actuators held where the controller puts them; the controller keeps using the
        unloaded model (paper §4.2)."""
        self._submit(C.SetLoad.make(force, mass_g, gravity, at_from_tip), wait)

    @_recorded
    def resync(self, wait: bool = True) -> None:
        """Make the model take the physical robot's measured state (as a robot with tip sensing would): after a
        snap the controller then tracks from where the robot really is.  Refused while a snap is in transit."""
        self._submit(C.Resync.make(self._loop.robot), wait)

    @_recorded
    def set_mode(
        self,
        stability_aware: bool | None = None,
        compliance: str | None = None,
        threshold: float | None = None,
        auto_resync: bool | None = None,
        priority: str | None = None,
        way_out: bool | None = None,
        wait: bool = True,
    ) -> None:
        """Any subset of the modes; ``priority`` is how σ_C tuning meets tracking: "tracking" (first: σ_C tuned in
        the tracking null space, ctr_core/controller/priority.py; the default) or "weighted" (eq 6); ``way_out``: a robot
        held by the stability barrier plans a way out through home (ctr_core/controller/escape.py; on by default)."""
        self._submit(C.SetMode.make(stability_aware, compliance, threshold, auto_resync, priority, way_out), wait)

    @_recorded
    def set_gains(self, wait: bool = True, **changes) -> Gains:
        """Change any Gains fields (SI); returns the gains that will apply.  Unknown names raise ValueError."""
        cmd = C.SetGains.make(self._loop.robot, **changes)
        new = self._loop.robot.gains.replace(**dict(cmd.changes))
        self._submit(cmd, wait)
        return new

    @_recorded
    def set_preset(self, name: str, wait: bool = True, new_log: bool = False) -> None:
        """Switch the tube set: the robot restarts at home; the session log goes on (a `preset` event), or a new
        one starts (``new_log``)."""
        self._submit(C.SetPreset.make(name, new_log), wait)

    def apply_robot(
        self,
        text: str,
        fmt: str = "toml",
        wait: bool = True,
        new_log: bool = True,
        source: str = "apply_robot",
        name: str = "the tube set",
    ) -> str:
        """Drive the robot a tube file's text describes (ctr_core/tubefile.py): under its name, or a label made
        from it where that name means another robot (presets.adopt), the robot restarts at home, in a new session log unless not ``new_log`` (PUT /api/robot keeps the log).
        Returns the name; ValueError (the tube and the field; ``name`` is what the message calls the text) for a
        bad file, recorded as a refusal by ``source``."""
        try:
            tubes, limits = tubefile.parse(text, fmt, name)
            solvable_at_home(tubes, limits)
            preset = presets.adopt(tubes, limits)
        except ValueError as exc:
            self.refused(source, str(exc))
            raise
        self.set_preset(preset, wait=wait, new_log=new_log)
        return preset

    @_recorded
    def play(self, kind: str, wait: bool = True, **params) -> None:
        """Play back a trajectory: 'torus' (major_radius, minor_radius, turns, z_offset [m], duration [s]) or
        'regulation' (point (3,) [m], duration [s]).  It starts from the robot's present state."""
        self._submit(C.Play.make(kind, self._loop.robot, **params), wait)

    def stop_trajectory(self, wait: bool = True) -> None:
        self._submit(C.StopTrajectory(), wait)

    def pause(self, paused: bool = True, wait: bool = True) -> None:
        self._submit(C.Pause(bool(paused)), wait)

    def reset(self, wait: bool = True) -> None:
        """Put the robot back at home (ψ_L = 0, r = 20 mm) with the present settings; clears snaps.  It is held
        there exactly (the law's null-space terms would otherwise move it) until the next target, trajectory or
        Home, so a trajectory played after Reset starts from the same state as ``simulate``'s."""
        self._submit(C.Reset(), wait)

    def home(self, wait: bool = True) -> None:
        """Drive the tip back to the home tip position under the controller (the robot moves; nothing jumps)."""
        R = self._loop.robot
        tip = solve(
            R.tubes, home(R.tubes.n, R.limits), jacobian=False, compliance=False, backbone=False, max_step=self.max_step
        ).tip_position
        self.set_target(tip, wait)

    # ------------------------------------------------------------------ the loop
    def start(self) -> None:
        """Start the real-time loop (every kernel it can reach was loaded before the Session was made)."""
        if self.running:
            return
        self._loop.start()
        self.clearance.start()

    def check_tubes(self, tubes, limits):
        """ctr_core.snapcheck.snap_check in the work pool (a 6-tube set takes minutes; Busy when the pool is full)."""
        return self.pool.run("a tube-set check", snap_check, tubes, limits)

    def set_scene(self, scene) -> None:
        """Place a scene mesh (app/obstacles.SceneMesh, in the base frame), or remove it (None)."""
        self.clearance.set_scene(scene)

    def stop(self) -> None:
        """Stop the loop and close the log (every recorded step is on disk afterwards)."""
        self.clearance.stop()
        self.pool.close()
        self._loop.stop()

    def step_once(self) -> None:
        """Run one control step in the caller's thread (only while the loop is not running; for tests/scripts)."""
        if self.running or isinstance(self._loop, LoopProcess):
            raise RuntimeError("step_once() is for a session whose loop runs in this process and is not running")
        self._loop.tick()
