"""The controller's gains, defined once (paper Tables 1 and 2, in SI; docs/controller.md §1).

:class:`Gains` is the one table: each field carries its default, unit, label, the range an operator may set it
in, and whether the GUI and API expose it.  Everything else — the index constants the compiled code reads
(``G_*``), ``GAIN_RANGES``, ``OPERATOR_GAINS``, ``GAIN_LABELS``, the API's model, the sweep's names and the CLI's
help — is derived from it, so adding or reordering a field cannot silently break them (tests/test_controller.py
checks this).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

import numpy as np


def _gain(default: float, unit: str, label: str, range_: tuple[float, float] | None = None, operator: bool = False):
    """A Gains field: ``range_`` is the operator-settable interval, ``operator`` puts it in the GUI and API."""
    return field(default=default, metadata={"unit": unit, "label": label, "range": range_, "operator": operator})


@dataclass(frozen=True)
class Gains:
    """Controller gains (SI) and the stability threshold S*.  Values outside a field's range raise ValueError."""

    a0: float = _gain(1.0e8, "1", "α_0 tracking", (0.0, 1e12), True)  # eq 10, W_0 = α_0 I
    aD: float = _gain(0.1, "1", "α_D damping", (1e-4, 1e3), True)  # eq 11
    bT: float = _gain(5.0e8, "1", "b_T transl. damping", (1e2, 1e12), True)  # eq 11
    bR: float = _gain((180.0 / (2.0 * math.pi)) ** 2, "1", "b_R rot. damping", (1e-2, 1e7), True)  # eq 11
    aJ: float = _gain(20.0, "1", "α_J joint limits", (0.0, 1e5), True)  # eq 13
    aS: float = _gain(10.0, "1", "α_S stability", (0.0, 1e6), True)  # eq 16
    # eq 15 (set through the mode); S itself reaches 13 at the Table 3 robot's home, so S* may go well above it
    threshold: float = _gain(0.0, "1", "S* threshold", (-1.0, 100.0))
    aC: float = _gain(300.0, "1", "|α_C| compliance", (-1e8, 1e8), True)  # eq 20 (> 0 maximise σ_C, < 0 minimise)
    kC: float = _gain(1000.0, "1", "k_C compliance", (0.0, 1e7), True)  # eq 19, W_C = k_C I
    v_max: float = _gain(0.1, "m/s", "v_max")  # eqs 7–9 (Table 2)
    v_min: float = _gain(0.013, "m/s", "v_min")
    e_max: float = _gain(5e-3, "m", "e_max")
    e_min: float = _gain(1e-3, "m", "e_min")
    rho: float = _gain(1e-8, "m", "converged radius ρ")
    ws_cap: float = _gain(1e12, "1", "cap of W_S")  # used at and below S* (docs/controller.md §2)
    fd_angle: float = _gain(math.radians(0.05), "rad", "FD step for ψ_L")  # paper §2.2.4
    fd_length: float = _gain(1e-5, "m", "FD step for r")
    dt: float = _gain(0.005, "s", "control period")
    psidot_max: float = _gain(6.0 * math.pi, "rad/s", "ψ̇ rate limit")  # 1080°/s (docs/controller.md §4)
    rdot_max: float = _gain(0.1, "m/s", "ṙ rate limit")

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"gain {f.name} must be a finite number, got {v!r}")
            object.__setattr__(self, f.name, float(v))
        for name in ("v_max", "v_min", "e_max", "e_min", "rho", "ws_cap", "fd_angle", "fd_length"):
            if getattr(self, name) < 0:
                raise ValueError(f"gain {name} must not be negative, got {getattr(self, name)!r}")
        if not self.e_max > self.e_min:
            raise ValueError(f"e_max ({self.e_max}) must exceed e_min ({self.e_min})")
        if self.fd_angle == 0 or self.fd_length == 0:
            raise ValueError("finite-difference steps must be positive")
        for name, (lo, hi) in GAIN_RANGES.items():
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise ValueError(f"gain {name} = {v:g} is outside its valid range [{lo:g}, {hi:g}]")
        if not (0.0 < self.psidot_max <= 100.0 and 0.0 < self.rdot_max <= 1.0 and 0.0 < self.dt <= 0.1):
            raise ValueError(
                "rate limits and dt must be positive (psidot_max <= 100 rad/s, rdot_max <= 1 m/s, dt <= 0.1 s)"
            )

    def to_array(self) -> np.ndarray:
        """(len(fields),) float64 in field order: what the compiled code reads with the G_* indices."""
        return np.array([getattr(self, f.name) for f in fields(self)], dtype=np.float64)

    def replace(self, **changes) -> Gains:
        return Gains(**{**asdict(self), **changes})


GAIN_FIELDS = tuple(f.name for f in fields(Gains))
GAIN_RANGES = {f.name: f.metadata["range"] for f in fields(Gains) if f.metadata["range"] is not None}
OPERATOR_GAINS = tuple(f.name for f in fields(Gains) if f.metadata["operator"])  # the GUI's and API's gains
GAIN_LABELS = {f.name: f.metadata["label"] for f in fields(Gains)}
GAIN_UNITS = {f.name: f.metadata["unit"] for f in fields(Gains)}


def _index(name: str) -> int:
    return GAIN_FIELDS.index(name)


# Indices into Gains.to_array() for the compiled code, derived from the table above.
G_A0, G_AD, G_BT, G_BR, G_AJ, G_AS = (_index(k) for k in ("a0", "aD", "bT", "bR", "aJ", "aS"))
G_THR, G_AC, G_KC = _index("threshold"), _index("aC"), _index("kC")
G_VMAX, G_VMIN, G_EMAX, G_EMIN, G_RHO = (_index(k) for k in ("v_max", "v_min", "e_max", "e_min", "rho"))
G_CAP, G_FDA, G_FDL, G_DT = (_index(k) for k in ("ws_cap", "fd_angle", "fd_length", "dt"))
G_PSIDOT, G_RDOT = _index("psidot_max"), _index("rdot_max")


def gains_help() -> str:
    """One line listing the operator gains with their ranges (for the CLI)."""
    return "; ".join(f"{k} [{GAIN_RANGES[k][0]:g}, {GAIN_RANGES[k][1]:g}]" for k in ("threshold", *OPERATOR_GAINS))
