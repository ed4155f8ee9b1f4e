"""What the API port answers while the kernels compile (app/live/control/kernels.py): "starting", never "ok"."""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.responses import HTMLResponse, JSONResponse

from app.live.api.access import AccessGuard
from app.live.control.kernels import Kernels
from ctr_core import __version__


def starting_api(kernels: Kernels, access, viewer_url: str | None) -> FastAPI:
    """What the API port answers while the kernels compile: /api/health "starting" with the progress, a landing
    page that says so, and 503 with Retry-After for everything else (nothing is accepted and queued)."""
    api = FastAPI(title="ctr-teleop (starting)", version=__version__, docs_url=None, redoc_url=None, openapi_url=None)
    api.add_middleware(AccessGuard, access=access)

    def health_body():
        k = kernels.progress()
        reasons = [kernels.error] if kernels.error else [k["text"]]
        return {
            "status": "starting",
            "reasons": reasons,
            "version": __version__,
            "viewer_url": viewer_url,
            "running": False,
            "time_s": None,
            "kernels": k,
            "loop": None,
        }

    @api.get("/api/health")
    def health():
        return health_body()

    @api.get("/")
    def index():
        k = kernels.progress()
        return HTMLResponse(
            "<!doctype html><meta charset=utf-8><meta http-equiv=refresh content=2><title>ctr-teleop: starting"
            f"</title><body style='font-family:sans-serif'><h1>ctr-teleop is starting</h1><p>{k['text']}</p>"
            f"<p>The 3D view: <a href='{viewer_url}'>{viewer_url}</a>. This page reloads itself.</p>"
        )

    @api.api_route("/{path:path}", methods=["GET", "POST", "PUT", "DELETE", "PATCH"])
    def starting(path: str):
        k = kernels.progress()
        return JSONResponse(
            status_code=503,
            content={"detail": f"the server is starting: {k['text']}; nothing was applied", "kernels": k},
            headers={"Retry-After": "2"},
        )

    return api
