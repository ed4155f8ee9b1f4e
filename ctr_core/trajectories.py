"""Tip-target trajectories (SI): the torus helix of paper eq. 21, fixed-point regulation, waypoint lists."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Torus", "Regulation", "Waypoints"]


@dataclass(frozen=True)
class Torus:
    """Helix on a torus, eq. 21: θ = 2π t / duration ∈ [0, 2π).

    p = ((R + r cos N_T θ) cos θ, (R + r cos N_T θ) sin θ, r sin N_T θ + z_off)   [m]
    Defaults are the paper's §3.1.1: R 15 mm, r 3 mm, N_T 5, z_off 55 mm, 10 s.
    """

    major_radius: float = 15e-3
    minor_radius: float = 3e-3
    turns: float = 5.0
    z_offset: float = 55e-3
    duration: float = 10.0

    def __post_init__(self) -> None:
        for k in ("major_radius", "minor_radius", "turns", "z_offset", "duration"):
            v = getattr(self, k)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"Torus.{k} must be a finite number, got {v!r}")
        if self.duration <= 0:
            raise ValueError("Torus.duration must be positive")

    def __call__(self, t: float) -> np.ndarray:
        th = 2.0 * math.pi * min(max(t, 0.0), self.duration) / self.duration
        a = self.major_radius + self.minor_radius * math.cos(self.turns * th)
        return np.array(
            [a * math.cos(th), a * math.sin(th), self.minor_radius * math.sin(self.turns * th) + self.z_offset]
        )


@dataclass(frozen=True)
class Regulation:
    """Hold one tip target [m] for ``duration`` seconds."""

    point: tuple[float, float, float]
    duration: float = 10.0

    def __post_init__(self) -> None:
        p = np.asarray(self.point, float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"Regulation.point must be 3 finite numbers in metres, got {self.point!r}")
        object.__setattr__(self, "point", tuple(p.tolist()))

    def __call__(self, t: float) -> np.ndarray:
        return np.array(self.point)


@dataclass(frozen=True)
class Waypoints:
    """Piecewise-linear path through ``points`` (k,3) [m] reached at ``times`` (k,) [s]; held after the last."""

    points: tuple
    times: tuple

    def __post_init__(self) -> None:
        p = np.asarray(self.points, float)
        t = np.asarray(self.times, float)
        if p.ndim != 2 or p.shape[1] != 3 or len(t) != len(p) or len(p) == 0:
            raise ValueError("Waypoints need k points (k,3) and k times")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(t))) or np.any(np.diff(t) <= 0):
            raise ValueError("Waypoints need finite points and strictly increasing times")
        object.__setattr__(self, "points", tuple(map(tuple, p.tolist())))
        object.__setattr__(self, "times", tuple(t.tolist()))

    @property
    def duration(self) -> float:
        return self.times[-1]

    def __call__(self, t: float) -> np.ndarray:
        p = np.asarray(self.points)
        return np.array([np.interp(t, self.times, p[:, k]) for k in range(3)])
