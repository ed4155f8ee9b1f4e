"""Replay of a saved session log in the viewer: ``ctr-teleop replay FILE``.

FILE is anything the app writes: a session folder (``sessions/session-…``), or an export ``log.parquet``,
``log.csv``, ``log.json`` or ``log.mcap``.  :func:`read_log` turns each into one :class:`ReplayLog` (the rows in
the log schema of ctr_core/logschema.py, the session's metadata, its events where the format has them).

A :class:`ReplaySession` stands where the live Session stands for the viewer (viewer.py, scene.py) and the API's
state: ``snapshot()`` is the recorded step at the replay time, the robot re-solved from its recorded joints (the
physical robot solid, the model as the ghost when they differ, the tip load if one was hung), with the snaps
recorded up to then.  The replay time advances with the wall clock × ``speed`` while playing; the viewer's
Replay folder scrubs it, and ``PUT /api/replay`` sets it.  Every command (target, modes, …) is refused: a
replay changes nothing.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ctr_core import logschema, presets, solve
from ctr_core.controller import Gains
from ctr_core.joints import JointLimits
from ctr_core.plant import SnapEvent
from ctr_core.tubes import Tube, TubeSet

from .snapshot import Snapshot, point_back

SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0)
FORMATS = ("session folder", ".parquet", ".csv", ".json", ".mcap")


class ReplayError(ValueError):
    """A file that cannot be replayed, with one line saying why."""


@dataclass
class ReplayLog:
    meta: dict
    n: int
    columns: dict  # key → (T,) or (T, width) float64 arrays, keys of ctr_core.logschema.COLUMNS
    presets: list | None = None  # the preset of each row (None: the format keeps no text)
    events: list = field(default_factory=list)

    @property
    def time(self) -> np.ndarray:
        return self.columns["time"]

    def __len__(self) -> int:
        return len(self.time)


def _from_flat(flat: dict, meta: dict) -> dict:
    """Column arrays by schema key from flat CSV-style names (``q_model_psi1`` …)."""
    n = len(meta["tubes"])
    out = {}
    for c in logschema.COLUMNS:
        if c.text:
            continue
        names = c.names(n)
        if not all(nm in flat for nm in names):
            continue
        cols = [np.asarray(flat[nm], dtype=np.float64) for nm in names]
        out[c.key] = cols[0] if len(cols) == 1 else np.column_stack(cols)
    return out


def read_log(path) -> ReplayLog:
    """The log at ``path`` (any format the app writes); ReplayError if it cannot be read."""
    p = Path(path)
    if not p.exists():
        raise ReplayError(f"{p}: no such file or folder")
    try:
        if p.is_dir():
            return _read_folder(p)
        ext = p.suffix.lower()
        reader = {".parquet": _read_parquet, ".csv": _read_csv, ".json": _read_json, ".mcap": _read_mcap}.get(ext)
        if reader is None:
            raise ReplayError(f"{p.name}: not a session log ({', '.join(FORMATS)})")
        log = reader(p)
    except ReplayError:
        raise
    except Exception as exc:  # every reader's failure is one line naming the file
        raise ReplayError(f"{p.name}: cannot be read as a session log ({type(exc).__name__}: {exc})") from None
    if len(log) == 0:
        raise ReplayError(f"{p.name}: holds no control steps")
    for key in ("time", "q_physical", "q_model", "tip_physical", "target"):
        if key not in log.columns:
            raise ReplayError(f"{p.name}: has no {key} column")
    return log


def _table_log(table, meta: dict, events=()) -> ReplayLog:
    flat = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    pre = None
    if "preset" in table.column_names:
        pre = [str(v) for v in table.column("preset").to_pylist()]
    return ReplayLog(meta, len(meta["tubes"]), _from_flat(flat, meta), pre, list(events))


def _read_folder(p: Path) -> ReplayLog:
    from .log import arrow_schema, read_session

    meta_path = p / "meta.json"
    if not meta_path.exists():
        raise ReplayError(f"{p}: not a session folder (no meta.json)")
    meta = json.loads(meta_path.read_text())
    table = read_session(p, arrow_schema(len(meta["tubes"])))
    events = []
    ev = p / "events.jsonl"
    if ev.exists():
        for line in ev.read_text(encoding="utf-8").splitlines():
            try:
                events.append(json.loads(line))
            except json.JSONDecodeError:
                pass  # a torn last line (kill -9)
    return _table_log(table, meta, events)


def _read_parquet(p: Path) -> ReplayLog:
    import pyarrow.parquet as pq

    table = pq.read_table(p)
    raw = (table.schema.metadata or {}).get(b"ctr_teleop")
    if raw is None:
        raise ReplayError(f"{p.name}: a Parquet file without ctr-teleop's metadata")
    return _table_log(table, json.loads(raw))


def _read_csv(p: Path) -> ReplayLog:
    meta, names, rows = logschema.read_csv(p.read_bytes())
    if "tubes" not in meta:
        raise ReplayError(f"{p.name}: a CSV file without the tubes in its metadata lines")
    flat = {nm: rows[:, i] for i, nm in enumerate(names)}
    return ReplayLog(meta, len(meta["tubes"]), _from_flat(flat, meta), None)


def _read_json(p: Path) -> ReplayLog:
    doc = json.loads(p.read_bytes())
    meta, data = doc["metadata"], doc["data"]
    flat = {
        k: np.array([np.nan if v is None else v for v in vals], dtype=np.float64)
        for k, vals in data.items()
        if k not in ("preset", "trajectory")
    }
    pre = [str(v) for v in data["preset"]] if "preset" in data else None
    return ReplayLog(meta, len(meta["tubes"]), _from_flat(flat, meta), pre)


def _read_mcap(p: Path) -> ReplayLog:
    """An MCAP export (app/live/mcapfile.py): its ``/log/step`` messages, one per recorded step.  The errors are
    derived from the target and the tips; α and β are re-solved by the snapshot."""
    from mcap.reader import make_reader

    from .mcapfile import STEP_SCHEMA, payload_dtype, step_channel

    with open(p, "rb") as f:
        reader = make_reader(f)
        meta = None
        for m in reader.iter_metadata():
            if m.name == "ctr_teleop":
                meta = json.loads(m.metadata["session"])
        if meta is None:
            raise ReplayError(f"{p.name}: an MCAP file without ctr-teleop's metadata")
        n = len(meta["tubes"])
        ch = step_channel(n)
        dt = payload_dtype(ch)
        payloads, times, events, text = [], [], [], None
        for schema, channel, message in reader.iter_messages():
            if schema is not None and schema.name == STEP_SCHEMA:
                payloads.append(message.data[: dt.itemsize])
                times.append(message.log_time)
                text = schema.data.decode()
            elif channel.topic == "/events":
                events.append(json.loads(message.data))
    if payloads and text != ch["text"]:
        raise ReplayError(f"{p.name}: its {STEP_SCHEMA} is not this version's (re-export it from the session folder)")
    rec = np.frombuffer(b"".join(payloads), dt)
    flat = {"time": rec["t"].astype(np.float64), "wall_time": np.asarray(times, dtype=np.float64) * 1e-9}
    for i, nm in enumerate(ch["floats"]):
        flat[nm] = rec["f"][:, i].astype(np.float64)
    for i, nm in enumerate(ch["bools"]):
        flat[nm] = rec["b"][:, i].astype(np.float64)
    for which in ("model", "physical"):
        d = np.column_stack([flat["target_" + a] - flat[f"tip_{which}_{a}"] for a in "xyz"]) if len(rec) else None
        flat[f"error_{which}"] = np.linalg.norm(d, axis=1) if d is not None else np.zeros(0)
    return ReplayLog(meta, n, _from_flat(flat, meta), None, events)


# ---------------------------------------------------------------------------------------------- the session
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


class ReplayIn(BaseModel):
    """What PUT /api/replay may set: the replay time [s], playing or paused, the speed."""

    model_config = ConfigDict(extra="forbid", strict=True)
    time_s: float | None = Field(default=None, allow_inf_nan=False)
    playing: bool | None = None
    speed: Literal[0.25, 0.5, 1.0, 2.0, 4.0] | None = None


def replay_api(session: ReplaySession, viewer_url: str, access):
    """The replay's API: /api/health, /api/state (the step on show) and /api/replay (GET; PUT time_s, playing,
    speed)."""
    from fastapi import FastAPI, Request
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import JSONResponse

    from .api import AccessGuard, state_json

    api = FastAPI(title="ctr-teleop replay", docs_url=None, redoc_url=None)

    @api.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError):
        return JSONResponse(status_code=422, content={"detail": [e.get("msg", "") for e in exc.errors()]})

    @api.exception_handler(ValueError)
    async def _refused(request: Request, exc: ValueError):
        return JSONResponse(status_code=422, content={"detail": str(exc)})

    @api.get("/api/health")
    def health():
        return {"status": "ok", "replay": True, "viewer_url": viewer_url, "running": True}

    @api.get("/api/state")
    def state():
        return {**state_json(session), "replay": session.state()}

    @api.get("/api/replay")
    def get_replay():
        return session.state()

    @api.put("/api/replay")
    def put_replay(r: ReplayIn):
        if r.speed is not None:
            session.set_speed(r.speed)
        if r.time_s is not None:
            session.seek(r.time_s)
        if r.playing is not None:
            session.set_playing(r.playing)
        return session.state()

    @api.api_route("/api/{rest:path}", methods=["POST", "PUT", "PATCH", "DELETE"], include_in_schema=False)
    def read_only(rest: str):
        """Every command of the live API (target, mode, gains, load, …): a replay changes nothing, and says so."""
        return JSONResponse(
            status_code=405,
            content={
                "detail": f"this server replays the recording {session.name}: it is read-only, so /api/{rest} "
                "is refused; PUT /api/replay sets the replay time, play/pause and speed",
                "replay": True,
            },
        )

    api.add_middleware(AccessGuard, access=access)
    return api


class ReplayApp:
    """A replay served like the live app: the viewer on ``port``, the replay API on ``api_port`` (0: free)."""

    def __init__(self, path, host: str = "127.0.0.1", port: int = 8080, api_port: int = 8000, token=None):
        from .access import Access
        from .server import ApiServer, StartError, free_port, port_free
        from .viewer import Viewer

        port = port or free_port(host)
        api_port = api_port or free_port(host)
        for p, what, flag in ((port, "3D view", "--port"), (api_port, "API", "--api-port")):
            if not port_free(host, p):
                raise StartError(f"port {p} on {host} ({what}) is in use; choose another with {flag}")
        self.session = ReplaySession(read_log(path), Path(path).name)
        self.access = Access.for_host(host, [port, api_port], token)
        self.viewer = Viewer(self.session, host, port, access=self.access, api_port=api_port)
        self.port, self.api_port, self.host = self.viewer.port, api_port, host
        self.viewer_url = self.access.url(self.port)
        self.api_url = self.access.url(api_port)
        self._api = ApiServer(replay_api(self.session, self.viewer_url, self.access), host, api_port, "ctr-replay-api")

    def start(self) -> ReplayApp:
        from .server import StartError

        self.viewer.start()
        if not self._api.start():  # said, as the live app says it (it went on silently before)
            self.stop()
            raise StartError(f"the replay API could not start on {self.host}:{self.api_port} (port in use?)")
        return self

    def stop(self) -> None:
        self._api.stop()
        self.viewer.stop()


def serve_replay(path, host: str, port: int, api_port: int, token=None) -> int:
    """``ctr-teleop replay FILE``: serve until Ctrl-C."""
    import signal

    quit_ = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: quit_.set())
    app = ReplayApp(path, host, port, api_port, token).start()
    s = app.session
    print(
        f"ctr-teleop: replaying {s.name}: {len(s.rlog)} steps, {s.duration:.2f} s of the {s.preset} robot", flush=True
    )
    print(f"  3D view : {app.viewer_url}", flush=True)
    print(f"  API     : {app.api_url}api/replay (GET; PUT time_s, playing, speed)", flush=True)
    try:
        quit_.wait()
    finally:
        app.stop()
    return 0
