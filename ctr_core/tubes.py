"""Tubes and tube sets (SI units throughout).

A :class:`Tube` is one precurved superelastic tube: a straight proximal part of length ``straight_length``
followed by a constant-curvature distal part.  A :class:`TubeSet` is an ordered, validated sequence of tubes,
innermost first (index 0 = tube 1 of the paper), that also carries the flat parameter array the compiled
kinematics kernel consumes.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Tube", "TubeSet", "as_tube_set"]

# Columns of TubeSet.params, shape (N, 6): bending stiffness E·I [N·m²], torsional stiffness G·J [N·m²],
# precurvature κ [1/m], straight length Ls [m], total length L [m], 1/(G·J) [1/(N·m²)].
KB, KT, KAPPA, LS, LEN, INVKT = range(6)


# Valid ranges (SI) of the tube fields: generous for any real CTR tube, narrow enough that the model stays finite
# (a curvature of 1e6 /m or a diameter of 1e200 m would give NaN, overflow or division by zero).
TUBE_RANGES = {
    "outer_diameter": (1e-5, 0.05, "m"),
    "inner_diameter": (0.0, 0.05, "m"),
    "length": (1e-4, 10.0, "m"),
    "straight_length": (0.0, 10.0, "m"),
    "curvature": (0.0, 1e4, "1/m"),
    "youngs_modulus": (1e6, 1e13, "Pa"),
    "poisson_ratio": (0.0, 0.499, ""),
}
TUBE_UNITS = {k: unit or "1" for k, (_lo, _hi, unit) in TUBE_RANGES.items()}  # the SI unit of each Tube field


@dataclass(frozen=True)
class Tube:
    """One tube, in SI units.

    Attributes:
        outer_diameter: OD [m]
        inner_diameter: ID [m] (0 for a solid wire)
        length: total length L [m]
        straight_length: proximal straight length Ls [m], 0 ≤ Ls ≤ L
        curvature: precurvature κ of the distal part [1/m], ≥ 0 (its direction is set by the tube's angle)
        youngs_modulus: E [Pa]
        poisson_ratio: ν [-], shear modulus G = E / (2(1+ν))
    """

    outer_diameter: float
    inner_diameter: float
    length: float
    straight_length: float
    curvature: float
    youngs_modulus: float = 50e9
    poisson_ratio: float = 0.33

    def __post_init__(self) -> None:
        for name in (
            "outer_diameter",
            "inner_diameter",
            "length",
            "straight_length",
            "curvature",
            "youngs_modulus",
            "poisson_ratio",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):  # no "5", no True
                raise ValueError(f"Tube.{name} must be a number, got {value!r}")
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"Tube.{name} must be finite, got {value!r}")
            lo, hi, unit = TUBE_RANGES[name]
            if not lo <= value <= hi:
                raise ValueError(f"Tube.{name} = {value!r} {unit} is outside its valid range [{lo:g}, {hi:g}] {unit}")
            object.__setattr__(self, name, value)
        if self.outer_diameter <= 0:
            raise ValueError(f"Tube.outer_diameter must be positive, got {self.outer_diameter!r}")
        if self.inner_diameter > self.outer_diameter - 1e-6:
            raise ValueError(
                f"Tube.inner_diameter ({self.inner_diameter!r} m) must be smaller than "
                f"outer_diameter ({self.outer_diameter!r} m) by at least 1 µm (the wall)"
            )
        if self.length <= 0:
            raise ValueError(f"Tube.length must be positive, got {self.length!r}")
        if self.straight_length > self.length:
            raise ValueError(
                f"Tube.straight_length ({self.straight_length!r} m) must not exceed length ({self.length!r} m)"
            )
        if self.youngs_modulus <= 0:
            raise ValueError(f"Tube.youngs_modulus must be positive, got {self.youngs_modulus!r}")
        if not self.poisson_ratio < 0.5:
            raise ValueError(f"Tube.poisson_ratio must be below 0.5, got {self.poisson_ratio!r}")

    @property
    def second_moment(self) -> float:
        """I = π (OD⁴ − ID⁴) / 64 [m⁴]."""
        return math.pi * (self.outer_diameter**4 - self.inner_diameter**4) / 64.0

    @property
    def shear_modulus(self) -> float:
        """G = E / (2 (1 + ν)) [Pa]."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def bending_stiffness(self) -> float:
        """k_b = E I [N·m²]."""
        return self.youngs_modulus * self.second_moment

    @property
    def torsional_stiffness(self) -> float:
        """k_t = G J with J = 2 I (annulus) [N·m²]."""
        return self.shear_modulus * 2.0 * self.second_moment

    @property
    def curved_length(self) -> float:
        """Lc = L − Ls [m]."""
        return self.length - self.straight_length


@dataclass(frozen=True)
class TubeSet(Sequence[Tube]):
    """A validated set of N ≥ 1 nested tubes, innermost first.

    ``params`` is the (N, 6) float64 array [k_b, k_t, κ, Ls, L, 1/k_t] per tube that the compiled kernels use
    (read-only).  ``name`` is the preset name, or ``None`` for a custom set.
    """

    tubes: tuple[Tube, ...]
    name: str | None = None
    params: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        tubes = tuple(self.tubes)
        if not tubes:
            raise ValueError("a tube set needs at least one tube")
        for i, t in enumerate(tubes):
            if not isinstance(t, Tube):
                raise ValueError(f"tube {i + 1} is not a Tube (got {type(t).__name__})")
        for i in range(len(tubes) - 1):
            inner, outer = tubes[i], tubes[i + 1]
            if outer.inner_diameter < inner.outer_diameter:
                raise ValueError(
                    f"tubes do not nest: tube {i + 2}'s inner_diameter ({outer.inner_diameter!r} m) is smaller "
                    f"than tube {i + 1}'s outer_diameter ({inner.outer_diameter!r} m); order tubes innermost first"
                )
        params = np.array(
            [
                [
                    t.bending_stiffness,
                    t.torsional_stiffness,
                    t.curvature,
                    t.straight_length,
                    t.length,
                    1.0 / t.torsional_stiffness,
                ]
                for t in tubes
            ],
            dtype=np.float64,
        )
        params.setflags(write=False)
        object.__setattr__(self, "tubes", tubes)
        object.__setattr__(self, "params", params)

    def __reduce__(self):
        # rebuilt on unpickling, so params is read-only again: a writable copy would be another numba signature
        # (the control process, app/live/control/process.py, receives its tube set pickled)
        return (TubeSet, (self.tubes, self.name))

    def __len__(self) -> int:
        return len(self.tubes)

    def __getitem__(self, i):  # type: ignore[override]
        return self.tubes[i]

    def __iter__(self) -> Iterator[Tube]:
        return iter(self.tubes)

    @property
    def n(self) -> int:
        """Number of tubes N."""
        return len(self.tubes)

    def replace(self, index: int, **changes) -> TubeSet:
        """A new set with tube ``index`` (0-based) changed, e.g. ``ts.replace(1, curvature=12.0)``."""
        from dataclasses import replace as _replace

        tubes = list(self.tubes)
        tubes[index] = _replace(tubes[index], **changes)
        return TubeSet(tuple(tubes))


def as_tube_set(tubes: TubeSet | Iterable[Tube]) -> TubeSet:
    """Return ``tubes`` as a validated :class:`TubeSet` (no copy if it already is one)."""
    if isinstance(tubes, TubeSet):
        return tubes
    if isinstance(tubes, Tube):
        return TubeSet((tubes,))
    try:
        seq = tuple(tubes)
    except TypeError:
        raise ValueError(f"expected a TubeSet or a sequence of Tube, got {type(tubes).__name__}") from None
    return TubeSet(seq)
