"""The exports of the session log: CSV, JSON and Parquet (app/live/control/formats.py), MCAP
(app/live/foxglove/mcapfile.py) and the events, at most ``EXPORTS_AT_ONCE`` made at once (one more is a 429).
The four log exports are made in a process of their own and streamed from it (app/live/api/exporting.py):
the server's heap never holds their pieces.
"""

from __future__ import annotations

import threading

from fastapi import APIRouter
from fastapi.responses import Response, StreamingResponse

from app.live.api.exporting import export
from app.live.control import formats
from app.live.control.pool import Busy
from app.live.control.session import Session

EXPORTS_AT_ONCE = 2  # exports made at the same time; one more is a 429


def router(session: Session) -> APIRouter:
    r = APIRouter()

    exports = threading.BoundedSemaphore(EXPORTS_AT_ONCE)

    def _download(make, media: str, ext: str):
        """``make()``: the file's bytes or an iterator of them; at most EXPORTS_AT_ONCE are made at once (more is a
        429 with Retry-After: the server's other work never waits behind a queue of exports)."""
        if not exports.acquire(blocking=False):
            raise Busy(f"an export ({ext})")
        name = f"ctr-teleop-{session.log.path.name}{'-' if ext == 'events.json' else '.'}{ext}"
        headers = {"Content-Disposition": f'attachment; filename="{name}"'}
        try:
            body = make()
        except BaseException:
            exports.release()
            raise
        if isinstance(body, bytes):
            exports.release()
            return Response(body, media_type=media, headers=headers)

        def stream():
            try:
                yield from body
            finally:
                exports.release()

        return StreamingResponse(stream(), media_type=media, headers=headers)

    def _file(media: str, what: str) -> dict:
        return {200: {"content": {media: {"schema": {"type": "string", "format": "binary"}}}, "description": what}}

    @r.get("/api/log.csv", response_class=StreamingResponse, responses=_file("text/csv", "the log as CSV"))
    def log_csv():
        """Every recorded step of the session as CSV: ``# key: <json>`` metadata lines (``units``: every column's
        unit), the header, one row per step (app/live/control/formats.py)."""
        return _download(lambda: export("csv", session.log), "text/csv", "csv")

    @r.get(
        "/api/log.json",
        response_class=StreamingResponse,
        responses={200: {"content": {"application/json": {"schema": {"type": "object"}}}, "description": "the log"}},
    )
    def log_json():
        """``{"metadata", "columns", "rows", "data": {column: [values]}}`` of every recorded step (columnar; NaN
        as null)."""
        return _download(lambda: export("json", session.log), "application/json", "json")

    @r.get(
        "/api/log.parquet",
        response_class=Response,
        responses=_file("application/vnd.apache.parquet", "the log as one Parquet file"),
    )
    def log_parquet():
        """Every recorded step as one Parquet file (the session's metadata under the schema key ``ctr_teleop``)."""
        return _download(lambda: export("parquet", session.log), "application/vnd.apache.parquet", "parquet")

    @r.get("/api/log.mcap", response_class=Response, responses=_file("application/octet-stream", "MCAP file"))
    def log_mcap():
        """The session as MCAP, opened by Foxglove as the 3D robot (/robot, /tf, /joint_states, /stability,
        /compliance at 10 Hz of simulation time), every step on the ROS 2 channel /log/step, and /events; log
        time = the wall clock of each step (app/live/foxglove/mcapfile.py)."""
        return _download(lambda: export("mcap", session.log), "application/octet-stream", "mcap")

    @r.get(
        "/api/events.json",
        response_class=Response,
        responses={200: {"content": {"application/json": {"schema": {"type": "object"}}}, "description": "events"}},
    )
    def events_json():
        """``{"session", "events": [...]}``: every event of the session (commands applied or refused, snaps,
        re-syncs, preset changes; SI units, ``time_s`` simulation time), as a file download."""
        return _download(lambda: formats.events_json(session.log), "application/json", "events.json")

    return r
