"""Task priority for stiffness tuning, beyond the paper: tracking first, σ_C tuned in the tracking null space.

Eq 6 weighs the compliance objective against tracking (H_C = k_C I beside α_0 JᵀJ), so a strong compliance
gradient pulls the tip off a target it could hold: the weighted law finds a compromise, not the target.  The
paper's own §4.2 account is of σ_C changed *while the tip is regulated*, limited by "joint limits and the location
of the desired position in the workspace".  With ``MODE_PRIORITY`` the compliance rate is instead

    q̇_c = N v_C,   v_C = (k_C I + W_D + W_J)⁻¹ k_C α_C ∇σ_C,   N = I − W⁻¹ J_pᵀ (J_p W⁻¹ J_pᵀ)⁻¹ J_p

(W the same diagonal weight, J_p the position rows of J): the rate eq 6's compliance objective would ask for on
its own, projected so that it does not move the tip to first order; the rest of the law (tracking, damping,
stability, the joint limits) is eq 6 without the compliance objective.  The N − 3 redundant joints do the tuning.
Bounds, each reported by a hold code:

- a joint at a limit that q̇_c would push further is removed from the projection (HOLD_LIMIT when that stops it);
- with instability avoidance on, q̇_c may lower S by at most GAMMA·(S − S*) per period beyond what the rest of the
  law raises it (a discrete control-barrier condition), so tuning slows to a stop at S* (HOLD_STABILITY);
- where no null-space direction changes σ_C (the target's place in the workspace holds it), HOLD_OPTIMUM.

The projection holds the tip to first order only; at the rates tuning asks for, the second-order drift is what
tracking must take back.  So tracking keeps its priority in two more ways: q̇_c is scaled by
max(0, 1 − ‖e‖/E_GATE) (tuning pauses while the tip is off the target and resumes once it is back), and by the
largest factor that keeps q̇_c + the rest of the law within the rate limits (the guard would otherwise scale the
whole q̇, tracking with it).

Tuning is held when q̇_c changes σ_C by less than HELD_RATE of itself per second; the bound named is the first of
these that leaves it so: the projection alone (HOLD_OPTIMUM), the joint limits, the barrier above.  With
instability avoidance on it is also held (HOLD_STABILITY) when the rest of the law cancels it: the stability
objective of eq 15 stays weighted against tracking (S* above the target, as in the paper), and near S* its
weight W_S balances the tuning.
Units: SI (q in rad and m, σ_C in m/N, S raw).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..kinematics.linalg import solve_spd
from .gains import G_AC, G_AJ, G_DT, G_KC, G_PSIDOT, G_RDOT, G_THR
from .objectives import damping_weight

HOLD_NONE, HOLD_LIMIT, HOLD_STABILITY, HOLD_OPTIMUM = 0, 1, 2, 3
HOLD_NAMES = ("tuning", "held by a joint limit", "held by instability avoidance (S near S*)", "at the best σ_C here")
GAMMA = 0.05  # the share of the margin S − S* that compliance motion may use up in one period
HELD_RATE = 1e-3  # [1/s] q̇_c changing σ_C by under 0.1 % of itself per second counts as held
E_GATE = 0.25e-3  # [m] tracking error at which tuning pauses (half the 0.5 mm a reachable target is held to)
LIMIT_EPS = 1e-9  # [m] an exposed length this close to a limit is at it


@njit(cache=True)
def _project(J, w_inv, v, free):
    """N v over the free joints (2N,) (the others 0): v − W⁻¹ J_pᵀ (J_p W⁻¹ J_pᵀ + λI)⁻¹ J_p v."""
    m = v.shape[0]
    vf = np.zeros(m)
    wf = np.zeros(m)
    for a in range(m):
        if free[a]:
            vf[a] = v[a]
            wf[a] = w_inv[a]
    A = np.zeros((3, 3))
    jv = np.zeros(3)
    for i in range(3):
        for a in range(m):
            jv[i] += J[i, a] * vf[a]
            for k in range(3):
                A[i, k] += J[i, a] * wf[a] * J[k, a]
    tr = A[0, 0] + A[1, 1] + A[2, 2]
    for i in range(3):
        A[i, i] += 1e-12 * tr + 1e-300  # a touch of damping where J_p loses rank (the straight robot)
    y = solve_spd(A, jv)
    out = vf.copy()
    for a in range(m):
        if free[a]:
            acc = 0.0
            for i in range(3):
                acc += J[i, a] * y[i]
            out[a] -= wf[a] * acc
    return out


@njit(cache=True)
def _rate(grad, v):
    acc = 0.0
    for a in range(v.shape[0]):
        acc += grad[a] * v[a]
    return acc


@njit(cache=True)
def null_space_compliance(J, grad_sigma, sigma_c, grad_S, S, error, q, limits, dJ, qdot_rest, g, want_S):
    """q̇_c (2N,) [rad/s, m/s] of the module docstring and its hold code, at joints q with the hybrid Jacobian
    J (6, 2N), ∇σ_C (2N,) and σ_C [m/N], ∇S (2N,) and S, the tip error ‖e‖ [m], the limits (2, N) [m], the
    joint-limit gradient dJ (N,) and the rest of the law's rate q̇ − q̇_c (2N,)."""
    m = q.shape[0]
    n = m // 2
    wd = damping_weight(n, g)
    w = np.empty(m)
    c = np.empty(m)
    for a in range(m):
        w[a] = wd[a] + g[G_KC] + (g[G_AJ] * (1.0 + abs(dJ[a - n])) if a >= n else g[G_AJ])
        c[a] = g[G_KC] * g[G_AC] * grad_sigma[a]
    w_inv = 1.0 / w
    v = c * w_inv  # the compliance objective's own rate (a diagonal solve)
    held = HELD_RATE * abs(sigma_c)  # [m/N per s]
    free = np.ones(m, dtype=np.bool_)
    qc = _project(J, w_inv, v, free)
    unbounded = abs(_rate(grad_sigma, qc))  # σ_C's rate with the projection alone (before qc is scaled in place)
    for _ in range(n):  # lock the joints q̇_c pushes into their limits, and project again without them
        changed = False
        for i in range(n):
            a = n + i
            if free[a] and (
                (q[a] <= limits[0, i] + LIMIT_EPS and qc[a] < 0.0) or (q[a] >= limits[1, i] - LIMIT_EPS and qc[a] > 0.0)
            ):
                free[a] = False
                changed = True
        if not changed:
            break
        qc = _project(J, w_inv, v, free)
    limited = abs(_rate(grad_sigma, qc))
    scale = 1.0
    if want_S:  # a discrete barrier: S_next − S* ≥ (1 − GAMMA)(S − S*) to first order
        d = _rate(grad_S, qc)
        if d < 0.0:
            dt = g[G_DT] if g[G_DT] > 0.0 else 0.005  # dt = 0 (no discrete-time cap): the paper's 5 ms
            budget = GAMMA * max(S - g[G_THR], 0.0) / dt + max(_rate(grad_S, qdot_rest), 0.0)
            scale = min(1.0, budget / -d)
    final = limited * scale
    scale *= max(0.0, 1.0 - error / E_GATE)  # tracking first: pause while the tip is off the target
    for a in range(m):  # and leave the rest of the law within the rate limits
        cap = g[G_PSIDOT] if a < n else g[G_RDOT]
        c = qc[a] * scale
        rest = qdot_rest[a]
        if c > 0.0 and rest + c > cap:
            scale *= max(cap - rest, 0.0) / c
        elif c < 0.0 and rest + c < -cap:
            scale *= max(cap + rest, 0.0) / -c
    for a in range(m):
        qc[a] *= scale
    hold = HOLD_NONE
    if not final >= held:
        if not unbounded >= held:
            hold = HOLD_OPTIMUM
        elif not limited >= held:
            hold = HOLD_LIMIT
        else:
            hold = HOLD_STABILITY
    elif want_S:  # tuning that the stability objective (eq 15's barrier, in the rest of the law) cancels
        sign = 1.0 if g[G_AC] > 0.0 else -1.0
        if not sign * (_rate(grad_sigma, qdot_rest) + _rate(grad_sigma, qc)) >= held:
            hold = HOLD_STABILITY
    if not math.isfinite(final):
        qc[:] = 0.0
    return qc, hold
