"""Replay of a saved session log in the viewer: ``ctr-teleop replay FILE``.

FILE is anything the app writes; app/live/replay/reading.py reads each into one ``ReplayLog``.

A :class:`ReplaySession` stands where the live Session stands for the viewer (viewer.py, scene.py) and the API's
state: ``snapshot()`` is the recorded step at the replay time, the robot re-solved from its recorded joints (the
physical robot solid, the model as the ghost when they differ, the tip load if one was hung), with the snaps
recorded up to then.  The replay time advances with the wall clock × ``speed`` while playing; the viewer's
Replay folder scrubs it, and ``PUT /api/replay`` sets it.  Every command (target, modes, …) is refused: a
replay changes nothing.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np

from app.live.control.snapshot import Snapshot, point_back
from app.live.replay.reading import ReplayLog
from ctr_core import presets, solve
from ctr_core.controller import Gains
from ctr_core.joints import JointLimits
from ctr_core.plant import SnapEvent
from ctr_core.tubes import Tube, TubeSet

SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0)


def _preset_of(name: str, tube_dicts, meta: dict) -> str:
    """The preset to draw a recorded robot with: the shipped one of that name if its tubes are the recorded ones
    (or none are recorded), else the recorded tubes registered as "replay: <name>" with the recorded limits."""
    name = str(name)
    tubes = None if tube_dicts is None else tuple(Tube(**t) for t in tube_dicts)
    if name in presets.names() and (tubes is None or tuple(presets.get(name).tubes) == tubes):
        return name
    if tubes is None:
        tubes = tuple(Tube(**t) for t in meta["tubes"])
    n = len(tubes)
    lim = JointLimits(tuple(meta.get("r_min_m", (1e-3,) * n)), tuple(meta.get("r_max_m", (0.04,) * n)))
    return presets.register(TubeSet(tubes, f"replay: {Path(name).name}"), lim)


class _Stub:
    """What the viewer reads of a live session's parts that a replay does not have."""

    def __init__(self, **kw):
        self.__dict__.update(kw)


class ReplaySession:
    """A recorded session played back (see the module docstring)."""

    replay = True

    def __init__(self, log: ReplayLog, name: str = "replay"):
        self.rlog = log
        self.name = name
        meta = log.meta
        start = str(meta.get("preset", "robot"))
        self._presets = {start: _preset_of(start, meta["tubes"], meta)}  # recorded name → the preset drawn
        for e in log.events:  # a preset change records its tube set
            if e.get("kind") == "preset" and "preset" in e and e["preset"] not in self._presets:
                self._presets[e["preset"]] = _preset_of(e["preset"], e.get("tubes"), meta)
        self.preset = self._presets[start]
        self.tubes = presets.get(self.preset)
        gains = log.meta.get("gains") or {}
        try:
            self.gains = Gains(**gains)
        except (TypeError, ValueError):
            self.gains = Gains()
        self.duration = float(log.time[-1] - log.time[0])
        self.t0 = float(log.time[0])
        self.speed = 1.0
        self.playing = False
        self._t = self.t0
        self._wall = time.monotonic()
        self._lock = threading.Lock()
        self._cache: dict = {}
        self._nan = np.full(len(log), np.nan)  # a column the log does not have
        self.snaps = self._snaps()
        self.kernels = _Stub(status="ready", seconds={})
        self.clearance = _Stub(
            scene=None, latest=None, version=0, state=lambda: {"clearance_mm": None, "contact": False, "scene": None}
        )
        self.log = _Stub(events_recorded=len(log.events), path=Path(name))
        self.errors: list = []
        self.running = True

    # ------------------------------------------------------------------ the clock
    def time_now(self) -> float:
        with self._lock:
            if self.playing:
                now = time.monotonic()
                self._t += (now - self._wall) * self.speed
                self._wall = now
                if self._t >= self.t0 + self.duration:
                    self._t, self.playing = self.t0 + self.duration, False
            return self._t

    def seek(self, t: float) -> None:
        if not (isinstance(t, int | float) and math.isfinite(t)):
            raise ValueError(f"replay time must be a finite number of seconds, got {t!r}")
        with self._lock:
            self._t = min(max(float(t), self.t0), self.t0 + self.duration)
            self._wall = time.monotonic()

    def set_playing(self, playing: bool) -> None:
        with self._lock:
            if playing and self._t >= self.t0 + self.duration:
                self._t = self.t0  # play again from the start
            self.playing = bool(playing)
            self._wall = time.monotonic()

    def set_speed(self, speed: float) -> None:
        if speed not in SPEEDS:
            raise ValueError(f"replay speed must be one of {list(SPEEDS)}, got {speed!r}")
        self.time_now()
        with self._lock:
            self.speed = float(speed)

    def row_at(self, t: float) -> int:
        """The recorded step shown at replay time t: the last one at or before t."""
        return int(max(np.searchsorted(self.rlog.time, t + 1e-9, side="right") - 1, 0))

    # ------------------------------------------------------------------ what the viewer reads
    def _snaps(self) -> list:
        """The snaps as SnapEvents, from the log rows: the step it started and the step it had landed."""
        c = self.rlog.columns
        if "snap" not in c:
            return []
        rows = np.flatnonzero(c["snap"] > 0.5)
        snapping = c.get("snapping", np.zeros(len(self.rlog)))
        out = []
        for k in rows:
            before = max(k - 1, 0)
            j = k
            while j + 1 < len(self.rlog) and snapping[j] > 0.5:
                j += 1
            out.append(
                SnapEvent(
                    float(c["time"][k]),
                    c["q_physical"][before].copy(),
                    c["q_physical"][j].copy(),
                    c["tip_physical"][before].copy(),
                    c["tip_physical"][j].copy(),
                    float(c.get("stability_physical", np.full(len(self.rlog), np.nan))[j]),
                    float(c["time"][j]),
                )
            )
        return out

    def preset_at(self, k: int) -> str:
        """The preset drawn for row k (the row's recorded preset; formats without text columns: the first)."""
        pre = self.rlog.presets
        if pre is None:
            return self.preset
        name = pre[k]
        if name not in self._presets:
            try:
                self._presets[name] = _preset_of(name, None, self.rlog.meta)
            except ValueError:
                self._presets[name] = self.preset
        return self._presets[name]

    def _shape(self, tubes, q: np.ndarray, force, at: float = 0.0) -> tuple:
        key = (tubes.name, q.tobytes(), None if force is None else force.tobytes(), at)
        hit = self._cache.get(key)
        if hit is None:
            if len(self._cache) > 4096:
                self._cache.clear()
            st = solve(tubes, q, jacobian=False)  # the view needs no J
            shape = st
            if force is not None:
                try:
                    shape = solve(tubes, q, tip_force=force, load_from_tip=at, jacobian=False)
                except ValueError:
                    shape = st  # it was lost live too: drawn unloaded
            hit = self._cache[key] = (st, shape)
        return hit

    def snapshot(self) -> Snapshot:
        t = self.time_now()
        return self.snapshot_at(self.row_at(t), t)

    def snapshot_at(self, k: int, t: float | None = None) -> Snapshot:
        """The Snapshot of recorded step k (re-solved from its joints), its snaps those up to time t [s] (default:
        the step's own time)."""
        c = self.rlog.columns
        t = float(c["time"][k]) if t is None else t
        preset = self.preset_at(k)
        tubes = presets.get(preset)
        n = tubes.n
        nan = self._nan
        col = lambda key: c.get(key, nan)  # noqa: E731
        qp, qm = c["q_physical"][k].astype(np.float64), c["q_model"][k].astype(np.float64)
        f = c["tip_force"][k] if "tip_force" in c and np.any(c["tip_force"][k] != 0) else None
        at = float(c["load_at"][k]) if "load_at" in c else 0.0  # logs before the column: on the tip
        st, shape = self._shape(tubes, qp, None if f is None else f.astype(np.float64), at)
        ghost = None
        if not np.array_equal(qp, qm) or f is not None:
            ghost = self._shape(tubes, qm, None)[0]
        lens = np.array([tb.length for tb in tubes])
        loaded = f is not None and shape is not st
        return Snapshot(
            time_s=float(c["time"][k]),
            step=k,
            preset=preset,
            n=n,
            q_model=qm,
            q_physical=qp,
            alpha=np.asarray(st.base_angles),
            beta=np.asarray(st.beta),
            target=c["target"][k].astype(np.float64),
            tip_model=c["tip_model"][k].astype(np.float64) if "tip_model" in c else np.asarray(st.tip_position),
            tip_physical=c["tip_physical"][k].astype(np.float64),
            error_model=float(col("error_model")[k]),
            error_physical=float(col("error_physical")[k]),
            stability=float(col("stability")[k]),
            stability_physical=float(col("stability_physical")[k]),
            sigma_c=float(col("sigma_c_physical")[k]),
            phi_rotation=float(col("phi_rotation")[k]),
            phi_translation=float(col("phi_translation")[k]),
            stability_aware=bool(col("stability_aware")[k] > 0.5),
            compliance="off" if not col("alpha_c")[k] else ("max" if col("alpha_c")[k] > 0 else "min"),
            priority="tracking" if col("priority")[k] > 0.5 else "weighted",  # logs before the column: eq 6
            compliance_hold=int(col("compliance_hold")[k]) if np.isfinite(col("compliance_hold")[k]) else 0,
            threshold=float(col("threshold")[k]) if np.isfinite(col("threshold")[k]) else 0.0,
            gains=self.gains,
            paused=not self.playing,
            trajectory=None,
            coincident=ghost is None,
            snaps=tuple(e for e in self.snaps if e.time <= t + 1e-9),
            backbone_physical=np.asarray(shape.backbone),
            backbone_physical_s=np.asarray(shape.backbone_s),
            backbone_model=None if ghost is None else np.asarray(ghost.backbone),
            backbone_model_s=None if ghost is None else np.asarray(ghost.backbone_s),
            tube_ends=np.asarray(st.beta) + lens,
            outer_diameters=np.array([tb.outer_diameter for tb in tubes]),
            loop_rate_hz=0.0,
            step_time_ms=float("nan"),
            last_error=None,
            failures=0,
            problems=(),
            log_path=self.name,
            log_rows=len(self.rlog),
            reachable=bool(col("reachable")[k] > 0.5) if "reachable" in c else True,
            out_of_reach=float(col("out_of_reach")[k]) if "out_of_reach" in c else 0.0,
            snapping=bool(col("snapping")[k] > 0.5) if "snapping" in c else False,
            frames_physical=np.asarray(shape.backbone_rotations),
            compliance_f=np.asarray(st.compliance_force),
            tip_force=None if f is None else f.astype(np.float64),
            load_at=at,
            load_point=None if f is None else point_back(np.asarray(shape.backbone), np.asarray(shape.backbone_s), at),
            load_deflection=np.asarray(shape.deflection) if loaded else None,
            load_linear=st.compliance_force @ f if f is not None else None,
            psi_drawn=np.asarray(shape.q[:n]),
        )

    def state(self) -> dict:
        return {
            "file": self.name,
            "time_s": self.time_now(),
            "start_s": self.t0,
            "duration_s": self.duration,
            "playing": self.playing,
            "speed": self.speed,
            "steps": len(self.rlog),
            "step": self.row_at(self.time_now()),
        }

    def loop_stats(self) -> dict:
        return {"rate_hz": 0.0, "step_time_ms": {}, "missed_deadlines": 0, "resyncs": 0}

    def current_trajectory(self):
        return None

    def refused(self, what: str, reason: str, **values) -> None:
        pass

    def problems(self) -> list:
        return []

    def __getattr__(self, name):
        if name.startswith(("set_", "nudge", "play", "pause", "reset", "home", "resync", "stop_")):

            def refuse(*args, **kwargs):
                raise ValueError("this is a replay of a recorded session: it cannot be driven")

            return refuse
        raise AttributeError(name)

    def stop(self) -> None:
        pass

    def start(self) -> None:
        pass


def history_rows(session: ReplaySession, hz: float = 30.0):
    """The rows the plots keep (≤ hz per simulated second): (t, S_physical, S*, e_model, e_physical, σ_C)."""
    c = session.rlog.columns
    t = c["time"]
    keep = np.r_[True, np.diff(np.floor(t * hz)) > 0]
    nan = np.full(len(t), np.nan)
    cols = [
        c.get(k, nan) for k in ("stability_physical", "threshold", "error_model", "error_physical", "sigma_c_physical")
    ]
    return [(float(t[i]), *(float(v[i]) for v in cols)) for i in np.flatnonzero(keep)]
