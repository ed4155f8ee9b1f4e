"""The physical robot: follows its equilibrium at the commanded actuators and snaps when that branch ends.

The controller integrates a *model* q = [ψ_L, r] and sends the actuators (α, β) = (α(q), β(r)) to the robot
(paper §2.5, eq 2).  The real robot holds some equilibrium ψ_L^phys with α(ψ_L^phys, β) = α_cmd.  At a given
(α, β) there can be several such equilibria (Fig. 5): one stable branch ends where S = det ∂α/∂ψ_L reaches 0
(a fold), and past it the robot snaps to another stable equilibrium with the same actuator angles (§3.1.3).

Rules (controller-notes.md):

* While the plant coincides with the model, it *is* the model; a snap is declared when the model's S crosses 0
  (the paper's convention), because the model itself has then walked onto the unstable branch.
* Otherwise the plant follows its own branch by Newton continuation on α(ψ_L, β) = α_cmd from its previous ψ_L,
  sub-stepping the command (1, 2, 4, … 64 parts) when a step fails.  A step fails when Newton does not converge,
  lands at S ≤ 0 (or with a conjugate point, min det Ψ ≤ 0), or jumps more than ``JUMP`` in ψ_L.
* Landing: multi-start Newton over the relative tip angles θ_i = ψ_i − ψ_1 (offsets on a grid of π/4 over ±2π
  around the configuration the robot left) finds the stable equilibria with the same α and β; the robot lands on
  the one nearest (Euclidean in ψ_L) to where it left, other than the branch it left, and ahead in the direction
  ψ_L was moving into the fold.  At a fold the stable equilibrium meets the unstable one and both vanish, so energy
  descent at fixed actuators carries the robot on past where the saddle was — ahead, not back.  The count of snaps
  depends on this rule, so :data:`LANDING_RULE` states it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .kinematics import DEFAULT_STEP, WANT_STABILITY, _solve_linear, kernel
from .tubes import as_tube_set

__all__ = ["Plant", "SnapEvent", "newton_alpha", "follow", "land", "LANDING_RULE"]

TOL = 1e-10  # |α(ψ) − α_cmd|_∞ at convergence [rad]
MAX_ITER = 40
MAX_NEWTON_STEP = 0.5  # a Newton update is scaled down to at most this norm [rad]
JUMP = 0.3  # a continuation sub-step moving ψ_L further than this [rad] has left its branch
MAX_SPLIT = 6  # up to 2**6 = 64 sub-steps per command
GRID = math.pi / 4  # multi-start spacing of the relative tip angles [rad]
SPAN = 8  # ± SPAN · GRID = ± 2π
SAME_BRANCH = 1e-2  # candidates closer than this [rad] to the branch the robot left are that branch
LANDING_RULE = ("nearest stable equilibrium (Euclidean in psi_L) with the same actuator angles, other than the "
                "branch left, ahead in the direction psi_L moved into the fold; multi-start Newton over relative "
                "tip angles on a pi/4 grid within +-2 pi")


@njit(cache=True)
def newton_alpha(P, psi0, r, alpha_cmd, h_max):
    """Solve α(ψ_L, β(r)) = α_cmd (N,) [rad] for ψ_L (N,) by Newton from psi0, with A = ∂α/∂ψ_L.

    Returns (converged, ψ_L (N,), S, min det Ψ, p_tip (3,) [m]) at the last iterate.
    """
    n = P.shape[0]
    q = np.empty(2 * n)
    q[:n] = psi0
    q[n:] = r
    steps = np.empty(0, dtype=np.int64)
    for _ in range(MAX_ITER + 1):
        out = kernel(P, q, h_max, 0.0, WANT_STABILITY, steps, 1e-6)
        if out[0] != 0:
            return False, q[:n].copy(), np.nan, np.nan, out[2]
        steps = out[17]
        res = out[4] - alpha_cmd
        if np.max(np.abs(res)) < TOL:
            return True, q[:n].copy(), out[6], out[7], out[2]
        d = _solve_linear(out[8], res.reshape(n, 1))[:, 0]
        nd = math.sqrt(np.sum(d * d))
        if not np.isfinite(nd):
            break
        if nd > MAX_NEWTON_STEP:
            d *= MAX_NEWTON_STEP / nd
        q[:n] -= d
    return False, q[:n].copy(), out[6], out[7], out[2]


@njit(cache=True)
def follow(P, psi0, r0, alpha0, r1, alpha1, h_max):
    """Continue the equilibrium ψ_L = psi0 at (alpha0, r0) to the command (alpha1, r1), linearly interpolated.

    Returns (ok, ψ_L, S, min det Ψ, p_tip).  On failure these describe the last good configuration reached on
    the branch with the finest sub-stepping (p_tip NaN if none was).
    """
    for split in range(MAX_SPLIT + 1):
        parts = 1 << split
        psi = psi0.copy()
        last = (False, psi0.copy(), np.nan, np.nan, np.full(3, np.nan))
        ok = True
        for k in range(1, parts + 1):
            w = k / parts
            conv, nxt, S, md, tip = newton_alpha(P, psi, r0 + w * (r1 - r0), alpha0 + w * (alpha1 - alpha0),
                                                 h_max)
            if (not conv) or not (S > 0.0) or not (md > 0.0) or math.sqrt(np.sum((nxt - psi) ** 2)) > JUMP:
                ok = False
                break
            psi = nxt
            last = (True, nxt, S, md, tip)
        if ok:
            return last
    return False, last[1], last[2], last[3], last[4]


@njit(cache=True)
def land(P, psi_from, r, alpha_cmd, exclude, direction, h_max):
    """Where a snap lands: the stable ψ_L with α(ψ_L, β(r)) = α_cmd nearest to psi_from, farther than
    SAME_BRANCH from ``exclude`` (k, N) (the branch left) and ahead along ``direction`` (N,) — the way the
    configuration was moving into the fold, where the vanished energy barrier was.  Candidates behind are used
    only if none is ahead.  Multi-start Newton over relative tip angles.

    Returns (found, ψ_L, S, min det Ψ, p_tip).
    """
    n = P.shape[0]
    side = 2 * SPAN + 1
    total = side ** (n - 1)
    found = False
    best_d = np.inf
    best = (False, psi_from.copy(), np.nan, np.nan, np.zeros(3))
    found_b = False
    best_db = np.inf
    best_b = (False, psi_from.copy(), np.nan, np.nan, np.zeros(3))
    start = np.empty(n)
    for idx in range(total):
        start[:] = psi_from
        rem = idx
        for i in range(1, n):
            start[i] += ((rem % side) - SPAN) * GRID
            rem //= side
        conv, psi, S, md, tip = newton_alpha(P, start, r, alpha_cmd, h_max)
        if not conv or not (S > 0.0) or not (md > 0.0):
            continue
        far = True
        for e in range(exclude.shape[0]):
            if math.sqrt(np.sum((psi - exclude[e]) ** 2)) < SAME_BRANCH:
                far = False
        if not far:
            continue
        d = math.sqrt(np.sum((psi - psi_from) ** 2))
        if np.sum((psi - psi_from) * direction) > 0.0:
            if d < best_d:
                best_d = d
                found = True
                best = (True, psi, S, md, tip)
        elif d < best_db:
            best_db = d
            found_b = True
            best_b = (True, psi, S, md, tip)
    if found:
        return best
    if found_b:
        return best_b
    return False, psi_from.copy(), np.nan, np.nan, np.zeros(3)


@dataclass(frozen=True)
class SnapEvent:
    """One snap: when, from which configuration to which (q = [ψ_L (rad), r (m)]), and the tip jump [m]."""

    time: float
    q_before: np.ndarray
    q_after: np.ndarray
    tip_before: np.ndarray
    tip_after: np.ndarray
    stability_after: float
    rule: str = LANDING_RULE

    @property
    def tip_jump(self) -> float:
        """|Δp_tip| [m]."""
        return float(np.linalg.norm(self.tip_after - self.tip_before))

    def relative_angles(self) -> tuple[np.ndarray, np.ndarray]:
        """(θ before, θ after): relative tip angles θ_i = ψ_i − ψ_1, i ≥ 2, wrapped to (−π, π] [rad]."""
        n = len(self.q_before) // 2
        wrap = lambda q: np.angle(np.exp(1j * (q[1:n] - q[0])))
        return wrap(self.q_before), wrap(self.q_after)

    def to_dict(self) -> dict:
        return {"time_s": self.time, "q_before": self.q_before.tolist(), "q_after": self.q_after.tolist(),
                "tip_before_mm": (self.tip_before * 1e3).tolist(), "tip_after_mm": (self.tip_after * 1e3).tolist(),
                "tip_jump_mm": self.tip_jump * 1e3, "stability_after": self.stability_after, "rule": self.rule}


@dataclass
class Plant:
    """The physical robot of one tube set, starting where the model starts (q0 (2N,) = [ψ_L, r]).

    Call :meth:`update` once per control step with the model's joints, its actuator angles α (N,) [rad] and its S.
    ``q`` is the physical configuration [ψ_L^phys, r], ``tip`` its tip [m], ``stability`` its S.
    """

    tubes: object
    q0: np.ndarray
    max_step: float = DEFAULT_STEP
    events: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self.tubes = as_tube_set(self.tubes)
        self._P = self.tubes.params
        self.q = np.array(self.q0, dtype=np.float64)
        n = self.tubes.n
        out = kernel(self._P, self.q, self.max_step, 0.0, WANT_STABILITY, np.empty(0, np.int64), 1e-6)
        if out[0] != 0:
            raise ValueError("plant start pose is invalid")
        self.alpha = out[4].copy()
        self.tip = out[2].copy()
        self.stability = float(out[6])
        self.coincident = True
        self._n = n

    def update(self, time: float, q_model: np.ndarray, alpha_cmd: np.ndarray, stability_model: float,
               tip_model: np.ndarray) -> SnapEvent | None:
        """Move the physical robot to the command (α_cmd, β(r_model)); return the snap event if it snapped."""
        n = self._n
        r = np.asarray(q_model[n:], dtype=np.float64)
        alpha_cmd = np.asarray(alpha_cmd, dtype=np.float64)
        if self.coincident:
            if stability_model > 0.0:
                self.q = np.array(q_model, dtype=np.float64)
                self.alpha, self.tip, self.stability = alpha_cmd.copy(), np.array(tip_model), float(stability_model)
                return None
            # the model crossed S = 0: the branch ended between the last step and this one
            before = self.q.copy()
            tip_before = self.tip.copy()
            ok, psi_old, S_old, md_old, _ = newton_alpha(self._P, before[:n], r, alpha_cmd, self.max_step)
            exclude = [before[:n], np.asarray(q_model[:n], float)]
            if ok and S_old > 0 and md_old > 0:
                exclude.append(psi_old)
            start = np.asarray(q_model[:n], dtype=np.float64)
            direction = start - before[:n]
        else:
            return self.command(time, r, alpha_cmd, q_model)
        return self._snap(time, before, tip_before, start, r, alpha_cmd, exclude, direction)

    def command(self, time: float, r: np.ndarray, alpha_cmd: np.ndarray, q_model: np.ndarray | None = None
                ) -> SnapEvent | None:
        """Drive the actuators directly to (α_cmd (N,) [rad], β(r)): continuation, and a snap if the branch ends.

        If ``q_model`` is given and the robot arrives on it, plant and model coincide again.
        """
        n = self._n
        r = np.asarray(r, dtype=np.float64)
        alpha_cmd = np.asarray(alpha_cmd, dtype=np.float64)
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(alpha_cmd))) or r.shape != (n,) or \
                alpha_cmd.shape != (n,):
            raise ValueError(f"actuator command needs {n} finite angles and {n} finite lengths")
        ok, psi, S, md, tip = follow(self._P, self.q[:n], self.q[n:], self.alpha, r, alpha_cmd, self.max_step)
        if ok:
            self.q = np.r_[psi, r]
            self.alpha, self.tip, self.stability = alpha_cmd.copy(), tip, float(S)
            if q_model is not None and np.allclose(self.q, q_model, rtol=0.0, atol=1e-9):
                self.coincident = True
            return None
        self.coincident = False
        # the last good configuration is the boundary of the branch; the robot leaves it
        tip_before = tip if np.all(np.isfinite(tip)) else self.tip.copy()
        ev = self._snap(time, np.r_[psi, self.q[n:]], tip_before, psi, r, alpha_cmd, [psi], psi - self.q[:n])
        if q_model is not None and np.max(np.abs(self.q - q_model)) < 1e-7:
            self.coincident = True  # it landed on the model's own equilibrium: they coincide again
        return ev

    def _snap(self, time, before, tip_before, start, r, alpha_cmd, exclude, direction) -> SnapEvent:
        found, psi, S, md, tip = land(self._P, start, r, alpha_cmd, np.array(exclude),
                                      np.asarray(direction, dtype=np.float64), self.max_step)
        if not found:
            raise RuntimeError(f"the physical robot lost its branch at t = {time:.3f} s and no stable "
                               f"configuration with the commanded actuator angles was found")
        self.q = np.r_[psi, r]
        self.alpha, self.tip, self.stability = alpha_cmd.copy(), tip, float(S)
        self.coincident = False
        ev = SnapEvent(float(time), before, self.q.copy(), tip_before, tip.copy(), float(S))
        self.events.append(ev)
        return ev
