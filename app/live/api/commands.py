"""The commands: target, nudge, load, mode, gains, trajectory, preset, pause, reset, resync, home.  Each is
validated by the Session's setter (a ValueError is a 422 naming the field) and answers the state after it.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from fastapi import APIRouter, Query

from app.live.api.models import GainsIn, Load, Mode, Nudge, PresetIn, Target, TrajectoryIn
from app.live.api.state import state_json
from app.live.control.session import Session


def router(session: Session) -> APIRouter:
    r = APIRouter()
    for add in (_target, _load, _modes, _trajectory, _motion):
        add(r, session)
    return r


def _target(r: APIRouter, session: Session) -> None:
    @r.post("/api/target")
    def post_target(t: Target):
        session.set_target(np.array([t.x, t.y, t.z]) * 1e-3)
        return state_json(session)

    @r.post("/api/target/nudge")
    def post_nudge(d: Nudge):
        """Move the target by (dx, dy, dz) mm from wherever it is when the control thread applies it (the viewer's
        arrow and PageUp/PageDown keys send these)."""
        session.nudge_target(np.array([d.dx_mm, d.dy_mm, d.dz_mm]) * 1e-3)
        return state_json(session)


def _load(r: APIRouter, session: Session) -> None:
    @r.put("/api/load")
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

    @r.delete("/api/load")
    def delete_load():
        """Take the load off the tip."""
        session.set_load(force=(0.0, 0.0, 0.0))
        return state_json(session)


def _modes(r: APIRouter, session: Session) -> None:
    @r.put("/api/mode")
    def put_mode(m: Mode):
        session.set_mode(
            stability_aware=m.stability_aware,
            compliance=m.compliance,
            threshold=m.threshold,
            auto_resync=m.auto_resync,
            priority=m.priority,
            way_out=m.way_out,
        )
        return state_json(session)

    @r.put("/api/gains")
    def put_gains(gin: GainsIn):
        changes = {k: v for k, v in gin.model_dump().items() if v is not None}
        session.set_gains(**changes)
        return state_json(session)


def _trajectory(r: APIRouter, session: Session) -> None:
    @r.post("/api/trajectory")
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

    @r.put("/api/preset")
    def put_preset(p: PresetIn):
        session.set_preset(p.preset)
        return state_json(session)


def _motion(r: APIRouter, session: Session) -> None:
    @r.post("/api/pause")
    def post_pause(paused: Literal["true", "false"] = Query("true")):
        paused = paused == "true"
        session.pause(paused)
        return state_json(session)

    @r.post("/api/reset")
    def post_reset():
        session.reset()
        return state_json(session)

    @r.post("/api/resync")
    def post_resync():
        """The model takes the physical robot's measured state (after a snap), so tracking resumes."""
        session.resync()
        return state_json(session)

    @r.post("/api/home")
    def post_home():
        session.home()
        return state_json(session)
