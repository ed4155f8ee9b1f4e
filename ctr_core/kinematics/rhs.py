"""Right-hand side of the unloaded CTR model along arc length, and where it is discontinuous (docs/model.md §2).

The RHS works on LANES robots at once (lanes.py): a state array is (rows, LANES), one column per lane, and each
row is read and written as a tuple of LANES floats so that the compiler turns every operation into one SIMD
instruction.  A lane is one robot (its own ψ_L and β) carrying ``ncl`` variational columns; the rows of a lane
are laid out in :mod:`ctr_core.kinematics.integrate`.  ``nominal_rhs`` is the model itself (bending, torsion,
frame and position), ``rhs`` adds the variational columns (∂/∂ψ_L for S and the Jacobian, ∂/∂(f, τ) for the
compliance, ∂/∂β for the r columns), ``breakpoints`` lists the arc lengths where a tube starts, ends or starts to
curve.  Units: SI.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..tubes import INVKT, KAPPA, KB, LEN, LS
from .lanes import LANES, ZERO, add, ld, mul, neg, scale, st, sub

MERGE_TOL = 1e-12  # [m] breakpoints closer than this are one breakpoint
NOM = 12  # nominal states besides the 4N torsion states: R (9) + p (3)

__all__ = ["LANES", "MERGE_TOL", "NOM", "nominal_rhs", "rhs", "tube_flags", "breakpoints"]


@njit(cache=True, inline="always")
def smoothstep(kap, s, beta, ls, ln, inv_smooth):
    """κ · h(x), x = min(σ − L_s, L − σ)/w clamped to [0, 1], h(x) = x²(3 − 2x): the C¹ ramps of width w over which
    the smoothed precurvature rises at the curvature onset and falls at the distal end (docs/model.md §2.6), for
    one lane at arc length s, σ = s − β [m]."""
    sig = s - beta
    x = min(min((sig - ls) * inv_smooth, (ln - sig) * inv_smooth), 1.0)
    x = max(x, 0.0)
    return kap * (x * x * (3.0 - 2.0 * x))


@njit(cache=True, inline="always")
def nominal_rhs(X, o, s, n, P, beta, present, curved, inv_smooth, frame, F):
    """Nominal RHS (docs/model.md §2.1–2.3) of every lane: the state in rows 0: of the lane array X, its derivative
    written to rows o: of the same array (one array, so that no views are made per call); s a LANES-tuple of arc
    lengths [m], beta (N, LANES) [m]; ``present``/``curved`` (N,) flags shared by the lanes; R and p only if ``frame``.
    ``inv_smooth`` is 1/w for the curvature smoothing width w [m], or 0 for the sharp model.

    Fills F (2N, LANES) with the Bishop-frame precurvatures F_i = κ_i (cos ψ_i, sin ψ_i) (rows 2i, 2i+1) and
    returns (u_x, u_y, 1/K): the bending curvature u_B = Σ k_ib F_i / K as two LANES-tuples, K = Σ k_ib over the
    present tubes (1/K = 0 if none)."""
    K = 0.0
    for i in range(n):
        if present[i]:
            K += P[i, KB]
    invK = 1.0 / K if K > 0.0 else 0.0
    e0 = 2 * n + NOM
    ux = ZERO
    uy = ZERO
    for i in range(n):
        if curved[i]:
            kap = P[i, KAPPA]
            kb = P[i, KB]
            c = ld(X, e0 + 2 * i)
            sn = ld(X, e0 + 2 * i + 1)
            if inv_smooth > 0.0:
                bt = ld(beta, i)
                ls = P[i, LS]
                ln = P[i, LEN]
                k = (
                    smoothstep(kap, s[0], bt[0], ls, ln, inv_smooth),
                    smoothstep(kap, s[1], bt[1], ls, ln, inv_smooth),
                    smoothstep(kap, s[2], bt[2], ls, ln, inv_smooth),
                    smoothstep(kap, s[3], bt[3], ls, ln, inv_smooth),
                )
                f0 = mul(c, k)
                f1 = mul(sn, k)
            else:
                f0 = scale(c, kap)
                f1 = scale(sn, kap)
            st(F, 2 * i, f0)
            st(F, 2 * i + 1, f1)
            ux = add(ux, scale(f0, kb))
            uy = add(uy, scale(f1, kb))
        else:
            st(F, 2 * i, ZERO)
            st(F, 2 * i + 1, ZERO)
    ux = scale(ux, invK)
    uy = scale(uy, invK)
    for i in range(n):
        if present[i]:
            dpsi = scale(ld(X, n + i), P[i, INVKT])  # ψ_i' = m_i / k_it
            st(X, o + i, dpsi)
            st(X, o + e0 + 2 * i, mul(neg(ld(X, e0 + 2 * i + 1)), dpsi))  # e_i' = 𝐉 e_i ψ_i'
            st(X, o + e0 + 2 * i + 1, mul(ld(X, e0 + 2 * i), dpsi))
            # m_i' = k_ib F_iᵀ 𝐉 u_B, 𝐉u = (−u_y, u_x)
            st(X, o + n + i, scale(sub(mul(ld(F, 2 * i + 1), ux), mul(ld(F, 2 * i), uy)), P[i, KB]))
        else:
            st(X, o + i, ZERO)
            st(X, o + n + i, ZERO)
            st(X, o + e0 + 2 * i, ZERO)
            st(X, o + e0 + 2 * i + 1, ZERO)
    if frame:
        r0 = 2 * n
        for r in range(3):  # R' = R û_B,  û = [[0,0,u_y],[0,0,−u_x],[−u_y,u_x,0]]
            a = ld(X, r0 + 3 * r)
            b = ld(X, r0 + 3 * r + 1)
            c = ld(X, r0 + 3 * r + 2)
            st(X, o + r0 + 3 * r, mul(neg(uy), c))
            st(X, o + r0 + 3 * r + 1, mul(ux, c))
            st(X, o + r0 + 3 * r + 2, sub(mul(uy, a), mul(ux, b)))
            st(X, o + r0 + 9 + r, c)  # p' = R e3
    return ux, uy, invK


@njit(cache=True, inline="always")
def rhs(X, o, s, n, P, beta, present, curved, inv_smooth, frame, ncl, geom, forced, Fdir, Tdir, F):
    """Full RHS of every lane: the nominal states plus ``ncl`` variational columns per lane (§3.2, §4.1, §5.2);
    state in rows 0: of X, derivative to rows o: (as :func:`nominal_rhs`).

    Columns carry (δψ, δm) and, if ``geom``, the geometry block (ω, δp).  ``forced``: some columns are tip-wrench
    columns: column c of lane b for the unit force Fdir[3c:3c+3, b] and unit moment Tdir[3c:3c+3, b] (tip frame,
    zero for other columns), whose moment along the robot is δm_vec(s) = τ + f × p(s) (n′ = 0, m′ = n × R e3)."""
    ux, uy, invK = nominal_rhs(X, o, s, n, P, beta, present, curved, inv_smooth, frame, F)
    r0 = 2 * n
    W = 2 * n + (6 if geom else 0)  # column stride: (δψ, δm) plus (ω, δp) when geometry is carried
    base = 4 * n + NOM
    for c in range(ncl):
        oc = base + c * W
        dux = ZERO
        duy = ZERO
        for j in range(n):
            if curved[j]:
                d = scale(ld(X, oc + j), P[j, KB])
                dux = sub(dux, mul(d, ld(F, 2 * j + 1)))  # Σ k_jb 𝐉F_j δψ_j
                duy = add(duy, mul(d, ld(F, 2 * j)))
        if forced:
            px = ld(X, r0 + 9)
            py = ld(X, r0 + 10)
            pz = ld(X, r0 + 11)
            fx = ld(Fdir, 3 * c)
            fy = ld(Fdir, 3 * c + 1)
            fz = ld(Fdir, 3 * c + 2)
            vx = add(sub(mul(fy, pz), mul(fz, py)), ld(Tdir, 3 * c))
            vy = add(sub(mul(fz, px), mul(fx, pz)), ld(Tdir, 3 * c + 1))
            vz = add(sub(mul(fx, py), mul(fy, px)), ld(Tdir, 3 * c + 2))
            # (Rᵀ δm_vec)_xy: columns 0 and 1 of R against v
            dux = add(dux, add(add(mul(ld(X, r0), vx), mul(ld(X, r0 + 3), vy)), mul(ld(X, r0 + 6), vz)))
            duy = add(duy, add(add(mul(ld(X, r0 + 1), vx), mul(ld(X, r0 + 4), vy)), mul(ld(X, r0 + 7), vz)))
        dux = scale(dux, invK)
        duy = scale(duy, invK)
        for i in range(n):
            if present[i]:
                st(X, o + oc + i, scale(ld(X, oc + n + i), P[i, INVKT]))
                # δm_i' = k_ib [(F_i·u_B) δψ_i + F_iᵀ 𝐉 δu_B]
                f0 = ld(F, 2 * i)
                f1 = ld(F, 2 * i + 1)
                fu = add(mul(f0, ux), mul(f1, uy))
                st(X, o + oc + n + i, scale(sub(add(mul(fu, ld(X, oc + i)), mul(f1, dux)), mul(f0, duy)), P[i, KB]))
            else:
                st(X, o + oc + i, ZERO)
                st(X, o + oc + n + i, ZERO)
        if geom:
            g = oc + 2 * n
            wx = ld(X, g)
            wy = ld(X, g + 1)
            wz = ld(X, g + 2)
            st(X, o + g, add(mul(neg(wz), uy), dux))  # ω' = ω × u_B + δu_B
            st(X, o + g + 1, add(mul(wz, ux), duy))
            st(X, o + g + 2, sub(mul(wx, uy), mul(wy, ux)))
            for r in range(3):  # δp' = R (ω × e3) = ω_y R[:,0] − ω_x R[:,1]
                st(X, o + g + 3 + r, sub(mul(wy, ld(X, r0 + 3 * r)), mul(wx, ld(X, r0 + 3 * r + 1))))


@njit(cache=True, inline="always")
def tube_flags(P, beta, i, lo, hi):
    """(present, curved) of tube i (β_i = ``beta`` [m]) on the open interval (lo, hi), decided at its midpoint."""
    mid = 0.5 * (lo + hi)
    present = (mid > beta) and (mid < beta + P[i, LEN])
    curved = present and (mid > beta + P[i, LS])
    return present, curved


@njit(cache=True)
def breakpoints(P, beta, s_tip, smooth):
    """Sorted, merged breakpoints in [0, s_tip] for β (N,) [m] (docs/model.md §2.6)."""
    n = beta.shape[0]
    raw = np.empty(5 * n + 2)
    m = 0
    raw[m] = 0.0
    m += 1
    raw[m] = s_tip
    m += 1
    for i in range(n):
        pts = (
            beta[i],
            beta[i] + P[i, LS],
            beta[i] + P[i, LEN],
            beta[i] + P[i, LS] + smooth,
            beta[i] + P[i, LEN] - smooth,
        )
        cnt = 5 if smooth > 0.0 else 3
        for k in range(cnt):
            v = pts[k]
            if 0.0 < v < s_tip:
                raw[m] = v
                m += 1
    for a in range(1, m):  # insertion sort (a few dozen values)
        v = raw[a]
        b = a - 1
        while b >= 0 and raw[b] > v:
            raw[b + 1] = raw[b]
            b -= 1
        raw[b + 1] = v
    k = 0
    for a in range(m):
        if k == 0 or raw[a] - raw[k - 1] > MERGE_TOL:
            raw[k] = raw[a]
            k += 1
    return raw[:k]
