"""Named tube sets (SI units, innermost tube first): the paper's, shipped as tube files in ``ctr_core/tubesets/``
(ctr_core/tubefile.py), and any registered in this process or given by a file's path.

- ``table3``: the simulation robot of Table 3 (κ = 30/30/30 m⁻¹).
- ``table3-stiffness``: Table 3 geometry with κ = 10/12/22 m⁻¹ (paper §3.2, stiffness-tuning simulations).
- ``table4``: the hardware robot of Table 4.

All use E = 50 GPa and ν = 0.33 (paper §3.1).  Each preset also carries its exposed-length limits
(:func:`limits`): r ∈ [1, 40] mm per tube in simulation (§3.1); for the hardware robot the paper gives only
r_1,min = 10 mm, so ``table4`` assumes r ∈ [(10, 1, 1), 100] mm — §4.2's maximised σ_C depends on that travel;
``reproduce`` infers 52.79 mm from it (app/paper/sec42.py).
"""

from __future__ import annotations

from pathlib import Path

from .joints import JointLimits
from .tubes import TubeSet

__all__ = ["get", "names", "limits", "register", "FOLDER"]

FOLDER = Path(__file__).resolve().parent / "tubesets"  # the shipped tube files (ctr_core/tubefile.py format)
_SHIPPED = ("table3", "table3-stiffness", "table4")
_CACHE: dict[str, tuple[TubeSet, JointLimits]] = {}


def _entry(name: str) -> tuple[TubeSet, JointLimits]:
    if not isinstance(name, str):
        raise ValueError(f"a preset is named by text, got {type(name).__name__}")
    if name in _CACHE:
        return _CACHE[name]
    from . import tubefile

    if name in _SHIPPED:
        _CACHE[name] = tubefile.load(FOLDER / f"{name}.toml")
    elif name.lower().endswith((".toml", ".json")):  # a tube file by its path (so worker processes can load it)
        _CACHE[name] = tubefile.load(name)
    else:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(names())} or give a tube file")
    return _CACHE[name]


def names() -> tuple[str, ...]:
    """The preset names: the shipped tube sets, then those registered in this process."""
    return _SHIPPED + tuple(k for k in _CACHE if k not in _SHIPPED and not k.lower().endswith((".toml", ".json")))


def get(name: str) -> TubeSet:
    """The tube set called ``name`` (see :func:`names`), or the tube file at that path (.toml / .json)."""
    return _entry(name)[0]


def limits(name: str) -> JointLimits:
    """The exposed-length limits [m] of the preset called ``name``."""
    return _entry(name)[1]


def adopt(tubes: TubeSet, joint_limits: JointLimits) -> str:
    """The preset name a robot read from a file or the API goes by: its own name if that is free or already means
    this very robot (a shipped preset's file applied unedited is that preset), else a new label made from it
    ("table3 (edited)", "table3 (edited 2)", …).  The robot is what counts; a name is only a label."""
    base = tubes.name or "robot"
    label, k = base, 1
    while label in _CACHE or label in _SHIPPED:
        known_tubes, known_limits = _entry(label)
        if tuple(known_tubes) == tuple(tubes) and known_limits == joint_limits:
            return label
        k += 1
        label = f"{base} (edited)" if k == 2 else f"{base} (edited {k - 1})"
    if label != tubes.name:
        tubes = TubeSet(tuple(tubes), label)
    return register(tubes, joint_limits)


def register(tubes: TubeSet, joint_limits: JointLimits) -> str:
    """Make a tube set (from a file or the API) a preset of this process under its name; returns the name.  A
    shipped preset's name is refused; registering a name again replaces that set."""
    name = tubes.name
    if name in _SHIPPED or name.lower().endswith((".toml", ".json")):
        raise ValueError(f"the name {name!r} is taken by a shipped preset or looks like a file; choose another")
    if len(joint_limits.r_min) != tubes.n:
        raise ValueError(f"{tubes.n} tubes but {len(joint_limits.r_min)} joint limits")
    _CACHE[name] = (tubes, joint_limits)
    return name
