"""Settling, reach and the saddle escape: what the closed loop learns over several control periods.

A target is **out of reach** when the model robot has settled (its joints still for ``WINDOW`` periods: every
|Δψ_i| < 0.01° and |Δr_i| < 0.001 mm per period) farther than ``REACH_TOL`` from it, or at once when the target is
farther from the base than the longest possible backbone (Σ r_max: the arc length from the plate to the tip is
Σ r).  Then ``reachable`` is False and ``out_of_reach`` is the model's remaining error [m]; the robot stays where
it settled, the closest point the controller can get to.  Reach is re-judged as soon as the robot moves again.

**Held, not out of reach.**  A robot can settle short of a target it could reach another way: held between the
stability barrier of eq 15 (the stability part of the rate cancels tracking's: φ_s of eq 24 well above 0) and a
joint limit the law pushes into.  :meth:`Monitor.explain` says so (``held_by``: "the stability barrier (S = …,
S* = …) and r_1's limit") instead of calling the target out of reach.  With ``plan_way_out`` on (the live loop's
default; ``simulate`` keeps the paper's law and leaves it off) such a robot then plans a stable way out through the
unwound home (controller/escape.py, :meth:`Monitor.way_out_step`) and drives to the target again from there, once
per target; held again, ``held_by`` says that the way out led back.

**Saddle escape.**  At the home pose (all ψ_L = 0) the tubes curve in one plane, and a target in that plane is a
critical point of the tracking error ½‖e‖² over ψ_L: by symmetry the law (eq 6) commands no rotation and the robot
settles short of a target that a rotated configuration reaches.  Before a settled robot is declared out of reach,
the Hessian of ½‖e‖² over ψ_L (at fixed r) is checked: if it has a direction of negative curvature along which the
gradient is negligible (a saddle, not a minimum), ψ_L is displaced by ``KICK`` along it (the sign that lowers the
error), through the step guard, and the law goes on from there.  At most ``MAX_KICKS`` per target.  Which way out
of a saddle ends where cannot be known locally; with several directions of negative curvature the escape takes,
stability-aware, the one along which S stays highest over a ``PROBE`` rotation (toward stability: at home on
Table 3 the steepest direction leads into the W_S barrier 27 mm short of (0, 0, 60), the next one reaches it),
and stability-unaware the steepest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .escape import EVALS, WayOut, unwound_home
from .gains import G_DT, G_PSIDOT, G_RDOT, G_THR
from .guard import error_hessian, half_sq_error, stability_at

__all__ = ["Monitor", "WINDOW", "REACH_TOL", "STILL_PSI", "STILL_R", "KICK", "MAX_KICKS", "PROBE"]

WINDOW = 50  # periods (0.25 s at dt = 5 ms) of still joints that make the robot settled
STILL_PSI = math.radians(0.01)  # [rad] per period
STILL_R = 1e-6  # [m] per period
REACH_TOL = 1e-5  # [m] a settled robot farther than this from the target cannot get closer
KICK = 0.05  # [rad] saddle-escape displacement of ψ_L (also the Hessian's difference step)
MAX_KICKS = 3  # saddle escapes per target
PROBE = math.radians(20.0)  # [rad] rotation along an escape direction at which aware mode compares S
TARGET_MOVED = 1e-4  # [m] a target that moved more than this is a new target
LED_BACK = "a stable way out through home led back here"  # held_by's ending once this target's way out is done
NO_WAY_OUT = "no way out"  # … once it failed (with the reason)
HELD_PHI = 0.25  # φ_s (eq 24) above which a settled robot is held by the stability barrier, not by its reach
FINE_DT = 1e-3  # [s] the Euler sub-step a held robot's law is integrated with first (Monitor.way_out_step)


@dataclass
class Monitor:
    """Per-loop bookkeeping; ``reach_max`` = Σ r_max [m].  Call :meth:`escape` before each step's guard and
    :meth:`observe` after it."""

    reach_max: float
    dt: float = 0.005  # [s] the control period: WINDOW and the still thresholds are for 5 ms, scaled to dt
    still: int = 0
    kicks: int = 0
    tested: bool = False  # the present settled state was already found to be no saddle
    reachable: bool = True
    out_of_reach: float = 0.0  # [m]
    certain: bool = False  # the target is farther than any backbone reaches
    held_by: str = ""  # what holds a settled robot short of a target that is not certainly out of reach ("": none)
    plan_way_out: bool = False  # plan a way out of a trap (controller/escape.py): the live loop's default
    way_out: WayOut | None = None  # the way out being planned or followed
    way_out_ended: str = ""  # how this target's one way out ended ("": none tried)
    fine: int = 1  # Euler sub-steps per period (FINE_DT each) for the present target: > 1 once held at a coarser dt
    _target: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))

    @property
    def window(self) -> int:
        """WINDOW periods of 5 ms, in periods of dt (the same 0.25 s at any rate)."""
        return WINDOW if self.dt == 0.005 else max(1, round(WINDOW * 0.005 / self.dt))

    def _new_target(self, target: np.ndarray) -> None:
        t, o = target, self._target
        moved = not (abs(t[0] - o[0]) <= TARGET_MOVED and abs(t[1] - o[1]) <= TARGET_MOVED)
        if moved or not abs(t[2] - o[2]) <= TARGET_MOVED:  # (NaN, the first target, counts as moved)
            self._target = np.array(target, dtype=np.float64)
            self.kicks = 0
            self.still = 0
            self.tested = False
            self.way_out = None
            self.way_out_ended = ""
            self.fine = 1

    def escape(
        self, P, q: np.ndarray, target: np.ndarray, error: float, h_max: float, aware: bool = False
    ) -> np.ndarray | None:
        """A displacement of q (2N,) [rad, m] off a saddle of the tracking error, or None (module docstring)."""
        self._new_target(target)
        if self.still < self.window or error <= REACH_TOL or self.kicks >= MAX_KICKS or self.tested:
            return None
        n = q.shape[0] // 2
        f0, grad, H = error_hessian(P, q, target, KICK, h_max)
        self.tested = True
        if not (np.all(np.isfinite(H)) and np.all(np.isfinite(grad))):
            return None  # a neighbour of q is not a valid pose
        w, V = np.linalg.eigh(H)
        # directions of negative curvature along which the slope is negligible: none means a minimum over ψ_L
        # (or a slope the law is already following), not a saddle
        slope = float(np.linalg.norm(grad))
        ways = [k for k in range(n) if np.isfinite(w[k]) and w[k] < 0.0 and slope < 0.5 * abs(w[k]) * KICK]
        if not ways:
            return None
        if aware and len(ways) > 1:

            def lowest_s(k):
                probe = np.zeros_like(q)
                probe[:n] = PROBE * V[:, k]
                return min(stability_at(P, q + probe, h_max), stability_at(P, q - probe, h_max))

            ways.sort(key=lambda k: -lowest_s(k))
        d = np.zeros_like(q)
        d[:n] = KICK * V[:, ways[0]]
        if half_sq_error(P, q - d, target, h_max) < half_sq_error(P, q + d, target, h_max):
            d = -d
        self.kicks += 1
        self.still = 0
        self.tested = False
        return d

    def observe(self, q: np.ndarray, q_next: np.ndarray, target: np.ndarray, error: float) -> None:
        """Account one period from q to q_next (2N,) with the model's error [m] at q."""
        self._new_target(target)
        n = q.shape[0] // 2
        dq = np.abs(q_next - q)
        k = 1.0 if self.dt == 0.005 else self.dt / 0.005  # still: the same joint speed at any rate
        if dq[:n].max() < STILL_PSI * k and dq[n:].max() < STILL_R * k:
            self.still += 1
        else:
            self.still = 0
            self.tested = False
        certain = math.sqrt(target[0] * target[0] + target[1] * target[1] + target[2] * target[2]) > self.reach_max
        settled_away = self.still > self.window and error > REACH_TOL  # one period after escape() had its look
        self.reachable = not (certain or settled_away)
        self.certain = certain
        self.out_of_reach = float(error) if not self.reachable else 0.0
        if self.reachable:
            self.held_by = ""

    def explain(self, info, threshold: float, aware: bool) -> None:
        """After :meth:`observe`: what holds the settled robot short of its target (``held_by``), from the law's
        StepInfo at q — the stability barrier (aware, φ_s > HELD_PHI) and the joints locked at a limit.  Empty when
        the target is reachable, certainly out of reach, or nothing but the robot's reach holds it."""
        if self.reachable or self.certain:
            self.held_by = ""
            return
        n = info.alpha.shape[0]
        parts = []
        phi = max(float(info.phi_rotation), float(info.phi_translation))
        if aware and phi > HELD_PHI:
            parts.append(f"the stability barrier (S = {float(info.S):.3f}, S* = {threshold:g})")
        locked = [f"r_{i + 1}'s limit" for i in range(n) if (int(info.limits_locked) >> i) & 1]
        if parts and locked:  # a limit alone is where the robot's reach ends; with the barrier it is a trap
            parts.append(" and ".join(locked))
        self.held_by = " and ".join(parts)
        if self.held_by and self.way_out_ended == "done":
            self.held_by += f"; {LED_BACK}"
        elif self.held_by and self.way_out_ended:
            self.held_by += f"; {NO_WAY_OUT}: {self.way_out_ended}"

    @property
    def way_out_note(self) -> str:
        """What the way out is doing, for the operator ("" when there is none)."""
        w = self.way_out
        if w is None:
            return ""
        if w.state == "planning":
            return f"held: planning a stable way out through home (S > {w.floor:.3g})"
        return (
            f"retreating through home along a stable path (S > {w.floor:.3g}, {w.duration:.1f} s), then to the target"
        )

    def way_out_step(self, P, q: np.ndarray, g: np.ndarray, lim: np.ndarray, h_max: float, aware: bool, r_home: float):
        """Before each period's step: the joints (2N,) to take instead of the law's step while a way out is
        planned (q: the robot holds where its path starts) or followed, else None.  A robot held at a period
        longer than FINE_DT is first given ``fine`` Euler sub-steps of the same law per period (the caller takes
        them): at 5 ms the no-overshoot cut can hold the law where its continuous flow goes on — at S* = 2 on
        Table 3 (18, 0, 55) mm is held 24.7 mm short at 5 ms and reached at 2 and 1 ms, S ≥ 2.12.  Held again
        (and with ``plan_way_out`` on), the way out is planned, EVALS stability solves per 5 ms.  A change of mode
        or S*, or ``plan_way_out`` turned off, drops it where it is (a new one may start under the new mode), as a
        new target does (:meth:`_new_target`)."""
        w = self.way_out
        if w is not None and (not aware or not self.plan_way_out or w.threshold != g[G_THR]):
            self.way_out, self.way_out_ended = None, ""  # it stops where it is; under a new mode one may start
            return None
        if w is None:
            if not (
                self.plan_way_out
                and aware
                and self.held_by.startswith("the stability barrier")
                and not self.way_out_ended
            ):
                return None
            k = math.ceil(float(g[G_DT]) / FINE_DT - 1e-9)
            if self.fine == 1 and k > 1:  # first the same law integrated finer, in place: the tip stays put
                self.fine, self.still, self.tested, self.held_by = k, 0, False, ""
                return None
            goal = unwound_home(q, np.clip(r_home, lim[0], lim[1]))
            w = self.way_out = WayOut(P, q, goal, float(g[G_THR]), lim, h_max, (g[G_PSIDOT], g[G_RDOT]))
        dt = float(g[G_DT])
        if w.state == "planning":
            w.work(max(2, round(EVALS * dt / 0.005)))
            if w.state == "planning":
                return q.copy()  # the robot holds where the path starts
        if w.state == "following":
            q_next = w.next_q(dt)
            if w.state == "done":
                self.way_out, self.way_out_ended = None, "done"
                self.still = 0
                self.tested = False
            if q_next is not None:
                return q_next
        if w.state == "failed":
            self.way_out, self.way_out_ended = None, w.reason
        return None
