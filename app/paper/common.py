"""What the figure modules share: a run of the reproduction, the paper's joint-limit law, small readers of logs."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ctr_core.simulate import SimResult, simulate

MM = 1e3
DT = 0.005


@dataclass(frozen=True)
class Run:
    """One closed-loop simulation of the reproduction: ``make(progress, duration)`` runs it for ``duration`` s;
    with ``after`` set, ``make(progress, duration, results)`` gets the runs made before it (a run that starts
    where another ended, or at a travel inferred from a sweep)."""

    key: str
    make: Callable[..., SimResult]
    duration: float
    after: bool = False

    def steps(self, scale: float = 1.0) -> int:
        return int(round(self.duration * scale / DT))

    def __call__(self, progress=None, scale: float = 1.0, results: dict | None = None) -> SimResult:
        if self.after:
            return self.make(progress, self.duration * scale, results or {})
        return self.make(progress, self.duration * scale)


def sim(*args, **kw) -> SimResult:
    """``simulate`` with the paper's joint-limit weight (eq 13 literally; the live app weighs only motion toward a
    limit, which changes Fig. 9's maximise phase)."""
    return simulate(*args, paper_limits=True, **kw)


def at(res: SimResult, t: float, key: str):
    """Log column ``key`` at time t [s] (the last row if the run is shorter)."""
    k = min(int(round(t / res.config["dt_s"])), len(res.log["time"]) - 1)
    return res.log[key][k]


def first_below(res: SimResult, tol: float):
    """First time [s] the model error is below tol [m], or None."""
    idx = np.flatnonzero(res.log["error_model"] < tol)
    return float(res.log["time"][idx[0]]) if idx.size else None


def pct(ours: float, paper: float) -> str:
    return f"{(ours - paper) / paper * 100:+.0f} %"
