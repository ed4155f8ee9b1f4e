"""FastAPI service for scripting a Session (same process as the viewer, its own port).  mm and degrees at this
edge where the field name says so; the Session is SI.  OpenAPI docs at /docs.
"""

from __future__ import annotations

import asyncio
import math
import threading
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from fastapi import FastAPI, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse, Response, StreamingResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, create_model
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from ctr_core import __version__, presets, tubefile
from ctr_core.controller import GAIN_LABELS, GAIN_RANGES
from ctr_core.controller.priority import HOLD_NAMES
from ctr_core.logschema import strict_json
from ctr_core.snapcheck import snap_check
from ctr_core.tubes import TUBE_RANGES

from . import export
from .access import COOKIE, MAX_BODY, Access
from .commands import LIVE_DT, TARGET_LIMIT
from .pool import Busy
from .session import GAIN_NAMES, Session

STATIC = Path(__file__).resolve().parents[2] / "static"
EXPORTS_AT_ONCE = 2  # exports made at the same time; one more is a 429
LATE_SHARE = 0.01  # health is "degraded" while more of the last 10 s's control periods than this were late


_BOX_MM = TARGET_LIMIT * 1e3


def _coordinate():
    return Field(allow_inf_nan=False, ge=-_BOX_MM, le=_BOX_MM, description=f"mm, within ±{_BOX_MM:g}")


class Target(BaseModel):
    """Tip target in the base frame [mm]; any point in the box is accepted, reachable or not (``reachable``)."""

    model_config = ConfigDict(extra="forbid", strict=True)
    x: float = _coordinate()
    y: float = _coordinate()
    z: float = _coordinate()


def _step(what: str):
    return Field(default=0.0, allow_inf_nan=False, ge=-50.0, le=50.0, description=f"{what} (mm), within ±50")


class Nudge(BaseModel):
    """Move the target by this much from where it is (keyboard teleoperation)."""

    model_config = ConfigDict(extra="forbid", strict=True)
    dx_mm: float = _step("x step")
    dy_mm: float = _step("y step")
    dz_mm: float = _step("z step")


class Load(BaseModel):
    """A load on the physical robot: a force (N, base frame), or a mass (g) hung under gravity along a base axis,
    not both, on the tip or a distance back from it along the inner tube.  Zero removes it."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={  # a force and a mass at once is refused (null counts as not given)
            "not": {
                "required": ["force_n", "mass_g"],
                "properties": {"force_n": {"type": "array"}, "mass_g": {"type": "number"}},
            }
        },
    )
    force_n: list[Annotated[float, Field(ge=-5.0, le=5.0, allow_inf_nan=False)]] | None = Field(
        default=None, min_length=3, max_length=3, description="force on the tip (N), base frame, each within ±5 N"
    )
    mass_g: float | None = Field(default=None, allow_inf_nan=False, ge=0.0, le=500.0, description="mass (g)")
    gravity: Literal["-x", "+x", "-y", "+y", "-z", "+z"] = Field(
        default="-y", description="the base axis gravity pulls along (the paper's §4.2 set-up: base y vertical)"
    )
    at_mm_from_tip: float = Field(
        default=0.0,
        ge=0.0,
        le=50.0,
        allow_inf_nan=False,
        description="where the load acts (mm of arc length back from the tip along the inner tube; the paper's "
        "§4.2 mass hung about 4 mm from the tip); past the exposed length it acts at the plate",
    )


class Mode(BaseModel):
    """Any subset of the controller modes."""

    model_config = ConfigDict(extra="forbid", strict=True)
    stability_aware: bool | None = None
    compliance: Literal["off", "max", "min"] | None = None
    threshold: float | None = Field(
        default=None, allow_inf_nan=False, ge=GAIN_RANGES["threshold"][0], le=GAIN_RANGES["threshold"][1]
    )
    auto_resync: bool | None = Field(
        default=None, description="after each snap, the model takes the physical robot's state (tip sensing)"
    )
    priority: Literal["tracking", "weighted"] | None = Field(
        default=None,
        description="how σ_C tuning meets tracking: 'tracking' first (σ_C tuned in the redundant directions, the "
        "tip held on the target; the default) or 'weighted' (the paper's eq 6, compliance weighed against tracking)",
    )


def _gain_field(name: str):
    lo, hi = GAIN_RANGES[name]
    return (
        float | None,
        Field(
            default=None,
            allow_inf_nan=False,
            ge=lo,
            le=hi,
            description=f"{GAIN_LABELS[name]}; valid range [{lo:g}, {hi:g}]",
        ),
    )


# Any subset of the Table 1 gains (SI), each within its valid range: built from the gain table.
GainsIn = create_model(
    "GainsIn",
    __config__=ConfigDict(extra="forbid", strict=True),
    __doc__="Any subset of the Table 1 gains (SI), each within its valid range.",
    **{name: _gain_field(name) for name in GAIN_NAMES},
    dt=(
        float | None,
        Field(
            default=None,
            allow_inf_nan=False,
            ge=LIVE_DT[0],
            le=LIVE_DT[1],
            description=f"control period [s], in [{LIVE_DT[0]:g}, {LIVE_DT[1]:g}] (0.001: 1 kHz, the haptic rate)",
        ),
    ),
)


def _mm(default: float, lo: float, hi: float, what: str):
    return Field(default=default, allow_inf_nan=False, ge=lo, le=hi, description=f"{what}, in [{lo:g}, {hi:g}]")


class TrajectoryIn(BaseModel):
    """Start playback: kind 'torus' (mm, s) or 'regulation' (point in mm, s); or kind 'none' to stop.  The
    ranges keep every schema-valid trajectory inside the box of accepted targets."""

    model_config = ConfigDict(extra="forbid", strict=True)
    kind: Literal["torus", "regulation", "none"]
    major_radius_mm: float = _mm(15.0, 0.0, 0.5 * _BOX_MM, "torus R (mm)")
    minor_radius_mm: float = _mm(3.0, 0.0, 0.4 * _BOX_MM, "torus r (mm)")
    turns: float = _mm(5.0, 0.0, 1000.0, "helix turns N_T")
    z_offset_mm: float = _mm(55.0, -0.5 * _BOX_MM, 0.5 * _BOX_MM, "torus z_off (mm)")
    duration_s: float = Field(default=10.0, allow_inf_nan=False, gt=0.0, le=3600.0, description="s, in (0, 3600]")
    point_mm: list[Annotated[float, _coordinate()]] | None = Field(
        default=None, min_length=3, max_length=3, description="regulation point [x, y, z] (mm); default the target"
    )


PresetName = Literal[tuple(presets.names())]  # type: ignore[valid-type]


class PresetIn(BaseModel):
    """One of the shipped tube sets."""

    model_config = ConfigDict(extra="forbid", strict=True)
    preset: PresetName


class FieldError(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class Refusal(BaseModel):
    """Why a request was refused and nothing changed: a message, or (malformed body) one entry per bad field."""

    detail: str | list[FieldError]


ERRORS = {
    400: {"model": Refusal, "description": "Host header not served (DNS rebinding protection)"},
    401: {"model": Refusal, "description": "token missing (servers bound beyond loopback)"},
    403: {"model": Refusal, "description": "cross-site request (Origin / Sec-Fetch-Site not this server's)"},
    413: {"model": Refusal, "description": f"body larger than {MAX_BODY} bytes"},
    422: {"model": Refusal, "description": "invalid value or malformed body; nothing was changed"},
    503: {"model": Refusal, "description": "the control loop did not take the command in time"},
}


class AccessGuard:
    """ASGI middleware: :class:`app.live.access.Access` checks on every request, and a body limit answered with
    413 before the body is read (or as soon as a body without Content-Length passes the limit)."""

    def __init__(self, app, access: Access, limit: int = MAX_BODY):
        self.app = app
        self.access = access
        self.limit = limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        query = scope.get("query_string", b"").decode("latin-1")
        bad = self.access.refusal(scope["method"], headers, query, scope.get("path", ""))
        length = headers.get("content-length")
        if bad is None and length is not None:
            if not length.isdigit():
                bad = (400, "Content-Length is not a number")
            elif int(length) > self.limit:
                bad = (413, f"request body of {length} bytes refused: the limit is {self.limit} bytes")
        if bad is None and length is None and scope["method"] in ("POST", "PUT", "PATCH"):
            body, more, size = [], True, 0
            while more:
                msg = await receive()
                if msg["type"] == "http.disconnect":
                    return
                chunk = msg.get("body", b"")
                size += len(chunk)
                if size > self.limit:
                    bad = (413, f"request body over the limit of {self.limit} bytes refused")
                    break
                body.append(chunk)
                more = msg.get("more_body", False)
            if bad is None:
                data = b"".join(body)
                sent = False

                async def replay():
                    nonlocal sent
                    if not sent:
                        sent = True
                        return {"type": "http.request", "body": data, "more_body": False}
                    return await receive()

                return await self.app(scope, replay, send)
        if bad is not None:
            status, why = bad
            return await JSONResponse({"detail": why}, status_code=status)(scope, receive, send)
        return await self.app(scope, receive, send)


def _f(x: float):
    return None if not math.isfinite(x) else float(x)


def state_json(session: Session) -> dict:
    """The state as strict JSON: every non-finite number is null (the loop's statistics have NaN until it has
    steps, e.g. the control process's first quarter second; JSON cannot hold NaN)."""
    return strict_json(_state(session))


def _state(session: Session) -> dict:
    s = session.snapshot()
    n = s.n
    return {
        "time_s": s.time_s,
        "step": s.step,
        "preset": s.preset,
        "q": {"psi_deg": np.degrees(s.q_model[:n]).tolist(), "r_mm": (s.q_model[n:] * 1e3).tolist()},
        "q_physical": {"psi_deg": np.degrees(s.q_physical[:n]).tolist(), "r_mm": (s.q_physical[n:] * 1e3).tolist()},
        "alpha_deg": np.degrees(s.alpha).tolist(),
        "beta_mm": (s.beta * 1e3).tolist(),
        "target_mm": (s.target * 1e3).tolist(),
        "tip_mm": (s.tip_physical * 1e3).tolist(),
        "model_tip_mm": (s.tip_model * 1e3).tolist(),
        "error_mm": _f(s.error_physical * 1e3),
        "model_error_mm": _f(s.error_model * 1e3),
        "stability": _f(s.stability),
        "physical_stability": _f(s.stability_physical),
        "sigma_c_mm_per_n": _f(s.sigma_c * 1e3),
        "phi_s": {"rotation": _f(s.phi_rotation), "translation": _f(s.phi_translation)},
        "stability_aware": s.stability_aware,
        "compliance": s.compliance,
        "priority": s.priority,
        "compliance_hold": HOLD_NAMES[s.compliance_hold] if s.compliance != "off" else None,
        "threshold": s.threshold,
        "gains": {k: getattr(s.gains, k) for k in GAIN_NAMES},
        "dt_s": s.gains.dt,
        "paused": s.paused,
        "trajectory": s.trajectory,
        "coincident": s.coincident,
        "reachable": s.reachable,
        "out_of_reach_mm": s.out_of_reach * 1e3,
        "held_by": s.held_by or None,
        "snapping": s.snapping,
        "held": s.held,
        "auto_resync": s.auto_resync,
        "guard_flags": s.guard,
        "snaps": len(s.snaps),
        "snap_events": [e.to_display() for e in s.snaps],
        "loop": session.loop_stats(),
        "last_error": s.last_error,
        "failures": s.failures,
        "recent_errors": [{"time_s": t, "message": m} for t, m in list(session.errors)[-5:]],
        "log": {"path": s.log_path, "rows": s.log_rows},
        "load": _load_json(s),
        **_clearance_json(session),
    }


def _clearance_json(session) -> dict:
    c = session.clearance.state()
    return {"clearance_mm": c["clearance_mm"], "contact": c["contact"], "scene": c}


def _load_json(s) -> dict | None:
    """The tip load and what it does (mm): the exact deflection of the physical robot beside C_f·f."""
    if s.tip_force is None:
        return None
    at = s.load_at * 1e3
    if s.load_linear is None:  # just set: the next control period solves its equilibrium
        return {"force_n": s.tip_force.tolist(), "at_mm_from_tip": at, "equilibrium": None}
    out = {"force_n": s.tip_force.tolist(), "at_mm_from_tip": at, "equilibrium": s.load_ok}
    out["linear_deflection_mm"] = (s.load_linear * 1e3).tolist()
    if s.load_deflection is not None:
        out["deflection_mm"] = (s.load_deflection * 1e3).tolist()
        out["deflection_norm_mm"] = float(np.linalg.norm(s.load_deflection) * 1e3)
        out["linear_norm_mm"] = float(np.linalg.norm(s.load_linear) * 1e3)
    return out


def make_api(session: Session, viewer_url: str | None, access: Access) -> FastAPI:
    """The API of one Session; ``access`` says which hosts, origins and token the requests must carry
    (app/live/access.py, made by server.App for its two ports)."""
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

    @api.get("/docs", include_in_schema=False)
    def docs():
        return get_swagger_ui_html(
            openapi_url="/openapi.json",
            title="ctr-teleop API",
            swagger_js_url="/static/vendor/swagger-ui/swagger-ui-bundle.js",
            swagger_css_url="/static/vendor/swagger-ui/swagger-ui.css",
            swagger_favicon_url="/static/vendor/swagger-ui/favicon-32x32.png",
        )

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

    @api.exception_handler(TimeoutError)
    async def _busy(request: Request, exc: TimeoutError):
        return JSONResponse(status_code=503, content={"detail": str(exc)})

    @api.exception_handler(ValueError)
    async def _refused(request: Request, exc: ValueError):
        # the Session's setters validate everything and raise ValueError with a message; nothing was changed
        return JSONResponse(status_code=422, content={"detail": str(exc)})

    @api.get("/api/health")
    def health():
        """``status`` "ok", or "degraded" with the ``reasons`` (log not writable, control steps failing, control
        thread stopped, more than LATE_SHARE of the control periods of the last 10 s late); ``kernels``: the
        compile's progress ("ready" once every kernel is compiled); ``loop``: the periods of the last 10 s."""
        reasons = list(session.problems())
        loop = session.loop_timing()
        if loop.get("periods", 0) and loop["late_share"] > LATE_SHARE:
            reasons.append(
                f"{100 * loop['late_share']:.1f} % of the control periods in the last {loop['window_s']:g} s were "
                f"late (longer than {loop['late_threshold_ms']:.1f} ms)"
            )
        return strict_json(
            {
                "status": "degraded" if reasons else "ok",
                "reasons": reasons,
                "version": __version__,
                "viewer_url": viewer_url,
                "running": session.running,
                "time_s": session.snapshot().time_s,
                "kernels": session.kernels.progress(),
                "loop": loop,
            }
        )

    @api.get("/api/state")
    def get_state():
        return JSONResponse(state_json(session))

    @api.post("/api/target")
    def post_target(t: Target):
        session.set_target(np.array([t.x, t.y, t.z]) * 1e-3)
        return state_json(session)

    @api.post("/api/target/nudge")
    def post_nudge(d: Nudge):
        """Move the target by (dx, dy, dz) mm from wherever it is when the control thread applies it (the viewer's
        arrow and PageUp/PageDown keys send these)."""
        session.nudge_target(np.array([d.dx_mm, d.dy_mm, d.dz_mm]) * 1e-3)
        return state_json(session)

    @api.put("/api/load")
    def put_load(load: Load):
        """Hang a load on the physical robot's tip: ``force_n`` [N], or ``mass_g`` with ``gravity``.  The physical
        robot deflects to its exact loaded equilibrium (actuators held); the controller keeps the unloaded model.
        ``load`` in the state gives the deflection beside the linear C_f·f."""
        if load.force_n is not None and not all(math.isfinite(v) for v in load.force_n):
            raise ValueError("force_n must be 3 finite numbers (N)")
        session.set_load(
            force=load.force_n, mass_g=load.mass_g, gravity=load.gravity, at_from_tip=load.at_mm_from_tip * 1e-3
        )
        return state_json(session)

    @api.delete("/api/load")
    def delete_load():
        """Take the load off the tip."""
        session.set_load(force=(0.0, 0.0, 0.0))
        return state_json(session)

    @api.put("/api/mode")
    def put_mode(m: Mode):
        session.set_mode(
            stability_aware=m.stability_aware,
            compliance=m.compliance,
            threshold=m.threshold,
            auto_resync=m.auto_resync,
            priority=m.priority,
        )
        return state_json(session)

    @api.put("/api/gains")
    def put_gains(gin: GainsIn):
        changes = {k: v for k, v in gin.model_dump().items() if v is not None}
        session.set_gains(**changes)
        return state_json(session)

    @api.post("/api/trajectory")
    def post_trajectory(tr: TrajectoryIn):
        if tr.kind == "none":
            session.stop_trajectory()
        elif tr.kind == "torus":
            session.play(
                "torus",
                major_radius=tr.major_radius_mm * 1e-3,
                minor_radius=tr.minor_radius_mm * 1e-3,
                turns=tr.turns,
                z_offset=tr.z_offset_mm * 1e-3,
                duration=tr.duration_s,
            )
        else:
            # without point_mm: regulate at the present target
            point = session.snapshot().target if tr.point_mm is None else np.asarray(tr.point_mm, float) * 1e-3
            session.play("regulation", point=point, duration=tr.duration_s)
        return state_json(session)

    @api.put("/api/preset")
    def put_preset(p: PresetIn):
        session.set_preset(p.preset)
        return state_json(session)

    tube_props = {}
    for key, (field, factor, _default) in tubefile.FIELDS.items():
        lo, hi = (
            TUBE_RANGES[field][:2]
            if field in TUBE_RANGES
            else (tubefile.R_RANGE_MM[0] * 1e-3, tubefile.R_RANGE_MM[1] * 1e-3)
        )
        tube_props[key] = {"type": "number", "minimum": lo / factor, "maximum": hi / factor}
    # each field's own range is in the schema; what JSON Schema cannot say (ID < OD, the tubes nest, L_s ≤ L,
    # r_min ≤ r_max, the tubes can give the exposed lengths) is checked by ctr_core/tubefile.py: a 422 naming it
    tube_file_schema = {
        "type": "object",
        "required": ["name", "tube"],
        "additionalProperties": False,
        "properties": {
            "name": {"type": "string", "minLength": 1, "maxLength": 80},
            "tube": {
                "type": "array",
                "minItems": tubefile.MIN_TUBES,
                "maxItems": tubefile.MAX_TUBES,
                "items": {
                    "type": "object",
                    "additionalProperties": False,
                    "required": [k for k, (_f, _x, d) in tubefile.FIELDS.items() if d is None],
                    "properties": tube_props,
                },
            },
        },
    }

    tube_file_body = {  # PUT /api/robot and POST /api/robot/check take a tube file as JSON or TOML
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": tube_file_schema},
                "application/toml": {"schema": {"type": "string"}},
            },
        }
    }

    async def tube_file_text(request: Request) -> tuple[str, str]:
        """(the body's text, "toml" or "json" by its Content-Type)."""
        body = (await request.body()).decode("utf-8", "replace")
        return body, "toml" if "toml" in request.headers.get("content-type", "") else "json"

    @api.get("/api/robot", responses={200: {"content": {"application/json": {"schema": tube_file_schema}}}})
    def get_robot() -> dict:
        """The robot being driven, as a tube file (JSON form; ctr_core/tubefile.py)."""
        s = session.snapshot()
        return tubefile.to_dict(presets.get(s.preset), presets.limits(s.preset))

    @api.put(
        "/api/robot",
        openapi_extra=tube_file_body,
    )
    async def put_robot(request: Request):
        """Drive your own robot: a tube file's content (JSON, or TOML with ``Content-Type: application/toml``).
        The robot restarts at home; the session log goes on (a ``preset`` event with the tube set).  A bad file is
        a 422 whose message names the tube and the field."""
        body, fmt = await tube_file_text(request)
        # a ValueError → 422 with the message (the _refused handler), recorded as an event by the Session
        await run_in_threadpool(
            lambda: session.apply_robot(body, fmt, new_log=False, source="PUT /api/robot", name="the tube file")
        )
        return state_json(session)

    @api.post(
        "/api/robot/check",
        openapi_extra=tube_file_body,
    )
    async def check_robot(request: Request):
        """Check a tube file without applying it: valid or not (422 naming the tube and the field), and whether
        the set can snap in its joint range (ctr_core/snapcheck.py: min S over relative angles and exposed
        lengths; for two tubes the closed-form critical length), lengths in mm."""
        body, fmt = await tube_file_text(request)
        tubes, limits = tubefile.parse(body, fmt, "the tube file")
        if tubes.n < 2:
            return {"valid": True, "tubes": tubes.n, "can_snap": False, "summary": "one tube cannot snap"}
        c = await asyncio.wrap_future(session.pool.submit("a tube-set check", snap_check, tubes, limits))

        def at(a):
            return {
                "r_mm": (a.r * 1e3).tolist(),
                "min_stability": a.min_stability,
                "angles_deg": np.degrees(a.angles_at_min).tolist(),
                "unstable_fraction": a.unstable_fraction,
                "two_tube": None
                if a.two_tube is None
                else {
                    (k[:-2] + "_mm" if k.endswith("_m") else k): (v * 1e3 if k.endswith("_m") else v)
                    for k, v in a.two_tube.items()
                },  # fmt: skip
            }

        return {
            "valid": True,
            "tubes": tubes.n,
            "can_snap": c.can_snap,
            "exposed_lengths_checked": c.r_checked,
            "lowest": at(c.worst),
            "longest": at(c.longest),
            "summary": c.summary(),
        }

    @api.post("/api/pause")
    def post_pause(paused: Literal["true", "false"] = Query("true")):
        paused = paused == "true"
        session.pause(paused)
        return state_json(session)

    @api.post("/api/reset")
    def post_reset():
        session.reset()
        return state_json(session)

    @api.post("/api/resync")
    def post_resync():
        """The model takes the physical robot's measured state (after a snap), so tracking resumes."""
        session.resync()
        return state_json(session)

    @api.post("/api/home")
    def post_home():
        session.home()
        return state_json(session)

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

    @api.get("/api/log.csv", response_class=StreamingResponse, responses=_file("text/csv", "the log as CSV"))
    def log_csv():
        """Every recorded step of the session as CSV: ``# key: <json>`` metadata lines (``units``: every column's
        unit), the header, one row per step (app/live/export.py)."""
        return _download(lambda: export.iter_csv(session.log), "text/csv", "csv")

    @api.get(
        "/api/log.json",
        response_class=StreamingResponse,
        responses={200: {"content": {"application/json": {"schema": {"type": "object"}}}, "description": "the log"}},
    )
    def log_json():
        """``{"metadata", "columns", "rows", "data": {column: [values]}}`` of every recorded step (columnar; NaN
        as null)."""
        return _download(lambda: export.iter_json(session.log), "application/json", "json")

    @api.get(
        "/api/log.parquet",
        response_class=Response,
        responses=_file("application/vnd.apache.parquet", "the log as one Parquet file"),
    )
    def log_parquet():
        """Every recorded step as one Parquet file (the session's metadata under the schema key ``ctr_teleop``)."""
        return _download(lambda: export.parquet_bytes(session.log), "application/vnd.apache.parquet", "parquet")

    @api.get("/api/log.mcap", response_class=Response, responses=_file("application/octet-stream", "MCAP file"))
    def log_mcap():
        """The session as MCAP, opened by Foxglove as the 3D robot (/robot, /tf, /joint_states, /stability,
        /compliance at 10 Hz), every step on the ROS 2 channels /log/joint_states, /log/tip, /log/stability, and
        /events; log time = the wall clock of each step (app/live/mcapfile.py)."""
        return _download(lambda: export.mcap_bytes(session.log), "application/octet-stream", "mcap")

    @api.get(
        "/api/events.json",
        response_class=Response,
        responses={200: {"content": {"application/json": {"schema": {"type": "object"}}}, "description": "events"}},
    )
    def events_json():
        """``{"session", "events": [...]}``: every event of the session (commands applied or refused, snaps,
        re-syncs, preset changes; SI units, ``time_s`` simulation time), as a file download."""
        return _download(lambda: export.events_json(session.log), "application/json", "events.json")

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

    api.mount("/static", StaticFiles(directory=STATIC), name="static")
    return api
