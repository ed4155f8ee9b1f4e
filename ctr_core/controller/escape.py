"""A way out of a trap, beyond the paper: a stable joint path back to the unwound home, planned while the robot holds.

In stability-aware mode a robot can settle short of a target it can reach: held between the stability barrier of
eq 15 (φ_s of eq 24 well above 0) and a joint limit, or by the barrier alone (:class:`ctr_core.controller.reach
.Monitor` names what holds it).  The law is local: from there, every rate that lowers the tracking error lowers S
into the barrier.  Raising S* while the tip holds its place (the law's own null-space motion) and driving the tip
to the home tip both lead back to the same trap on the Table 3 robot; straight joint paths to home cross S = 0.
(Before any of this the Monitor gives the law 1 ms Euler sub-steps, in place: a hold of the 5 ms step is left that
way; only a hold of the law itself comes here.)

So a held robot plans, in joint space, a path to the **unwound home** — every tube at one common angle (the nearest
copy of tube 1's angle, each tube turning by at most 180°: S and the shape depend only on the relative angles, and a
common rotation only turns the robot about z), and r at home — along which S stays above ``floor`` = max(S*, 0) +
``MARGIN`` (or halfway from there to the present S when that is closer) at every point checked, and no conjugate
point appears (the guard's own test, :func:`ctr_core.controller.guard.advance`).  The planner is RRT-connect
(Kuffner & LaValle 2000) in the time metric x = q / rate (``RATE_PSI``, ``RATE_R``: one unit is one second of motion
at the escape's speed), with edges checked every ``CHECK`` and r within its limits.  It runs ``EVALS`` stability
solves per control period, so no period is longer for it (the robot holds still meanwhile, where the path starts),
and with fixed seeds, so a run is reproducible.  The robot then follows the path at the escape's speed (every point
checked once more before it is taken) and the law resumes at home, from where it drives to the target again.  One
way out per target: held again, the Monitor says so, and that no way out through home reached the target.

Units: SI (q (2N,) in rad and m, S raw).
"""

from __future__ import annotations

import math

import numpy as np

from ..kinematics import SKIP_TIP, WANT_STABILITY, kernel

__all__ = ["WayOut", "MARGIN", "RATE_PSI", "RATE_R", "CHECK", "STEP", "EVALS", "MAX_NODES", "unwound_home"]

MARGIN = 0.05  # S above S* kept along the path (S raw: Gilbert's measure of docs/model.md)
RATE_PSI = math.radians(90.0)  # [rad/s] the escape's speed in ψ (one unit of the metric is one second of motion)
RATE_R = 10e-3  # [m/s] the escape's speed in r
CHECK = 0.01  # metric units between the points an edge is checked at (0.9° and 0.1 mm)
STEP = 0.05  # metric units: the longest edge the tree grows by
EVALS = 16  # stability solves per control period of 5 ms
MAX_NODES = 4000  # nodes of the two trees together after which the planner gives up (nearest: ~30 µs)
_EMPTY = np.empty(0, np.int64)


def unwound_home(q: np.ndarray, r_home: np.ndarray) -> np.ndarray:
    """The home pose nearest q (2N,): every ψ_i at tube 1's angle (the copy within 180° of ψ_i), r = r_home."""
    n = q.shape[0] // 2
    psi = q[:n] - (np.remainder(q[:n] - q[0] + math.pi, 2.0 * math.pi) - math.pi)
    return np.r_[psi, np.asarray(r_home, dtype=np.float64)]


def _stable_s(P, q: np.ndarray, h_max: float) -> float:
    """S at q, or −inf for an invalid pose or one with a conjugate point (a stability-only solve)."""
    sol = kernel(P, q, h_max, 0.0, WANT_STABILITY | SKIP_TIP, _EMPTY, 1e-6)
    if sol.code != 0 or not np.isfinite(sol.S) or not sol.min_det > 0.0:
        return -math.inf
    return float(sol.S)


class WayOut:
    """The planner and then the path.  ``state``: "planning", "following", "done" (home reached) or "failed".

    P: kernel parameters; q (2N,) the held robot; goal (2N,) the unwound home; threshold S*; lim (2, N) the r
    limits [m]; rate_cap (2,) the gains' rate limits (ψ̇_max [rad/s], ṙ_max [m/s]), which the speed never exceeds."""

    def __init__(self, P, q, goal, threshold: float, lim, h_max: float, rate_cap=(math.inf, math.inf), seed: int = 0):
        n = q.shape[0] // 2
        self.P, self.h_max, self.threshold, self.n = P, h_max, float(threshold), n
        self.bound = max(self.threshold, 0.0)  # S must stay above S* and above 0 (stable) at every point
        self.lim = np.asarray(lim, dtype=np.float64)
        self.scale = np.r_[np.full(n, min(RATE_PSI, rate_cap[0])), np.full(n, min(RATE_R, rate_cap[1]))]
        S0 = _stable_s(P, q, h_max)
        self.floor = float(self.bound + min(MARGIN, 0.5 * (S0 - self.bound))) if S0 > self.bound else math.nan
        self.start, self.goal = np.array(q, dtype=np.float64), np.array(goal, dtype=np.float64)
        self.state = "planning" if math.isfinite(self.floor) else "failed"
        self.reason = "" if self.state == "planning" else "S is not above S* here"
        self.evals = 0
        self.path: np.ndarray | None = None  # (k, 2N) waypoints from start to goal
        self._s = 0.0  # metric distance travelled along the path
        self._cum: np.ndarray | None = None
        self._plan = self._planner(np.random.default_rng(seed))

    # ------------------------------------------------------------------ planning (RRT-connect, time-sliced)
    def work(self, evals: int = EVALS) -> None:
        """Go on planning for up to ``evals`` stability solves (nothing once the plan is made or given up)."""
        budget = self.evals + evals
        for _ in range(4 * evals):  # a point outside the r limits costs no solve: the loop is bounded anyway
            if self.state != "planning" or self.evals >= budget:
                break
            try:
                next(self._plan)
            except StopIteration:
                break

    def _ok(self, x: np.ndarray):
        """Is the point x (metric) within the r limits and stable above the floor?  One solve."""
        q = x * self.scale
        n = self.n
        if np.any(q[n:] < self.lim[0]) or np.any(q[n:] > self.lim[1]):
            return False
        self.evals += 1
        return _stable_s(self.P, q, self.h_max) > self.floor

    def _planner(self, rng):
        x0, xg = self.start / self.scale, self.goal / self.scale
        n = self.n
        half_turn = math.pi / self.scale[0]
        lo = np.minimum(x0, xg) - np.r_[np.full(n, half_turn), np.zeros(n)]
        hi = np.maximum(x0, xg) + np.r_[np.full(n, half_turn), np.zeros(n)]
        lo[n:], hi[n:] = self.lim[0] / self.scale[n:], self.lim[1] / self.scale[n:]
        m = x0.shape[0]
        # each tree: (nodes (MAX_NODES, 2N) in the metric, parents, [count]); 0 grows from the start, 1 from the goal
        trees = []
        for root in (x0, xg):
            nodes, parents = np.empty((MAX_NODES, m)), np.full(MAX_NODES, -1, np.int64)
            nodes[0] = root
            trees.append((nodes, parents, [1]))

        def extend(tree, x):
            """Grow ``tree`` by one edge toward x; yields per solve, returns (new index or None, reached x)."""
            nodes, parents, count = tree
            d2 = nodes[: count[0]] - x
            i = int(np.argmin(np.einsum("ij,ij->i", d2, d2)))
            a = nodes[i]
            d = x - a
            length = float(np.linalg.norm(d))
            b = x if length <= STEP else a + d * (STEP / length)
            k = max(1, math.ceil(float(np.linalg.norm(b - a)) / CHECK))
            for j in range(1, k + 1):
                ok = self._ok(a + (b - a) * (j / k))
                yield
                if not ok:
                    return None, False
            k = count[0]
            nodes[k], parents[k] = b, i
            count[0] = k + 1
            return k, length <= STEP

        def branch(tree, i):
            nodes, parents, _count = tree
            out = []
            while i >= 0:
                out.append(nodes[i].copy())
                i = int(parents[i])
            return out

        swapped = False
        while trees[0][2][0] + trees[1][2][0] < MAX_NODES - 1:
            a, b = (trees[1], trees[0]) if swapped else (trees[0], trees[1])
            j, _ = yield from extend(a, rng.uniform(lo, hi))
            if j is not None:
                while True:  # connect the other tree toward the new node
                    k, reached = yield from extend(b, a[0][j])
                    if k is None:
                        break
                    if reached:
                        one, other = branch(a, j)[::-1], branch(b, k)
                        path = one + other if not swapped else other[::-1] + one[::-1]
                        self._set_path(np.asarray(path) * self.scale)
                        return
            swapped = not swapped
        self.state, self.reason = "failed", f"no stable path found in {MAX_NODES} nodes"

    def _set_path(self, path: np.ndarray) -> None:
        if not np.allclose(path[0], self.start):
            path = path[::-1]
        self.path = path
        seg = np.linalg.norm(np.diff(path / self.scale, axis=0), axis=1)
        self._cum = np.r_[0.0, np.cumsum(seg)]
        self.state = "following"

    # ------------------------------------------------------------------ following
    @property
    def duration(self) -> float:
        """[s] the path's length at the escape's speed (NaN before a path exists)."""
        return float(self._cum[-1]) if self._cum is not None else math.nan

    def next_q(self, dt: float) -> np.ndarray | None:
        """The joints dt [s] further along the path, checked stable above the floor; None if that point is not
        (the robot then holds and the way out has failed).  At the path's end the state turns "done"."""
        if self.state != "following":
            return None
        self._s = min(self._s + dt, float(self._cum[-1]))
        k = int(np.searchsorted(self._cum, self._s, side="right")) - 1
        k = min(k, len(self.path) - 2)
        w = (self._s - self._cum[k]) / max(self._cum[k + 1] - self._cum[k], 1e-300)
        q = self.path[k] + (self.path[k + 1] - self.path[k]) * min(1.0, w)
        q[self.n :] = np.clip(q[self.n :], self.lim[0], self.lim[1])
        if not _stable_s(self.P, q, self.h_max) > self.bound:
            self.state, self.reason = "failed", "a point of the path was not stable when reached"
            return None
        if self._s >= self._cum[-1]:
            self.state = "done"
        return q
