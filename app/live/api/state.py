"""The robot's state as the API answers it (``GET /api/state`` and every command's answer, replay's API too):
mm and degrees, strict JSON (every non-finite number is null); and ``/api/health``.
"""

from __future__ import annotations

import math

import numpy as np
from fastapi import APIRouter
from fastapi.responses import JSONResponse

from app.live.control.session import GAIN_NAMES, Session
from ctr_core import __version__
from ctr_core.controller.priority import HOLD_NAMES
from ctr_core.logschema import strict_json

LATE_SHARE = 0.01  # health is "degraded" while more of the last 10 s's control periods than this were late


def _f(x: float):
    return None if not math.isfinite(x) else float(x)


def state_json(session: Session) -> dict:
    """The state as strict JSON: every non-finite number is null (the loop's statistics have NaN until it has
    steps, e.g. the control process's first quarter second; JSON cannot hold NaN)."""
    return strict_json(state_dict(session))


def state_dict(session: Session, snap=None) -> dict:
    """The state in the API's units (mm, degrees; SI where the key says nothing), from the Snapshot ``snap`` (by
    default the one in force) and the session's loop statistics: what ``GET /api/state`` answers (as strict JSON)
    and what the 3D view's readout shows (app/live/view/tabs/control.py).  Non-finite values are None."""
    s = session.snapshot() if snap is None else snap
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
        "way_out_on": s.way_out_on,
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
        "way_out": s.way_out or None,
        "snapping": s.snapping,
        "held": s.held,
        "auto_resync": s.auto_resync,
        "guard_flags": s.guard,
        "snaps": len(s.snaps),
        "snap_events": [e.to_display() for e in s.snaps],
        "loop": session.loop_stats(),
        "loop_rate_hz": s.loop_rate_hz,  # control steps in the last second (the Snapshot's)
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


def health_router(session: Session, viewer_url: str | None) -> APIRouter:
    r = APIRouter()

    @r.get("/api/health")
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

    @r.get("/api/state")
    def get_state():
        return JSONResponse(state_json(session))

    return r
