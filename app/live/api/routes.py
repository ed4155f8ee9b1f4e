"""FastAPI service for scripting a Session (its own port): make_api joins one router per resource (commands.py,
robot.py, exports.py), the health and state, the error answers and the pages.  mm and degrees at this edge where the
field name says so; the Session is SI.  OpenAPI docs at /docs.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.live.api import commands, exports, robot
from app.live.api.access import COOKIE, Access, AccessGuard
from app.live.api.exporting import ExportFailed
from app.live.api.models import ERRORS
from app.live.api.state import health_router
from app.live.control.pool import Busy
from app.live.control.session import Session
from ctr_core import __version__

STATIC = Path(__file__).resolve().parents[3] / "static"


def make_api(session: Session, viewer_url: str | None, access: Access) -> FastAPI:
    """The API of one Session; ``access`` says which hosts, origins and token the requests must carry
    (app/live/api/access.py, made by server.App for its two ports)."""
    api = FastAPI(
        title="ctr-teleop",
        version=__version__,
        description="Scripting interface of the ctr-teleop simulator: one concentric tube robot under "
        "stability- and compliance-aware WDLS control (Anderson et al., IJRR 2024).  Requests that change state "
        "are refused from other web sites (Origin checks); servers bound beyond loopback ask for the token they "
        "print at start (Authorization: Bearer).",
        responses=ERRORS,
        docs_url=None,  # served below from static/vendor: the docs work without internet
        redoc_url=None,
    )
    # the viewer's page (another port, so another origin) sends the keyboard's nudges: let it, and only it, read
    # the answers; AccessGuard, outside, still checks Host, Origin and token first
    api.add_middleware(
        CORSMiddleware,
        allow_origins=sorted(access.origins),
        allow_methods=["GET", "POST"],
        allow_headers=["content-type", "authorization"],
        allow_credentials=True,
    )
    api.add_middleware(AccessGuard, access=access)
    _handle_errors(api, session)

    api.include_router(health_router(session, viewer_url))
    for room in (commands, robot, exports):
        api.include_router(room.router(session))

    _pages(api, viewer_url, access)
    api.mount("/static", StaticFiles(directory=STATIC), name="static")
    return api


def _handle_errors(api: FastAPI, session: Session) -> None:
    """Every refusal as a JSON answer with its reason; nothing was changed."""

    @api.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError):
        # FastAPI's default echoes the input, which cannot be JSON when it is NaN/inf: keep only what and where
        errors = [
            {"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")} for e in exc.errors()
        ]
        session.refused(f"{request.method} {request.url.path}", "invalid request", errors=errors)
        return JSONResponse(status_code=422, content={"detail": errors})

    @api.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        # Starlette answers a method a path does not take with the Allow of the first route of that path only;
        # list every method the path takes (GET and PUT /api/robot are two routes)
        headers = dict(getattr(exc, "headers", None) or {})
        if exc.status_code == 405:
            methods = set()
            for route in api.routes:
                if getattr(route, "path", None) == request.url.path:
                    methods |= set(getattr(route, "methods", None) or ())
            if methods:
                headers["Allow"] = ", ".join(sorted(methods))
        return JSONResponse(status_code=exc.status_code, content={"detail": exc.detail}, headers=headers)

    @api.exception_handler(Busy)
    async def _full(request: Request, exc: Busy):
        return JSONResponse(
            status_code=429, content={"detail": str(exc)}, headers={"Retry-After": str(exc.retry_after)}
        )

    @api.exception_handler(ExportFailed)
    async def _export_failed(request: Request, exc: ExportFailed):
        return JSONResponse(status_code=500, content={"detail": str(exc)})

    @api.exception_handler(TimeoutError)
    async def _busy(request: Request, exc: TimeoutError):
        return JSONResponse(status_code=503, content={"detail": str(exc)})

    @api.exception_handler(ValueError)
    async def _refused(request: Request, exc: ValueError):
        # the Session's setters validate everything and raise ValueError with a message; nothing was changed
        return JSONResponse(status_code=422, content={"detail": str(exc)})


def _pages(api: FastAPI, viewer_url: str | None, access: Access) -> None:
    """The landing page, /view (the token cookie, then the 3D view) and the offline API docs."""

    @api.get("/docs", include_in_schema=False)
    def docs():
        return get_swagger_ui_html(
            openapi_url="/openapi.json",
            title="ctr-teleop API",
            swagger_js_url="/static/vendor/swagger-ui/swagger-ui-bundle.js",
            swagger_css_url="/static/vendor/swagger-ui/swagger-ui.css",
            swagger_favicon_url="/static/vendor/swagger-ui/favicon-32x32.png",
        )

    def _with_cookie(response: Response, request: Request) -> Response:
        token = request.query_params.get("token")
        if access.token is not None and token is not None and access.has_token({}, f"token={token}"):
            response.set_cookie(COOKIE, token, httponly=True, samesite="strict")
        return response

    @api.get("/", include_in_schema=False)
    def index(request: Request):
        return _with_cookie(FileResponse(STATIC / "index.html", media_type="text/html"), request)

    @api.get("/view", include_in_schema=False)
    def view(request: Request):
        """Sets the token cookie (when asked for) and sends the browser on to the 3D view."""
        return _with_cookie(RedirectResponse(viewer_url or "/", status_code=303), request)
