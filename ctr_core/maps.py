"""Batched maps of the model over the relative tip angles (paper Fig. 5): S and σ_C on a (θ_2, θ_3) grid (for
three tubes; a θ_2 curve for two, a chosen pair for more).

At fixed exposed lengths r the model is invariant to a common rotation, so every quantity here depends only on
the relative tip angles θ_i = ψ_iL − ψ_1L; the grid sets ψ_L = (0, θ_2, θ_3).  One compiled loop (GIL released,
so a GUI thread can compute a map in the background) with the RK4 step counts fixed once per map.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .joints import check_joints, pose_error
from .kinematics import DEFAULT_STEP, SKIP_TIP, WANT_COMPLIANCE, WANT_STABILITY, kernel
from .tubes import LEN, as_tube_set

__all__ = ["relative_angle_map", "RelativeAngleMap", "wrap", "workspace_counts"]


@njit(cache=True, nogil=True)
def _grid(P, q0, ia, ib, th2, th3, want_c, h_max):
    """S, stability and σ_C at q0 with q[ia] = th2[a] and (ib ≥ 0) q[ib] = th3[b] over the grid."""
    S = np.empty((th2.shape[0], th3.shape[0]))
    stable = np.empty((th2.shape[0], th3.shape[0]), dtype=np.bool_)
    sig = np.full((th2.shape[0], th3.shape[0]), np.nan)
    q = q0.copy()
    what = WANT_COMPLIANCE if want_c else WANT_STABILITY | SKIP_TIP
    steps = kernel(P, q, h_max, 0.0, np.int64(WANT_STABILITY | SKIP_TIP), np.empty(0, np.int64), 1e-6).steps
    for a in range(th2.shape[0]):
        for b in range(th3.shape[0]):
            q[ia] = th2[a]
            if ib >= 0:
                q[ib] = th3[b]
            sol = kernel(P, q, h_max, 0.0, what, steps, 1e-6)
            S[a, b] = sol.S
            stable[a, b] = sol.S > 0.0 and sol.min_det > 0.0
            if want_c:
                sig[a, b] = sol.sigma_c
    return S, stable, sig


@njit(cache=True, nogil=True)
def _workspace(P, lo, hi, count, seed, R_edges, z_edges, h_max):
    """Histogram (nR, nz) of stable and of unstable tips of ``count`` uniform random poses (seeded)."""
    n = P.shape[0]
    np.random.seed(seed)
    nR, nz = R_edges.shape[0] - 1, z_edges.shape[0] - 1
    stable = np.zeros((nR, nz), dtype=np.int64)
    unstable = np.zeros((nR, nz), dtype=np.int64)
    q = np.zeros(2 * n)
    for k in range(count):
        for i in range(1, n):  # common rotation is irrelevant to (R, z) and S: ψ_1L = 0
            q[i] = np.random.uniform(-np.pi, np.pi)
        for i in range(n):
            q[n + i] = np.random.uniform(lo[i], hi[i])
        sol = kernel(P, q, h_max, 0.0, np.int64(WANT_STABILITY), np.empty(0, np.int64), 1e-6)
        if sol.code != 0:
            continue
        p = sol.tip_position
        R = math.sqrt(p[0] * p[0] + p[1] * p[1])
        a = np.searchsorted(R_edges, R) - 1
        b = np.searchsorted(z_edges, p[2]) - 1
        if a < 0 or a >= nR or b < 0 or b >= nz:
            continue
        if sol.S > 0.0 and sol.min_det > 0.0:
            stable[a, b] += 1
        else:
            unstable[a, b] += 1
    return stable, unstable


def workspace_counts(tubes, limits, count: int, seed: int, R_edges, z_edges, max_step: float = DEFAULT_STEP):
    """Fig. 13-style workspace: counts (nR, nz) of stable and unstable tips of ``count`` random poses.

    Poses: relative tip angles uniform in [−π, π), exposed lengths uniform within ``limits`` (joints.JointLimits);
    tips binned by R = √(x² + y²) and z [m] on the given edges.  Deterministic for a seed, so chunks computed
    anywhere add up to the same map.
    """
    ts = as_tube_set(tubes)
    return _workspace(
        ts.params,
        np.asarray(limits.r_min, float),
        np.asarray(limits.r_max, float),
        int(count),
        int(seed),
        np.asarray(R_edges, float),
        np.asarray(z_edges, float),
        max_step,
    )


class RelativeAngleMap:
    """S (n2, n3), the stable mask, and σ_C (n2, n3) [m/N] (NaN unless asked) over θ_2 (n2,) × θ_3 (n3,) [rad].

    ``pair``: the tube numbers whose relative angles the two axes are (default (2, 3); (2,) for two tubes, whose
    map is one column: a curve over θ_2).  ``relative`` (N−1,): the relative angles θ_2 … θ_N [rad] of the
    tubes not on an axis."""

    def __init__(self, r, theta2, theta3, S, stable, sigma_c, pair=(2, 3), relative=None):
        self.r, self.theta2, self.theta3 = r, theta2, theta3
        self.stability, self.stable, self.sigma_c = S, stable, sigma_c
        self.pair = tuple(pair)
        self.relative = np.zeros(len(r) - 1) if relative is None else np.asarray(relative, float)

    def __repr__(self) -> str:
        return (
            f"RelativeAngleMap({len(self.theta2)}x{len(self.theta3)} at r = {(self.r * 1e3).round(3).tolist()} mm, "
            f"S in [{np.nanmin(self.stability):.3g}, {np.nanmax(self.stability):.3g}], "
            f"{self.stable.mean() * 100:.1f} % stable)"
        )


def relative_angle_map(
    tubes,
    r,
    *,
    resolution: int = 91,
    theta2=None,
    theta3=None,
    compliance: bool = False,
    max_step: float = DEFAULT_STEP,
    pair=None,
    relative=None,
) -> RelativeAngleMap:
    """S (and σ_C if ``compliance``) over relative tip angles at exposed lengths r (N,) [m], for 2 to 6 tubes.

    Three tubes: over (θ_2, θ_3), as Fig. 5.  Two tubes: over θ_2 (a curve; one column).  More: over the two
    relative angles of ``pair`` (tube numbers, default (2, 3)), the others held at ``relative`` (N−1,) [rad]
    (θ_2 … θ_N; default 0).  The grid defaults to ``resolution`` points on [−π, π] for each axis.
    """
    ts = as_tube_set(tubes)
    n = ts.n
    if n < 2:
        raise ValueError("a relative-angle map needs at least 2 tubes")
    pair = ((2,) if n == 2 else (2, 3)) if pair is None else tuple(int(k) for k in pair)
    if not (1 <= len(pair) <= 2 and all(2 <= k <= n for k in pair) and len(set(pair)) == len(pair)):
        raise ValueError(f"pair must name one or two different tubes among 2 … {n}, got {pair!r}")
    r = np.asarray(r, dtype=np.float64)
    q = np.r_[np.zeros(n), r] if r.shape == (n,) else r
    code, bad = check_joints(ts.params[:, LEN].copy(), q) if q.shape == (2 * n,) else (1, -1)
    if code != 0:
        raise ValueError(pose_error(code, bad, n, q))
    rel = np.zeros(n - 1) if relative is None else np.asarray(relative, dtype=np.float64)
    if rel.shape != (n - 1,) or not np.all(np.isfinite(rel)):
        raise ValueError(f"relative must be {n - 1} finite angles [rad] (theta_2 … theta_{n})")
    if not (isinstance(resolution, int) and 2 <= resolution <= 2001):
        raise ValueError(f"resolution must be an integer in [2, 2001], got {resolution!r}")
    grid = np.linspace(-np.pi, np.pi, resolution)
    th2 = np.asarray(grid if theta2 is None else theta2, dtype=np.float64)
    th3 = np.asarray((grid if len(pair) == 2 else np.zeros(1)) if theta3 is None else theta3, dtype=np.float64)
    if th2.ndim != 1 or th3.ndim != 1 or not (np.all(np.isfinite(th2)) and np.all(np.isfinite(th3))):
        raise ValueError("theta2 and theta3 must be 1-D arrays of finite angles [rad]")
    q0 = np.r_[0.0, rel, q[n:]]
    ia, ib = pair[0] - 1, (pair[1] - 1 if len(pair) == 2 else -1)
    S, stable, sig = _grid(ts.params, q0, ia, ib, th2, th3, compliance, max_step)
    return RelativeAngleMap(q[n:].copy(), th2, th3, S, stable, sig, pair, rel)


def wrap(angle):
    """Wrap angles [rad] to (−π, π]."""
    return np.angle(np.exp(1j * np.asarray(angle, dtype=np.float64)))
