"""Named tube sets from the paper (SI units, innermost tube first).

- ``table3``: the simulation robot of Table 3 (κ = 30/30/30 m⁻¹).
- ``table3-stiffness``: Table 3 geometry with κ = 10/12/22 m⁻¹ (paper §3.2, stiffness-tuning simulations).
- ``table4``: the hardware robot of Table 4.

All use E = 50 GPa and ν = 0.33 (paper §3.1).  Each preset also carries its exposed-length limits
(:func:`limits`): r ∈ [1, 40] mm per tube in simulation (§3.1); for the hardware robot the paper gives only
r_1,min = 10 mm, so ``table4`` assumes r ∈ [(10, 1, 1), 100] mm — §4.2's maximised σ_C depends on that travel.
"""

from __future__ import annotations

from .joints import JointLimits
from .tubes import Tube, TubeSet

__all__ = ["get", "names", "limits"]

_MM = 1e-3


def _set(name: str, od, id_, length, straight, kappa) -> TubeSet:
    return TubeSet(
        tuple(
            Tube(outer_diameter=o * _MM, inner_diameter=i * _MM, length=L * _MM, straight_length=s * _MM, curvature=k)
            for o, i, L, s, k in zip(od, id_, length, straight, kappa)
        ),
        name=name,
    )


def _table3(name: str, kappa) -> TubeSet:
    return _set(name, (1.1, 1.4, 1.7), (1.0, 1.3, 1.6), (150.0, 100.0, 50.0), (100.0, 60.0, 25.0), kappa)


_PRESETS = {
    "table3": lambda: _table3("table3", (30.0, 30.0, 30.0)),
    "table3-stiffness": lambda: _table3("table3-stiffness", (10.0, 12.0, 22.0)),
    "table4": lambda: _set(
        "table4",
        (1.2446, 2.0547, 2.540),
        (1.0287, 1.6002, 2.2479),
        (398.1, 284.7, 162.3),
        (301.0, 200.2, 89.96),
        (9.174, 10.075, 4.794),
    ),
}
_LIMITS = {
    "table3": JointLimits.uniform(3, 1 * _MM, 40 * _MM),
    "table3-stiffness": JointLimits.uniform(3, 1 * _MM, 40 * _MM),
    "table4": JointLimits((10 * _MM, 1 * _MM, 1 * _MM), (100 * _MM,) * 3),
}
_CACHE: dict[str, TubeSet] = {}


def names() -> tuple[str, ...]:
    """The preset names."""
    return tuple(_PRESETS)


def get(name: str) -> TubeSet:
    """The tube set called ``name`` (see :func:`names`)."""
    if not isinstance(name, str) or name not in _PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(_PRESETS)}")
    if name not in _CACHE:
        _CACHE[name] = _PRESETS[name]()
    return _CACHE[name]


def limits(name: str) -> JointLimits:
    """The exposed-length limits [m] of the preset called ``name``."""
    get(name)
    return _LIMITS[name]
