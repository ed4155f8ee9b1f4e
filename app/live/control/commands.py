"""Commands to the live robot: small frozen records, made (and validated) in the caller's thread, applied by the
control thread at the start of its next period.

Each command's constructor function (``SetTarget.make(...)`` etc.) raises ValueError with a message for bad input,
so nothing invalid is ever queued; ``apply(world)`` changes the robot that ``world`` (the :class:`ControlLoop`)
owns; ``as_dict()`` describes it for logs and tests.  SI units.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from ctr_core import presets
from ctr_core.controller import GAIN_RANGES, PRIORITIES, Gains
from ctr_core.controller.reach import Monitor
from ctr_core.plant import LAND_BUDGET, Plant
from ctr_core.simulate import COMPLIANCE_MODES, ModelCache, home, reach_limit
from ctr_core.trajectories import Regulation, Torus
from ctr_core.tubes import TUBE_UNITS

TARGET_LIMIT = 1.0  # m: targets are accepted within ± this on each axis (far beyond any CTR's reach; the API's schema)


@dataclass
class Robot:
    """The mutable state the control thread owns (and nobody else writes)."""

    preset: str
    tubes: object
    limits: object
    q: np.ndarray
    plant: Plant
    target: np.ndarray
    gains: Gains
    stability_aware: bool = True
    compliance: str = "off"
    priority: str = "tracking"  # how compliance meets tracking (ctr_core/controller/priority.py): the live default
    way_out: bool = True  # a robot held by the barrier plans a way out through home (ctr_core/controller/escape.py)
    compliance_hold: int = 0  # priority.HOLD_* in force (what stops σ_C tuning), settled (period.Period._hold)
    hold_since: float = -1.0  # [s] when a new hold code was first seen (-1: none pending)
    trajectory: object = None
    trajectory_name: str | None = None
    trajectory_t0: float = 0.0
    paused: bool = False
    time: float = 0.0
    step: int = 0
    monitor: Monitor | None = None
    auto_resync: bool = False
    held: bool = False  # after Reset: held at home until the next target, trajectory or Home
    guard: int = 0  # the step guard's flags of the last step
    cache: ModelCache = field(default_factory=ModelCache)
    load: np.ndarray = field(default_factory=lambda: np.zeros(3))  # N, base frame: the tip load on the plant
    load_at: float = 0.0  # m of arc length from the tip at which the load acts (0: the tip)
    load_x: np.ndarray | None = None  # the last loaded equilibrium (ψ_L, tip wrench): the next period's guess
    load_lost_at: int = -1  # the step the loaded equilibrium was lost at (-1: it was not)

    @classmethod
    def at_home(
        cls, preset: str, gains: Gains, aware: bool, compliance: str, max_step: float, tubes=None, limits=None
    ) -> Robot:
        """A robot at home; ``tubes`` and ``limits`` (a TubeSet and JointLimits) default to the preset's (a robot
        is carried as a value: the control process does not share the server's table of registered robots)."""
        tubes = presets.get(preset) if tubes is None else tubes
        limits = presets.limits(preset) if limits is None else limits
        q = home(tubes.n, limits)
        plant = Plant(tubes, q, max_step=max_step, budget=land_budget(gains.dt))
        return cls(
            preset,
            tubes,
            limits,
            q,
            plant,
            plant.tip.copy(),
            gains,
            aware,
            compliance,
            monitor=Monitor(reach_limit(limits), gains.dt),
        )

    def target_box(self) -> float:
        """Half-width [m] of the box of accepted targets (TARGET_LIMIT, the same for every robot)."""
        return TARGET_LIMIT

    def target_now(self) -> np.ndarray:
        if self.trajectory is None:
            return np.array(self.target, dtype=np.float64)
        return np.asarray(self.trajectory(self.time - self.trajectory_t0), dtype=np.float64)


def land_budget(dt: float) -> int:
    """The landing search's solves per period: LAND_BUDGET at 5 ms, in proportion to dt (20 at 1 kHz), so a snap
    spends the same compute per second of real time at any control rate."""
    return max(1, round(LAND_BUDGET * dt / 0.005))


def finite_vector(v, n: int, what: str) -> np.ndarray:
    """A float64 copy of v (n,) (the caller's array is neither kept nor aliased), or ValueError."""
    try:
        a = np.array(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be {n} numbers, got {v!r}") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be {n} finite numbers, got {np.asarray(v).tolist()!r}")
    return a


MAX_NUDGE = 0.05  # m per axis and press
MAX_LOAD = 5.0  # N per axis: a tip load the live robot accepts (50 g is 0.49 N)
MAX_LOAD_AT = 0.05  # m: the farthest from the tip a load may hang (clamped to the exposed length as it changes)
GRAVITY = 9.81  # m/s²
GRAVITY_AXES = {"-x": (-1, 0, 0), "+x": (1, 0, 0), "-y": (0, -1, 0), "+y": (0, 1, 0), "-z": (0, 0, -1), "+z": (0, 0, 1)}


class Command:
    """Base of the commands: ``apply(world)`` runs in the control thread.  Once applied, each is an event of the
    session's events log (``event_kind``), except targets (``logged = False``: they are in every log row)."""

    logged = True
    event_kind = "command"

    def apply(self, world) -> None:  # pragma: no cover - every command overrides it
        raise NotImplementedError

    def as_dict(self) -> dict:
        out = {"command": type(self).__name__}
        for f in fields(self):
            v = getattr(self, f.name)
            if v is not None:  # a field left unchanged (SetMode's None) is not part of the command
                out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
        return out


@dataclass(frozen=True)
class SetTarget(Command):
    """Operator target [m], base frame (ends trajectory playback and a Reset's hold)."""

    target: np.ndarray
    logged = False

    @classmethod
    def make(cls, p, robot: Robot) -> SetTarget:
        p = finite_vector(p, 3, "target")
        box = robot.target_box()
        if np.max(np.abs(p)) > box:
            raise ValueError(
                f"target {np.round(p * 1e3, 1).tolist()} mm lies outside the accepted box of "
                f"±{box * 1e3:.0f} mm per axis"
            )
        return cls(p)

    def apply(self, world) -> None:
        R = world.robot
        R.target = self.target
        R.trajectory, R.trajectory_name = None, None
        R.held = False


@dataclass(frozen=True)
class NudgeTarget(Command):
    """Move the operator target by ``delta`` [m] from where it is when the command is applied (keyboard
    teleoperation: presses from one client add up, whatever the snapshot they saw)."""

    delta: np.ndarray
    logged = False

    @classmethod
    def make(cls, d) -> NudgeTarget:
        d = finite_vector(d, 3, "nudge")
        if np.max(np.abs(d)) > MAX_NUDGE:
            raise ValueError(f"a nudge moves the target by at most {MAX_NUDGE * 1e3:g} mm per axis")
        return cls(d)

    def apply(self, world) -> None:
        R = world.robot
        base = R.target
        if R.trajectory is not None:  # a nudge during playback takes over from the point being played
            base = np.asarray(R.trajectory(R.time - R.trajectory_t0), float)
        p = base + self.delta
        if np.max(np.abs(p)) > R.target_box():
            world.report(f"nudge refused: the target would leave the accepted box of ±{R.target_box() * 1e3:.0f} mm")
            return
        R.target = p
        R.trajectory, R.trajectory_name = None, None
        R.held = False


@dataclass(frozen=True)
class SetLoad(Command):
    """A force [N, base frame] on the physical robot (zero: none), ``at`` [m] of arc length back from its tip along
    the inner tube (the paper hung its mass "approximately 4 mm from the tip", §4.2).  The physical robot takes the
    exact loaded equilibrium with its actuators where the controller puts them; the controller keeps the unloaded
    model, as in the paper's §4.2 experiment."""

    force: np.ndarray
    label: str = ""
    at: float = 0.0

    @classmethod
    def make(cls, force=None, mass_g=None, gravity="-y", at=0.0) -> SetLoad:
        a = finite_vector([at], 1, "at")[0]
        if not 0.0 <= a <= MAX_LOAD_AT:
            raise ValueError(f"the load's point {a * 1e3:g} mm from the tip is outside [0, {MAX_LOAD_AT * 1e3:g}] mm")
        where = "" if a == 0 else f", {a * 1e3:g} mm from the tip"
        if mass_g is not None:
            if force is not None:
                raise ValueError("give either a force or a mass, not both")
            if gravity not in GRAVITY_AXES:
                raise ValueError(f"gravity must be one of {sorted(GRAVITY_AXES)}, got {gravity!r}")
            m = finite_vector([mass_g], 1, "mass_g")[0]
            if not 0.0 <= m <= MAX_LOAD / GRAVITY * 1e3:
                raise ValueError(f"mass {m:g} g is outside [0, {MAX_LOAD / GRAVITY * 1e3:.0f}] g")
            f = np.asarray(GRAVITY_AXES[gravity], float) * m * 1e-3 * GRAVITY
            return cls(f, f"{m:g} g, gravity along {gravity}{where}", float(a))
        f = finite_vector(np.zeros(3) if force is None else force, 3, "force")
        if np.max(np.abs(f)) > MAX_LOAD:
            raise ValueError(f"force {np.round(f, 3).tolist()} N is beyond ±{MAX_LOAD:g} N per axis")
        return cls(f, f"force{where}" if np.any(f) else "none", float(a))

    def apply(self, world) -> None:
        R = world.robot
        R.load = self.force
        R.load_at = self.at
        R.load_x = None  # a new point is a new equilibrium: ramp it up afresh
        R.load_lost_at = -1


@dataclass(frozen=True)
class Resync(Command):
    """The model takes the physical robot's measured state (tip sensing)."""

    event_kind = "resync"

    @classmethod
    def make(cls, robot: Robot) -> Resync:
        if robot.plant.snapping:
            raise ValueError("the robot is snapping; re-sync once it has landed")
        return cls()

    def apply(self, world) -> None:
        R = world.robot
        if R.plant.snapping:
            world.report("re-sync refused: the robot was snapping")
            return
        R.q = R.plant.resync()
        world.describe_robot()


@dataclass(frozen=True)
class SetMode(Command):
    stability_aware: bool | None = None
    compliance: str | None = None
    threshold: float | None = None
    auto_resync: bool | None = None
    priority: str | None = None
    way_out: bool | None = None

    @classmethod
    def make(
        cls, stability_aware=None, compliance=None, threshold=None, auto_resync=None, priority=None, way_out=None
    ) -> SetMode:
        for name, v in (("stability_aware", stability_aware), ("auto_resync", auto_resync), ("way_out", way_out)):
            if v is not None and not isinstance(v, (bool, np.bool_)):
                raise ValueError(f"{name} must be true or false, got {v!r}")
        if compliance is not None and compliance not in COMPLIANCE_MODES:
            raise ValueError(f"compliance must be one of {sorted(COMPLIANCE_MODES)}, got {compliance!r}")
        if priority is not None and priority not in PRIORITIES:
            raise ValueError(f"priority must be one of {list(PRIORITIES)}, got {priority!r}")
        if threshold is not None:
            threshold = float(finite_vector([threshold], 1, "threshold")[0])
            lo, hi = GAIN_RANGES["threshold"]
            if not lo <= threshold <= hi:
                raise ValueError(f"threshold S* must lie in [{lo:g}, {hi:g}], got {threshold}")
        return cls(
            None if stability_aware is None else bool(stability_aware),
            compliance,
            threshold,
            None if auto_resync is None else bool(auto_resync),
            priority,
            None if way_out is None else bool(way_out),
        )

    def apply(self, world) -> None:
        R = world.robot
        if self.stability_aware is not None:
            R.stability_aware = self.stability_aware
        if self.compliance is not None:
            R.compliance = self.compliance
        if self.threshold is not None:
            R.gains = R.gains.replace(threshold=self.threshold)
        if self.auto_resync is not None:
            R.auto_resync = self.auto_resync
        if self.priority is not None:
            R.priority = self.priority
        if self.way_out is not None:
            R.way_out = self.way_out


LIVE_DT = (1e-3, 2e-2)  # s: the control periods the real-time loop runs (1 kHz, the haptic rate, … 50 Hz)


@dataclass(frozen=True)
class SetGains(Command):
    """Any Gains fields (SI), as (name, value) pairs."""

    changes: tuple

    @classmethod
    def make(cls, robot: Robot, **changes) -> SetGains:
        known = {f.name for f in fields(Gains)}
        bad = set(changes) - known
        if bad:
            raise ValueError(f"unknown gain(s) {sorted(bad)}; known: {sorted(known)}")
        if "dt" in changes:
            dt = changes["dt"]
            lo, hi = LIVE_DT
            if isinstance(dt, bool) or not isinstance(dt, int | float) or not lo <= dt <= hi:
                raise ValueError(f"dt must be a control period in [{lo:g}, {hi:g}] s (1 kHz … 50 Hz), got {dt!r}")
        robot.gains.replace(**changes)  # validates (finite, in range)
        return cls(tuple(sorted(changes.items())))

    def apply(self, world) -> None:
        R = world.robot
        R.gains = R.gains.replace(**dict(self.changes))
        R.monitor.dt = R.gains.dt  # reach is judged over the same time at any control rate
        R.plant.budget = land_budget(R.gains.dt)  # and a snap lands after the same solves per second


@dataclass(frozen=True)
class SetPreset(Command):
    """Switch the tube set: the robot restarts at home; the session log goes on (the preset is an event and a
    column), unless ``new_log`` (the tube-set editor's Apply) or the tube count changes."""

    preset: str
    new_log: bool = False
    tubes: object = None  # the TubeSet and JointLimits themselves (the preset name is a label)
    limits: object = None
    event_kind = "preset"

    @classmethod
    def make(cls, name: str, new_log: bool = False) -> SetPreset:
        tubes = presets.get(name)  # raises ValueError for unknown names
        return cls(tubes.name, bool(new_log), tubes, presets.limits(name))

    def apply(self, world) -> None:
        R = world.robot
        new = Robot.at_home(
            self.preset, R.gains, R.stability_aware, R.compliance, world.max_step, self.tubes, self.limits
        )
        new.time, new.step, new.auto_resync, new.priority = R.time, R.step, R.auto_resync, R.priority
        new.way_out = R.way_out
        world.replace_robot(new, self.new_log)

    def as_dict(self) -> dict:
        return {
            "command": "SetPreset",
            "preset": self.preset,
            "new_log": self.new_log,
            "tubes": [asdict(t) for t in (self.tubes or presets.get(self.preset)).tubes],
            "tube_units": TUBE_UNITS,
        }


@dataclass(frozen=True)
class Play(Command):
    """Play back a trajectory from the robot's present state."""

    kind: str
    trajectory: object

    @classmethod
    def make(cls, kind: str, robot: Robot, **params) -> Play:
        if kind == "torus":
            allowed = {"major_radius", "minor_radius", "turns", "z_offset", "duration"}
            bad = set(params) - allowed
            if bad:
                raise ValueError(f"unknown torus parameter(s) {sorted(bad)}; known: {sorted(allowed)}")
            traj = Torus(**params)
        elif kind == "regulation":
            if set(params) - {"point", "duration"} or "point" not in params:
                raise ValueError("regulation needs point (3 numbers, m) and optionally duration (s)")
            traj = Regulation(tuple(finite_vector(params["point"], 3, "point")), params.get("duration", 10.0))
        else:
            raise ValueError(f"trajectory kind must be 'torus' or 'regulation', got {kind!r}")
        if traj.duration <= 0 or not math.isfinite(traj.duration) or traj.duration > 3600:
            raise ValueError("trajectory duration must be in (0, 3600] s")
        box = robot.target_box()
        pts = np.array([traj(t) for t in np.linspace(0, traj.duration, 64)])
        if np.max(np.abs(pts)) > box:
            raise ValueError(f"the trajectory leaves the accepted box of ±{box * 1e3:.0f} mm per axis")
        return cls(kind, traj)

    def apply(self, world) -> None:
        R = world.robot
        R.trajectory, R.trajectory_name, R.trajectory_t0 = self.trajectory, self.kind, R.time
        R.held = False
        R.monitor = Monitor(reach_limit(R.limits), R.gains.dt)  # a fresh start, as simulate() makes

    def as_dict(self) -> dict:
        return {"command": "Play", "trajectory": self.kind, "parameters": repr(self.trajectory)}


@dataclass(frozen=True)
class StopTrajectory(Command):
    def apply(self, world) -> None:
        R = world.robot
        if R.trajectory is not None:
            R.target = np.asarray(R.trajectory(R.time - R.trajectory_t0), float)
        R.trajectory, R.trajectory_name = None, None


@dataclass(frozen=True)
class Pause(Command):
    paused: bool = True

    def apply(self, world) -> None:
        world.robot.paused = bool(self.paused)


@dataclass(frozen=True)
class Reset(Command):
    """Back at home with the present settings, snaps cleared, held there until the next command."""

    def apply(self, world) -> None:
        R = world.robot
        new = Robot.at_home(R.preset, R.gains, R.stability_aware, R.compliance, world.max_step, R.tubes, R.limits)
        new.time, new.step = R.time, R.step
        new.auto_resync, new.held, new.priority = R.auto_resync, True, R.priority
        new.way_out = R.way_out
        world.replace_robot(new)
