"""The robot as a tube file: ``GET``/``PUT /api/robot`` and ``POST /api/robot/check`` (JSON or TOML,
ctr_core/tubefile.py; the check runs in the work pool, a 429 when it is full).
"""

from __future__ import annotations

import asyncio

import numpy as np
from fastapi import APIRouter, Request
from starlette.concurrency import run_in_threadpool

from app.live.api.state import state_json
from app.live.control.session import Session
from ctr_core import presets, tubefile
from ctr_core.snapcheck import snap_check
from ctr_core.tubes import TUBE_RANGES


def tube_file_schema() -> tuple[dict, dict]:
    """(the JSON Schema of a tube file, the OpenAPI request body of the routes that take one)."""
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
    schema = {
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

    body = {  # PUT /api/robot and POST /api/robot/check take a tube file as JSON or TOML
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": schema},
                "application/toml": {"schema": {"type": "string"}},
            },
        }
    }
    return schema, body


def router(session: Session) -> APIRouter:
    r = APIRouter()
    schema, tube_file_body = tube_file_schema()

    async def tube_file_text(request: Request) -> tuple[str, str]:
        """(the body's text, "toml" or "json" by its Content-Type)."""
        body = (await request.body()).decode("utf-8", "replace")
        return body, "toml" if "toml" in request.headers.get("content-type", "") else "json"

    @r.get("/api/robot", responses={200: {"content": {"application/json": {"schema": schema}}}})
    def get_robot() -> dict:
        """The robot being driven, as a tube file (JSON form; ctr_core/tubefile.py)."""
        s = session.snapshot()
        return tubefile.to_dict(presets.get(s.preset), presets.limits(s.preset))

    @r.put(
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

    @r.post(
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

        return {
            "valid": True,
            "tubes": tubes.n,
            "can_snap": c.can_snap,
            "exposed_lengths_checked": c.r_checked,
            "lowest": _extreme(c.worst),
            "longest": _extreme(c.longest),
            "summary": c.summary(),
        }

    return r


def _extreme(a) -> dict:
    """One end of a snap check (its lowest S, its longest exposure) in mm and degrees."""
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
