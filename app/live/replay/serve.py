"""``ctr-teleop replay FILE`` served like the live app: the viewer on one port, a read-only API on the other."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from app.live.replay.reading import read_log
from app.live.replay.session import ReplaySession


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

    from app.live.api.access import AccessGuard
    from app.live.api.state import state_json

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
        from app.live.api.access import Access
        from app.live.server import ApiServer
        from app.live.view.viewer import Viewer
        from app.startcheck import check_ports, free_port, server_ports

        port = port or free_port(host)
        api_port = api_port or free_port(host)
        check_ports(host, server_ports(port, api_port))
        self.session = ReplaySession(read_log(path), Path(path).name)
        self.access = Access.for_host(host, [port, api_port], token)
        self.viewer = Viewer(self.session, host, port, access=self.access, api_port=api_port)
        self.port, self.api_port, self.host = self.viewer.port, api_port, host
        self.viewer_url = self.access.url(self.port)
        self.api_url = self.access.url(api_port)
        self._api = ApiServer(replay_api(self.session, self.viewer_url, self.access), host, api_port, "ctr-replay-api")

    def start(self) -> ReplayApp:
        from app.startcheck import StartError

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
