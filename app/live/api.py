"""FastAPI service for scripting a Session (same process as the viewer, its own port).  mm and degrees at this
edge where the field name says so; the Session is SI.  OpenAPI docs at /docs.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import numpy as np
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, create_model

from ctr_core import __version__
from ctr_core.controller import GAIN_LABELS, GAIN_RANGES

from .session import GAIN_NAMES, Session

STATIC = Path(__file__).resolve().parents[2] / "static"


class Target(BaseModel):
    """Tip target in the base frame [mm]."""

    model_config = ConfigDict(extra="forbid")
    x: float = Field(allow_inf_nan=False)
    y: float = Field(allow_inf_nan=False)
    z: float = Field(allow_inf_nan=False)


class Mode(BaseModel):
    """Any subset of the controller modes."""

    model_config = ConfigDict(extra="forbid")
    stability_aware: bool | None = None
    compliance: Literal["off", "max", "min"] | None = None
    threshold: float | None = Field(
        default=None, allow_inf_nan=False, ge=GAIN_RANGES["threshold"][0], le=GAIN_RANGES["threshold"][1]
    )
    auto_resync: bool | None = Field(
        default=None, description="after each snap, the model takes the physical robot's state (tip sensing)"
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
    __config__=ConfigDict(extra="forbid"),
    __doc__="Any subset of the Table 1 gains (SI), each within its valid range.",
    **{name: _gain_field(name) for name in GAIN_NAMES},
)


class TrajectoryIn(BaseModel):
    """Start playback: kind 'torus' (mm, s) or 'regulation' (point in mm, s); or kind 'none' to stop."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["torus", "regulation", "none"]
    major_radius_mm: float = Field(default=15.0, allow_inf_nan=False)
    minor_radius_mm: float = Field(default=3.0, allow_inf_nan=False)
    turns: float = Field(default=5.0, allow_inf_nan=False)
    z_offset_mm: float = Field(default=55.0, allow_inf_nan=False)
    duration_s: float = Field(default=10.0, allow_inf_nan=False)
    point_mm: tuple[float, float, float] | None = None


class PresetIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    preset: str


def _f(x: float):
    return None if not math.isfinite(x) else float(x)


def state_json(session: Session) -> dict:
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
        "threshold": s.threshold,
        "gains": {k: getattr(s.gains, k) for k in GAIN_NAMES},
        "paused": s.paused,
        "trajectory": s.trajectory,
        "coincident": s.coincident,
        "reachable": s.reachable,
        "out_of_reach_mm": s.out_of_reach * 1e3,
        "snapping": s.snapping,
        "held": s.held,
        "auto_resync": s.auto_resync,
        "guard_flags": s.guard,
        "snaps": len(s.snaps),
        "snap_events": [e.to_dict() for e in s.snaps],
        "loop": session.loop_stats(),
        "last_error": s.last_error,
        "failures": s.failures,
        "log": {"path": s.log_path, "rows": s.log_rows},
    }


def make_api(session: Session, viewer_url: str | None = None) -> FastAPI:
    api = FastAPI(
        title="ctr-teleop",
        version=__version__,
        description="Scripting interface of the ctr-teleop simulator: one concentric tube robot under "
        "stability- and compliance-aware WDLS control (Anderson et al., IJRR 2024).",
    )

    @api.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError):
        # FastAPI's default echoes the input, which cannot be JSON when it is NaN/inf: keep only what and where
        errors = [
            {"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")} for e in exc.errors()
        ]
        return JSONResponse(status_code=422, content={"detail": errors})

    @api.exception_handler(TimeoutError)
    async def _busy(request: Request, exc: TimeoutError):
        return JSONResponse(status_code=503, content={"detail": str(exc)})

    @api.exception_handler(ValueError)
    async def _refused(request: Request, exc: ValueError):
        # the Session's setters validate everything and raise ValueError with a message; nothing was changed
        return JSONResponse(status_code=422, content={"detail": str(exc)})

    @api.get("/api/health")
    def health():
        return {
            "status": "ok",
            "version": __version__,
            "viewer_url": viewer_url,
            "running": session.running,
            "time_s": session.snapshot().time_s,
            "kernels": session.kernels.status,
        }

    @api.get("/api/state")
    def get_state():
        return JSONResponse(state_json(session))

    @api.post("/api/target")
    def post_target(t: Target):
        session.set_target(np.array([t.x, t.y, t.z]) * 1e-3)
        return state_json(session)

    @api.put("/api/mode")
    def put_mode(m: Mode):
        session.set_mode(
            stability_aware=m.stability_aware, compliance=m.compliance, threshold=m.threshold, auto_resync=m.auto_resync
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
            if tr.point_mm is None:
                raise ValueError("regulation needs point_mm: [x, y, z]")
            session.play("regulation", point=np.asarray(tr.point_mm, float) * 1e-3, duration=tr.duration_s)
        return state_json(session)

    @api.put("/api/preset")
    def put_preset(p: PresetIn):
        session.set_preset(p.preset)
        return state_json(session)

    @api.post("/api/pause")
    def post_pause(paused: bool = True):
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

    @api.get("/api/log.csv")
    def log_csv():
        return Response(
            session.log.csv_bytes(),
            media_type="text/csv",
            headers={"Content-Disposition": f'attachment; filename="{session.log.path.stem}.csv"'},
        )

    @api.get("/api/log.json")
    def log_json():
        return Response(session.log.json_bytes(), media_type="application/json")

    @api.get("/", include_in_schema=False)
    def index():
        return FileResponse(STATIC / "index.html", media_type="text/html")

    api.mount("/static", StaticFiles(directory=STATIC), name="static")
    return api
