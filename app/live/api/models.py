"""The API's request bodies and error answers (pydantic): mm and degrees where the field's name says so, every
range from the tables it belongs to (ctr_core/controller/gains.py, ctr_core/tubes.py).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model

from app.live.api.access import MAX_BODY
from app.live.control.commands import LIVE_DT, TARGET_LIMIT
from app.live.control.session import GAIN_NAMES
from ctr_core import presets
from ctr_core.controller import GAIN_LABELS, GAIN_RANGES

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
    way_out: bool | None = Field(
        default=None,
        description="a robot held short of its target by the stability barrier plans a stable joint path through "
        "home and drives to the target again (beyond the paper; on by default)",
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
