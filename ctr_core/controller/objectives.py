"""The objectives of eq 5, one unit each, in the spirit of mink's tasks: each gives its part of eq 6 as an
:class:`Objective` — the weight it adds to the left-hand matrix H (2N, 2N) and its right-hand side c (2N,) —
so that q̇ = (Σ H_i)⁻¹ Σ c_i.  The joint limits (eqs 12–14) are not summed here: they act as a barrier weight
and an active constraint inside the solve (:func:`ctr_core.controller.wdls.solve_with_limits`).

    tracking      eqs 7–10   H = α_0 JᵀJ (position rows),  c = α_0 Jᵀ ẋ_des
    damping       eq 11      H = W_D = diag(α_D b_R, …, α_D b_T, …)
    stability     eqs 15–16  H = W_S I,  c = W_S α_S ∇S
    compliance    eqs 19–20  H = k_C I,  c = k_C α_C ∇σ_C

Units: SI (q in rad and m, ẋ in m/s, J in m/rad and m/m, σ_C in m/N, S raw); ``g`` is Gains.to_array().
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .gains import (
    G_A0,
    G_AC,
    G_AD,
    G_AJ,
    G_AS,
    G_BR,
    G_BT,
    G_CAP,
    G_DT,
    G_EMAX,
    G_EMIN,
    G_KC,
    G_RHO,
    G_THR,
    G_VMAX,
    G_VMIN,
)


class Objective(NamedTuple):
    """One objective's part of eq 6: H (2N, 2N) added to the matrix, c (2N,) to the right-hand side."""

    H: np.ndarray
    c: np.ndarray


@njit(cache=True)
def tracking_velocity(p_tip, p_des, g):
    """ẋ_des (3,) [m/s] from eqs 7–9 with the converged radius ρ; also returns ‖e‖ [m].

    Eqs 7–9 are continuous-time: at v_min = 13 mm/s a 5 ms step would carry the tip 65 µm past a held target and
    make it chatter around it, so in discrete time the speed is also capped at ‖e‖/dt (dt = 0 turns that off)."""
    e = p_des - p_tip
    ne = math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2)
    xd = np.zeros(3)
    if ne < g[G_RHO]:
        return xd, ne
    if ne <= g[G_EMIN]:
        v = g[G_VMIN]
    elif ne >= g[G_EMAX]:
        v = g[G_VMAX]
    else:
        v = (g[G_VMAX] - g[G_VMIN]) / (g[G_EMAX] - g[G_EMIN]) * (ne - g[G_EMIN]) + g[G_VMIN]
    if g[G_DT] > 0.0:
        v = min(v, ne / g[G_DT])
    for i in range(3):
        xd[i] = v * e[i] / ne
    return xd, ne


@njit(cache=True)
def tracking(J, xd, g):
    """Eq 10 in eq 6: H = α_0 J_pᵀ J_p and c = α_0 J_pᵀ ẋ_des with the 3×2N position block J_p of J (6, 2N)."""
    m = J.shape[1]
    H = np.zeros((m, m))
    c = np.zeros(m)
    for a in range(m):
        for b in range(m):
            acc = 0.0
            for k in range(3):
                acc += J[k, a] * J[k, b]
            H[a, b] = g[G_A0] * acc
        acc = 0.0
        for k in range(3):
            acc += J[k, a] * xd[k]
        c[a] = g[G_A0] * acc
    return Objective(H, c)


@njit(cache=True)
def damping_weight(n, g):
    """W_D (2N,) diagonal, eq 11: α_D b_R for ψ_L, α_D b_T for r."""
    w = np.empty(2 * n)
    for i in range(n):
        w[i] = g[G_AD] * g[G_BR]
        w[n + i] = g[G_AD] * g[G_BT]
    return w


@njit(cache=True)
def damping(n, g):
    """Eq 11 in eq 6: H = W_D, c = 0."""
    return Objective(np.diag(damping_weight(n, g)), np.zeros(2 * n))


@njit(cache=True)
def stability_weight(S, g):
    """Scalar of W_S = (exp(1/(S − S*)) − 1) I, eq 15, capped at ws_cap (and equal to the cap for S ≤ S*;
    docs/controller.md §2).  Returns (weight, capped)."""
    d = S - g[G_THR]
    cap = g[G_CAP]
    if not d > 0.0:
        return cap, True
    x = 1.0 / d
    if x > math.log(cap + 1.0):
        return cap, True
    return math.expm1(x), False


@njit(cache=True)
def stability(ws, grad_S, g):
    """Eqs 15–16 in eq 6 for the weight ws = W_S: H = ws I, c = ws v_S with v_S = α_S ∇S (2N,)."""
    m = grad_S.shape[0]
    return Objective(ws * np.eye(m), ws * g[G_AS] * grad_S)


@njit(cache=True)
def compliance(grad_sigma, g):
    """Eqs 19–20 in eq 6: H = W_C = k_C I, c = W_C v_C with v_C = α_C ∇σ_C (2N,) (α_C > 0 raises σ_C)."""
    m = grad_sigma.shape[0]
    return Objective(g[G_KC] * np.eye(m), g[G_KC] * g[G_AC] * grad_sigma)


@njit(cache=True)
def joint_limit_gradient(q, limits):
    """∂J/∂r_i (N,) of the joint-limit penalty J(r) = Σ ¼ (r_max−r_min)² / ((r_max−r)(r−r_min)) (eq 12) [1/m].

    Eq 12 is infinite at a limit; it is evaluated 1e-6 of the range inside (r is clamped to its limits)."""
    n = limits.shape[1]
    dJ = np.empty(n)
    for i in range(n):
        lo, hi, r = limits[0, i], limits[1, i], q[n + i]
        inset = 1e-6 * (hi - lo)
        a = max(hi - r, inset)
        b = max(r - lo, inset)
        dJ[i] = 0.25 * (hi - lo) ** 2 * (b - a) / (a * a * b * b)  # ∂/∂r of ¼Δ²/(ab)
    return dJ


@njit(cache=True)
def joint_limit_weight(q, limits, g):
    """W_J(q) (2N,) diagonal, eqs 12–14: α_J (1 + |∂J/∂r|) for r, α_J for ψ_L (no rotational limits)."""
    n = limits.shape[1]
    w = np.full(2 * n, g[G_AJ])
    dJ = joint_limit_gradient(q, limits)
    for i in range(n):
        w[n + i] = g[G_AJ] * (1.0 + abs(dJ[i]))
    return w
