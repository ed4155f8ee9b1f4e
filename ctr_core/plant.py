"""The physical robot: follows its equilibrium at the commanded actuators and snaps when that branch ends.

The controller integrates a *model* q = [ψ_L, r] and sends the actuators (α, β) = (α(q), β(r)) to the robot
(paper §2.5, eq 2).  The real robot holds some equilibrium ψ_L^phys with α(ψ_L^phys, β) = α_cmd.  At a given
(α, β) there can be several such equilibria (Fig. 5): one stable branch ends where S = det ∂α/∂ψ_L reaches 0
(a fold), and past it the robot snaps to another stable equilibrium with the same actuator angles (§3.1.3).

Rules (docs/plant.md):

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
import time as _time
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .kinematics import DEFAULT_STEP, WANT_STABILITY, kernel
from .kinematics.linalg import det, put, solve_linear
from .tubes import as_tube_set

__all__ = [
    "Plant",
    "SnapEvent",
    "newton_alpha",
    "follow",
    "land",
    "land_chunk",
    "search_chunk",
    "LANDING_RULE",
    "LAND_BUDGET",
]

TOL = 1e-10  # |α(ψ) − α_cmd|_∞ at convergence [rad]
MAX_ITER = 40
MAX_NEWTON_STEP = 0.5  # a Newton update is scaled down to at most this norm [rad]
LAND_BUDGET = 100  # kernel solves of the landing search per control period in the real-time loop (≈ 2 ms)
JUMP = 0.3  # a continuation sub-step moving ψ_L further than this [rad] has left its branch
MAX_SPLIT = 6  # continuation sub-steps down to 1/2**6 of a command
# A continuation sub-step coarser than the finest that has not converged in this many Newton iterations is
# halved: one that does not converge runs all MAX_ITER otherwise.  In 18,000 periods of a random operator (3,812
# continuation commands: unaware snaps, compliance modes) every command's Newton that converged took at most 9.
FOLLOW_ITER = 16
GRID = math.pi / 4  # multi-start spacing of the relative tip angles [rad]
SPAN = 8  # ± SPAN · GRID = ± 2π
SAME_BRANCH = 1e-2  # candidates closer than this [rad] to the branch the robot left are that branch
LANDING_RULE = (
    "nearest stable equilibrium (Euclidean in psi_L) with the same actuator angles, other than the "
    "branch left, ahead in the direction psi_L moved into the fold; candidates within +-2 pi of relative "
    "tip angle: Newton from the pi/4 grid cells that bracket the command (from every grid node if "
    f"none does); searched over successive control periods (at most {LAND_BUDGET} solves each)"
)


@njit(cache=True, inline="always")
def _newton(P, psi0, r, alpha_cmd, h_max, max_iter=MAX_ITER):
    """:func:`newton_alpha` within ``max_iter`` iterations, which also returns the number of kernel solves it used
    (the landing budget's unit)."""
    n = P.shape[0]
    q = np.empty(2 * n)
    put(q, 0, psi0)
    put(q, n, r)
    steps = np.empty(0, dtype=np.int64)
    used = 0
    for _ in range(max_iter + 1):
        sol = kernel(P, q, h_max, 0.0, np.int64(WANT_STABILITY), steps, 1e-6)
        used += 1
        if sol.code != 0:
            return False, q[:n].copy(), np.nan, np.nan, sol.tip_position, used
        steps = sol.steps
        res = sol.alpha - alpha_cmd
        if np.max(np.abs(res)) < TOL:
            return True, q[:n].copy(), sol.S, sol.min_det, sol.tip_position, used
        d = solve_linear(sol.A, res.reshape(n, 1))[:, 0]
        nd = math.sqrt(np.sum(d * d))
        if not np.isfinite(nd):
            break
        if nd > MAX_NEWTON_STEP:
            d *= MAX_NEWTON_STEP / nd
        q[:n] -= d
    return False, q[:n].copy(), sol.S, sol.min_det, sol.tip_position, used


@njit(cache=True, inline="always")
def newton_alpha(P, psi0, r, alpha_cmd, h_max):
    """Solve α(ψ_L, β(r)) = α_cmd (N,) [rad] for ψ_L (N,) by Newton from psi0, with A = ∂α/∂ψ_L.

    Returns (converged, ψ_L (N,), S, min det Ψ, p_tip (3,) [m]) at the last iterate.
    """
    conv, psi, S, md, tip, _used = _newton(P, psi0, r, alpha_cmd, h_max)
    return conv, psi, S, md, tip


@njit(cache=True)
def follow(P, psi0, r0, alpha0, r1, alpha1, h_max):
    """Continue the equilibrium ψ_L = psi0 at (alpha0, r0) to the command (alpha1, r1), linearly interpolated.

    Adaptive continuation: a sub-step (a Newton solve at the next fraction w of the command) that fails (no
    convergence, S ≤ 0, a conjugate point, or ψ_L moving more than JUMP) is halved, down to 1/2**MAX_SPLIT of the
    command, and the walk goes on from the last good point.  Each fraction tried is k/2**s, as a restart from psi0
    with 2**s equal sub-steps would try it, but the part of the branch already walked is not walked again, and a
    sub-step coarser than the finest gives up after FOLLOW_ITER Newton iterations.  At a fold, where every level
    fails, those restarts and failing Newtons of MAX_ITER + 1 solves each had made a snap's first period the
    longest of the loop (15–32 ms at 200 Hz on this machine, against 2–3 ms for a period of the landing search).

    Returns (ok, ψ_L, S, min det Ψ, p_tip).  On failure these describe the last good configuration reached, at
    the finest sub-step (p_tip NaN if none was).
    """
    psi = psi0.copy()
    last = (False, psi0.copy(), np.nan, np.nan, np.full(3, np.nan))
    w, h = 0.0, 1.0  # the fraction of the command reached and the sub-step (powers of 2: exact in binary)
    h_min = 1.0 / (1 << MAX_SPLIT)
    while w < 1.0:
        w1 = min(w + h, 1.0)
        r_w, alpha_w = r0 + w1 * (r1 - r0), alpha0 + w1 * (alpha1 - alpha0)
        conv, nxt, S, md, tip, _used = _newton(P, psi, r_w, alpha_w, h_max, FOLLOW_ITER if h > h_min else MAX_ITER)
        if conv and S > 0.0 and md > 0.0 and math.sqrt(np.sum((nxt - psi) ** 2)) <= JUMP:
            psi, w = nxt, w1
            last = (True, nxt, S, md, tip)
        elif h > h_min:
            h *= 0.5
        else:
            return False, last[1], last[2], last[3], last[4]
    return last


@njit(cache=True, inline="always")
def land_chunk(P, psi_from, r, alpha_cmd, exclude, direction, h_max, idx, budget, best, best_b):
    """The widened landing search: Newton from every grid node (ψ_1 fixed, ψ_i + k·GRID for i ≥ 2, |k| ≤ SPAN)
    from node ``idx`` on, until about ``budget`` kernel solves are spent (the start in progress is finished).

    ``best`` (ahead of the fold) and ``best_b`` (behind it), each (7 + N,) = [found, distance, S, min det Ψ,
    p_tip (3), ψ_L (N)], hold the nearest candidates so far and are updated in place.
    Returns (next node number, solves used).
    """
    n = P.shape[0]
    side = 2 * SPAN + 1
    total = side ** (n - 1)
    used = 0
    start = np.empty(n)
    while idx < total and used < budget:
        put(start, 0, psi_from)
        rem = idx
        for i in range(1, n):
            start[i] += ((rem % side) - SPAN) * GRID
            rem //= side
        idx += 1
        conv, psi, S, md, tip, its = _newton(P, start, r, alpha_cmd, h_max)
        used += its
        _keep(conv, psi, S, md, tip, exclude, psi_from, direction, best, best_b)
    return idx, used


@njit(cache=True, inline="always")
def grid_alpha(P, psi_from, r, h_max, idx, budget, out):
    """Actuator angles α (N,) at the multi-start grid nodes (ψ_1 fixed, ψ_i + k·GRID for i ≥ 2, |k| ≤ SPAN), from
    node ``idx`` on, one stability solve each, at most ``budget``; rows of ``out`` (side**(N-1), N) are filled
    (NaN where the pose is invalid).  Returns the next node number."""
    n = P.shape[0]
    side = 2 * SPAN + 1
    total = side ** (n - 1)
    q = np.empty(2 * n)
    put(q, n, r)
    used = 0
    steps = np.empty(0, dtype=np.int64)
    while idx < total and used < budget:
        put(q, 0, psi_from)
        rem = idx
        for i in range(1, n):
            q[i] += ((rem % side) - SPAN) * GRID
            rem //= side
        sol = kernel(P, q, h_max, 0.0, np.int64(WANT_STABILITY), steps, 1e-6)
        if sol.code == 0:
            put(out[idx], 0, sol.alpha)
            steps = sol.steps
        else:
            out[idx, :] = np.nan
        used += 1
        idx += 1
    return idx


@njit(cache=True)
def bracket(psi_from, alpha_grid, alpha_cmd):
    """Newton starts (k, N) from the grid simplices whose image contains the commanded relative actuator angles.

    The grid cells over the relative tip angles are split into Kuhn simplices (d! per cell, d = N − 1); on each,
    α − α_1 is interpolated linearly, and where the commanded α_cmd − α_cmd,1 lies inside, the interpolated ψ_L
    (shifted by the rigid rotation that matches α_1) is a start.  Relative actuator angles depend on the relative
    tip angles only, and α is unwrapped, so windings are separate points of the grid."""
    n = psi_from.shape[0]
    d = n - 1
    side = 2 * SPAN + 1
    cells = (side - 1) ** d
    # permutations of 0..d-1 (Heap's algorithm), one Kuhn simplex each
    nperm = 1
    for k in range(2, d + 1):
        nperm *= k
    perms = np.empty((nperm, d), dtype=np.int64)
    cur = np.arange(d)
    c = np.zeros(d, dtype=np.int64)
    perms[0] = cur
    k = 1
    i = 0
    while i < d and k < nperm:
        if c[i] < i:
            if i % 2 == 0:
                cur[0], cur[i] = cur[i], cur[0]
            else:
                cur[c[i]], cur[i] = cur[i], cur[c[i]]
            perms[k] = cur
            k += 1
            c[i] += 1
            i = 0
        else:
            c[i] = 0
            i += 1
    target = np.empty(d)
    for j in range(d):
        target[j] = alpha_cmd[j + 1] - alpha_cmd[0]
    starts = np.empty((0, n))
    found = []
    corner = np.empty(d, dtype=np.int64)
    vert = np.empty((d + 1, d), dtype=np.int64)
    phi = np.empty((d + 1, d))
    a1 = np.empty(d + 1)
    M = np.empty((d, d))
    for cell in range(cells):
        rem = cell
        for j in range(d):
            corner[j] = rem % (side - 1)
            rem //= side - 1
        for pmt in range(nperm):
            ok = True
            for v in range(d + 1):
                for j in range(d):
                    vert[v, j] = corner[j]
                if v > 0:
                    for w in range(v):
                        vert[v, perms[pmt, w]] += 1
                node = 0
                mul = 1
                for j in range(d):
                    node += vert[v, j] * mul
                    mul *= side
                if not np.isfinite(alpha_grid[node, 0]):
                    ok = False
                    break
                a1[v] = alpha_grid[node, 0]
                for j in range(d):
                    phi[v, j] = alpha_grid[node, j + 1] - alpha_grid[node, 0]
            if not ok:
                continue
            for j in range(d):
                for v in range(d):
                    M[j, v] = phi[v + 1, j] - phi[0, j]
            rhs = (target - phi[0]).reshape(d, 1)
            if abs(det(M.copy(), d)) < 1e-14:
                continue
            lam = solve_linear(M.copy(), rhs)[:, 0]
            s = 0.0
            inside = True
            for v in range(d):
                s += lam[v]
                if lam[v] < -1e-9:
                    inside = False
            if not inside or s > 1.0 + 1e-9:
                continue
            w0 = 1.0 - s
            st = np.empty(n)
            st[0] = psi_from[0]
            alpha1 = w0 * a1[0]
            for v in range(d):
                alpha1 += lam[v] * a1[v + 1]
            for j in range(d):
                x = w0 * vert[0, j]
                for v in range(d):
                    x += lam[v] * vert[v + 1, j]
                st[j + 1] = psi_from[j + 1] + (x - SPAN) * GRID
            st += alpha_cmd[0] - alpha1  # the rigid rotation that matches α_1
            found.append(st)
    if len(found):
        starts = np.empty((len(found), n))
        for k in range(len(found)):
            starts[k] = found[k]
    return starts


@njit(cache=True, inline="always")
def refine(P, starts, r, alpha_cmd, exclude, psi_from, direction, h_max, idx, budget, best, best_b):
    """Newton (:func:`newton_alpha`) from ``starts`` (k, N) number ``idx`` on, within about ``budget`` solves,
    keeping the nearest stable candidates ahead / behind the fold in ``best`` / ``best_b`` (see land_chunk).
    Returns (next start number, solves used)."""
    used = 0
    while idx < starts.shape[0] and used < budget:
        conv, psi, S, md, tip, its = _newton(P, starts[idx], r, alpha_cmd, h_max)
        idx += 1
        used += its
        _keep(conv, psi, S, md, tip, exclude, psi_from, direction, best, best_b)
    return idx, used


@njit(cache=True, inline="always")
def _keep(conv, psi, S, md, tip, exclude, psi_from, direction, best, best_b):
    if not conv or not (S > 0.0) or not (md > 0.0):
        return
    for e in range(exclude.shape[0]):
        if math.sqrt(np.sum((psi - exclude[e]) ** 2)) < SAME_BRANCH:
            return
    d = math.sqrt(np.sum((psi - psi_from) ** 2))
    slot = best if np.sum((psi - psi_from) * direction) > 0.0 else best_b
    if slot[0] == 0.0 or d < slot[1]:
        slot[0] = 1.0
        slot[1] = d
        slot[2] = S
        slot[3] = md
        put(slot, 4, tip)
        put(slot, 7, psi)


@njit(cache=True)
def search_chunk(P, phase, psi_from, r, alpha_cmd, exclude, direction, h_max, idx, budget, grid, starts, best, best_b):
    """One piece of the landing search (:class:`_Search`) from item ``idx`` on, within about ``budget`` solves:
    ``phase`` 0 fills ``grid`` (:func:`grid_alpha`), 1 runs Newton from ``starts`` (:func:`refine`), 2 from every
    grid node (:func:`land_chunk`).  Returns (next item, solves used).

    The one compiled entry point of the search: its three phases (inlined here) link the kernel once, where three
    entry points linked and generated machine code for it three times on a first start."""
    if phase == 0:
        nxt = grid_alpha(P, psi_from, r, h_max, idx, budget, grid)
        return nxt, nxt - idx
    if phase == 1:
        return refine(P, starts, r, alpha_cmd, exclude, psi_from, direction, h_max, idx, budget, best, best_b)
    return land_chunk(P, psi_from, r, alpha_cmd, exclude, direction, h_max, idx, budget, best, best_b)


def land(P, psi_from, r, alpha_cmd, exclude, direction, h_max):
    """Where a snap lands: the stable ψ_L with α(ψ_L, β(r)) = α_cmd nearest to psi_from, farther than
    SAME_BRANCH from ``exclude`` (k, N) (the branch left) and ahead along ``direction`` (N,) — the way the
    configuration was moving into the fold, where the vanished energy barrier was.  Candidates behind are used
    only if none is ahead.  The whole search at once (the Plant spreads it over control periods): see _Search.

    Returns (found, ψ_L, S, min det Ψ, p_tip).
    """
    search = _Search(psi_from, r, alpha_cmd, exclude, direction)
    while not search.step(P, h_max, budget=10**9):
        pass
    return search.result()


class _Search:
    """A landing search, resumable across control periods.  Candidates are the solutions of α(ψ_L, β) = α_cmd
    within ±2π of ψ_from in the relative tip angles:

    1. α on the π/4 grid of relative tip angles (one solve per node, :func:`grid_alpha`);
    2. Newton from every grid simplex whose image brackets the command (:func:`bracket`, :func:`refine`);
    3. only if that finds no stable candidate: Newton from every grid node (:func:`land_chunk`, the widened search).
    """

    def __init__(self, psi_from, r, alpha_cmd, exclude, direction):
        n = len(psi_from)
        self.psi_from = np.array(psi_from, dtype=np.float64)
        self.r = np.array(r, dtype=np.float64)
        self.alpha_cmd = np.array(alpha_cmd, dtype=np.float64)
        self.exclude = np.array(exclude, dtype=np.float64).reshape(-1, n)
        self.direction = np.array(direction, dtype=np.float64)
        self.best = np.zeros(7 + n)
        self.best_b = np.zeros(7 + n)
        self.total = (2 * SPAN + 1) ** (n - 1)
        self.grid = np.full((self.total, n), np.nan)
        self.phase = 0
        self.idx = 0
        self.starts = np.empty((0, n))  # Newton starts of phase 1 (bracket)

    def step(self, P, h_max, budget) -> bool:
        """Spend about ``budget`` kernel solves (``last_spent``: how many; a Newton run in progress is finished, so
        at most budget + MAX_ITER + 1); True when the search is over."""
        spent = 0
        self.last_spent = 0
        while spent < budget:
            self.idx, used = search_chunk(
                P, self.phase, self.psi_from, self.r, self.alpha_cmd, self.exclude, self.direction, h_max,
                self.idx, budget - spent, self.grid, self.starts, self.best, self.best_b,
            )  # fmt: skip
            spent += used
            self.last_spent = spent
            if self.phase == 0 and self.idx >= self.total:
                self.starts = bracket(self.psi_from, self.grid, self.alpha_cmd)
                self.phase, self.idx = 1, 0
            elif self.phase == 1 and self.idx >= len(self.starts):
                if self.best[0] or self.best_b[0]:
                    return True
                self.phase, self.idx = 2, 0  # nothing bracketed: widen to Newton from every grid node
            elif self.phase == 2 and self.idx >= self.total:
                return True
        return False

    def result(self):
        """(found, ψ_L, S, min det Ψ, p_tip) of the landing: the nearest candidate ahead, else behind."""
        for slot in (self.best, self.best_b):
            if slot[0]:
                return True, slot[7:].copy(), float(slot[2]), float(slot[3]), slot[4:7].copy()
        return False, self.psi_from.copy(), np.nan, np.nan, np.zeros(3)


@dataclass(frozen=True)
class SnapEvent:
    """One snap: when the branch ended and when the robot had landed [s], from which configuration to which
    (q = [ψ_L (rad), r (m)]; ``q_after`` is the landing at the actuator command of ``time``), the tip jump [m]."""

    time: float
    q_before: np.ndarray
    q_after: np.ndarray
    tip_before: np.ndarray
    tip_after: np.ndarray
    stability_after: float
    landed_time: float = math.nan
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
        """SI, with the unit in each name (rad, m, s)."""
        n = len(self.q_before) // 2
        return {
            "time_s": self.time,
            "landed_time_s": self.landed_time,
            "psi_before_rad": self.q_before[:n].tolist(),
            "r_before_m": self.q_before[n:].tolist(),
            "psi_after_rad": self.q_after[:n].tolist(),
            "r_after_m": self.q_after[n:].tolist(),
            "tip_before_m": self.tip_before.tolist(),
            "tip_after_m": self.tip_after.tolist(),
            "tip_jump_m": self.tip_jump,
            "stability_after": self.stability_after,
            "rule": self.rule,
        }

    def to_display(self) -> dict:
        """The same in the units of the API and the page (deg, mm, s)."""
        n = len(self.q_before) // 2
        return {
            "time_s": self.time,
            "landed_time_s": self.landed_time,
            "psi_before_deg": np.degrees(self.q_before[:n]).tolist(),
            "r_before_mm": (self.q_before[n:] * 1e3).tolist(),
            "psi_after_deg": np.degrees(self.q_after[:n]).tolist(),
            "r_after_mm": (self.q_after[n:] * 1e3).tolist(),
            "tip_before_mm": (self.tip_before * 1e3).tolist(),
            "tip_after_mm": (self.tip_after * 1e3).tolist(),
            "tip_jump_mm": self.tip_jump * 1e3,
            "stability_after": self.stability_after,
            "rule": self.rule,
        }


@dataclass
class Plant:
    """The physical robot of one tube set, starting where the model starts (q0 (2N,) = [ψ_L, r]).

    Call :meth:`update` once per control step with the model's joints, its actuator angles α (N,) [rad] and its S.
    ``q`` is the physical configuration [ψ_L^phys, r], ``tip`` its tip [m], ``stability`` its S.

    A snap takes time: the landing search (:func:`land`) spends at most ``budget`` kernel solves per control
    period (``LAND_BUDGET``, about 2 ms, so a snap step fits the 5 ms period), and the robot is *in transit*
    (``snapping``; drawn where it left its branch) until the search is over.  It then lands at the actuator command
    of the moment the branch ended and follows its new branch to the present command.  The count of solves is
    deterministic, so a run gives the same snaps live and offline (the live loop lowers ``budget`` on a machine too
    slow for 2 ms, using ``last_search``: the transit then lasts longer, the landing is searched as before;
    app/live/control/period.py).  ``budget=None`` searches in one call.  If no
    landing exists at that command, the search starts again at the present one (``landing_retries`` counts it):
    the robot stays in transit, the loop goes on.
    """

    tubes: object
    q0: np.ndarray
    max_step: float = DEFAULT_STEP
    budget: int | None = None
    events: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self.tubes = as_tube_set(self.tubes)
        self._P = self.tubes.params
        self.q = np.array(self.q0, dtype=np.float64)
        n = self.tubes.n
        sol = kernel(self._P, self.q, self.max_step, 0.0, WANT_STABILITY, np.empty(0, np.int64), 1e-6)
        if sol.code != 0:
            raise ValueError("plant start pose is invalid")
        self.alpha = sol.alpha.copy()
        self.tip = sol.tip_position.copy()
        self.stability = float(sol.S)
        self.coincident = True
        self.landing_retries = 0
        self.last_search: tuple[int, float] | None = None  # the last landing search step: (solves, seconds of wall)
        self._n = n
        self._search: _Search | None = None
        self._snap_from = None

    @property
    def snapping(self) -> bool:
        """True while a snap is in transit (the landing search is running)."""
        return self._search is not None

    def update(
        self, time: float, q_model: np.ndarray, alpha_cmd: np.ndarray, stability_model: float, tip_model: np.ndarray
    ) -> SnapEvent | None:
        """Move the physical robot to the command (α_cmd, β(r_model)); return the snap event when one lands."""
        n = self._n
        r = np.asarray(q_model[n:], dtype=np.float64)
        alpha_cmd = np.asarray(alpha_cmd, dtype=np.float64)
        if self._search is not None or not self.coincident:
            return self.command(time, r, alpha_cmd, q_model)
        if stability_model > 0.0:
            self.q = np.array(q_model, dtype=np.float64)
            self.alpha, self.tip, self.stability = alpha_cmd.copy(), np.array(tip_model), float(stability_model)
            return None
        # the model crossed S = 0: the branch ended between the last step and this one
        before = self.q.copy()
        ok, psi_old, S_old, md_old, _ = newton_alpha(self._P, before[:n], r, alpha_cmd, self.max_step)
        exclude = [before[:n], np.asarray(q_model[:n], float)]
        if ok and S_old > 0 and md_old > 0:
            exclude.append(psi_old)
        start = np.asarray(q_model[:n], dtype=np.float64)
        return self._begin_snap(
            time, before, self.tip.copy(), start, r, alpha_cmd, exclude, start - before[:n], q_model
        )

    def command(
        self, time: float, r: np.ndarray, alpha_cmd: np.ndarray, q_model: np.ndarray | None = None
    ) -> SnapEvent | None:
        """Drive the actuators directly to (α_cmd (N,) [rad], β(r)): continuation, and a snap if the branch ends.

        If ``q_model`` is given and the robot arrives on it, plant and model coincide again.
        """
        n = self._n
        r = np.asarray(r, dtype=np.float64)
        alpha_cmd = np.asarray(alpha_cmd, dtype=np.float64)
        if not (np.isfinite(r).all() and np.isfinite(alpha_cmd).all()) or r.shape != (n,) or alpha_cmd.shape != (n,):
            raise ValueError(f"actuator command needs {n} finite angles and {n} finite lengths")
        if self._search is not None:
            return self._continue_landing(time, r, alpha_cmd, q_model)
        ok, psi, S, md, tip = follow(self._P, self.q[:n], self.q[n:], self.alpha, r, alpha_cmd, self.max_step)
        if ok:
            self.q = np.concatenate((psi, r))
            self.alpha, self.tip, self.stability = alpha_cmd.copy(), tip, float(S)
            if q_model is not None and float(np.abs(self.q - q_model).max()) <= 1e-9:  # NaN: not coincident
                self.coincident = True
            return None
        # the last good configuration is the boundary of the branch; the robot leaves it
        tip_before = tip if np.all(np.isfinite(tip)) else self.tip.copy()
        return self._begin_snap(
            time, np.r_[psi, self.q[n:]], tip_before, psi, r, alpha_cmd, [psi], psi - self.q[:n], q_model
        )

    def resync(self) -> np.ndarray:
        """The physical configuration as a robot with tip sensing would measure it (2N,), for the model to take;
        afterwards plant and model coincide.  Not while a snap is in transit (ValueError)."""
        if self._search is not None:
            raise ValueError("the robot is snapping; re-sync once it has landed")
        self.coincident = True
        return self.q.copy()

    def _begin_snap(self, time, before, tip_before, start, r, alpha_cmd, exclude, direction, q_model):
        self.coincident = False
        self._search = _Search(start, r, alpha_cmd, exclude, direction)
        self._snap_from = (float(time), np.array(before, dtype=np.float64), np.array(tip_before, dtype=np.float64))
        self.q = self._snap_from[1].copy()  # in transit: drawn where it left its branch
        self.tip = self._snap_from[2].copy()
        return self._continue_landing(time, r, alpha_cmd, q_model)

    def _continue_landing(self, time, r, alpha_cmd, q_model) -> SnapEvent | None:
        search = self._search
        t0 = _time.perf_counter()
        done = search.step(self._P, self.max_step, 10**9 if self.budget is None else self.budget)
        self.last_search = (search.last_spent, _time.perf_counter() - t0)
        if not done:
            return None
        self._search = None
        found, psi, S, md, tip = search.result()
        t0, before, tip_before = self._snap_from
        if not found:  # nowhere to land at that command: look again at the present one
            self.landing_retries += 1
            self._search = _Search(search.psi_from, r, alpha_cmd, search.exclude, search.direction)
            return None
        self.q = np.r_[psi, search.r]
        self.alpha, self.tip, self.stability = search.alpha_cmd.copy(), tip, float(S)
        ev = SnapEvent(t0, before, self.q.copy(), tip_before, tip.copy(), float(S), float(time))
        self.events.append(ev)
        if not (np.array_equal(search.r, r) and np.array_equal(search.alpha_cmd, alpha_cmd)):
            later = self.command(time, r, alpha_cmd, q_model)  # on along the new branch to the present command
            ev = later or ev
        if q_model is not None and self._search is None and np.max(np.abs(self.q - q_model)) < 1e-7:
            self.coincident = True  # it landed on the model's own equilibrium: they coincide again
        return ev
