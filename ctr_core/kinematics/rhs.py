"""Right-hand side of the unloaded CTR model along arc length, and where it is discontinuous (docs/model.md §2).

Compiled numba functions over the flat state vector laid out in :mod:`ctr_core.kinematics.integrate`:
``nominal_rhs`` is the model itself (bending, torsion, frame and position), ``rhs`` adds the variational columns
(∂/∂ψ_L for S and the Jacobian, ∂/∂(f, τ) for the compliance), ``breakpoints`` lists the arc lengths where a tube
starts, ends or starts to curve.  Units: SI.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..tubes import INVKT, KAPPA, KB, LEN, LS

MERGE_TOL = 1e-12  # [m] breakpoints closer than this are one breakpoint
NOM = 12  # nominal states besides the 4N torsion states: R (9) + p (3)


@njit(cache=True, inline="always")
def curvature(P, beta, i, s, curved, smooth):
    """Local precurvature κ_i(σ) of tube i at arc length s [1/m]; optional C¹ smoothstep ramps of width ``smooth``
    at the curvature onset and at the distal end (the lab library's mollifier, docs/model.md §2.6)."""
    if not curved:
        return 0.0
    k = P[i, KAPPA]
    if smooth <= 0.0:
        return k
    sig = s - beta[i]
    x = min((sig - P[i, LS]) / smooth, (P[i, LEN] - sig) / smooth)
    if x < 1.0:
        x = max(x, 0.0)
        k *= x * x * (3.0 - 2.0 * x)
    return k


@njit(cache=True)
def nominal_rhs(y, s, n, P, beta, present, curved, above, smooth, F, u, dy):
    """Nominal RHS (docs/model.md §2.1–2.3) into dy[0:2N+12]; fills F (N,2) Bishop-frame precurvatures and
    u (2,) the bending curvature u_B; returns K = Σ k_ib over present tubes."""
    K = 0.0
    ux = 0.0
    uy = 0.0
    e0 = 2 * n + NOM
    for i in range(n):
        if present[i]:
            k = curvature(P, beta, i, s, curved[i], smooth)
            c = y[e0 + 2 * i]
            sn = y[e0 + 2 * i + 1]
            F[i, 0] = c * k
            F[i, 1] = sn * k
            kb = P[i, KB]
            K += kb
            ux += kb * F[i, 0]
            uy += kb * F[i, 1]
        else:
            F[i, 0] = 0.0
            F[i, 1] = 0.0
    if above and K > 0.0:
        iK = 1.0 / K
        ux *= iK
        uy *= iK
    else:
        ux = 0.0
        uy = 0.0
    u[0] = ux
    u[1] = uy
    for i in range(n):
        if present[i]:
            dpsi = y[n + i] * P[i, INVKT]  # ψ_i' = m_i / k_it
            dy[i] = dpsi
            dy[e0 + 2 * i] = -y[e0 + 2 * i + 1] * dpsi
            dy[e0 + 2 * i + 1] = y[e0 + 2 * i] * dpsi
            # m_i' = k_ib F_iᵀ 𝐉 u_B, 𝐉u = (−u_y, u_x)
            dy[n + i] = P[i, KB] * (F[i, 1] * ux - F[i, 0] * uy) if above else 0.0
        else:
            dy[i] = 0.0
            dy[n + i] = 0.0
            dy[e0 + 2 * i] = 0.0
            dy[e0 + 2 * i + 1] = 0.0
    r0 = 2 * n
    for r in range(3):  # R' = R û_B,  û = [[0,0,u_y],[0,0,−u_x],[−u_y,u_x,0]]
        a = y[r0 + 3 * r]
        b = y[r0 + 3 * r + 1]
        c = y[r0 + 3 * r + 2]
        dy[r0 + 3 * r] = -uy * c
        dy[r0 + 3 * r + 1] = ux * c
        dy[r0 + 3 * r + 2] = uy * a - ux * b
        dy[r0 + 9 + r] = c  # p' = R e3
    return K


@njit(cache=True)
def rhs(y, s, n, P, beta, present, curved, above, smooth, ncol, ngeom, nwr, F, u, dy):
    """Full RHS: nominal states plus ``ncol`` variational columns (§3.2, §4.1, §5.2).  The first ``ngeom`` columns
    carry the geometry block (ω, δp); columns n..n+nwr−1 are the tip-wrench columns."""
    K = nominal_rhs(y, s, n, P, beta, present, curved, above, smooth, F, u, dy)
    ux = u[0]
    uy = u[1]
    r0 = 2 * n
    W = 2 * n + (6 if ngeom > 0 else 0)  # column stride: (δψ, δm) plus (ω, δp) when geometry is carried
    base = 4 * n + NOM
    invK = 1.0 / K if (above and K > 0.0) else 0.0
    px = y[r0 + 9]
    py = y[r0 + 10]
    pz = y[r0 + 11]
    for c in range(ncol):
        o = base + c * W
        sx = 0.0
        sy = 0.0
        if invK != 0.0:
            for j in range(n):
                if present[j]:
                    d = P[j, KB] * y[o + j]
                    sx -= d * F[j, 1]  # Σ k_jb 𝐉F_j δψ_j
                    sy += d * F[j, 0]
            w = c - n
            if 0 <= w < nwr:
                # tip-wrench forcing (Rᵀ δm_vec)_xy with δm_vec(s) = τ + f × p(s) (n′ = 0, m′ = n × R e3)
                if w < 3:
                    if w == 0:
                        vx, vy, vz = 0.0, -pz, py
                    elif w == 1:
                        vx, vy, vz = pz, 0.0, -px
                    else:
                        vx, vy, vz = -py, px, 0.0
                else:
                    vx = 1.0 if w == 3 else 0.0
                    vy = 1.0 if w == 4 else 0.0
                    vz = 1.0 if w == 5 else 0.0
                sx += y[r0] * vx + y[r0 + 3] * vy + y[r0 + 6] * vz  # column 0 of R · v
                sy += y[r0 + 1] * vx + y[r0 + 4] * vy + y[r0 + 7] * vz  # column 1 of R · v
        dux = sx * invK
        duy = sy * invK
        for i in range(n):
            if present[i]:
                dy[o + i] = y[o + n + i] * P[i, INVKT]
                if invK != 0.0:
                    # δm_i' = k_ib [(F_i·u_B) δψ_i + F_iᵀ 𝐉 δu_B]
                    dy[o + n + i] = P[i, KB] * (
                        (F[i, 0] * ux + F[i, 1] * uy) * y[o + i] + F[i, 1] * dux - F[i, 0] * duy
                    )
                else:
                    dy[o + n + i] = 0.0
            else:
                dy[o + i] = 0.0
                dy[o + n + i] = 0.0
        if c < ngeom:
            g = o + 2 * n
            wx = y[g]
            wy = y[g + 1]
            wz = y[g + 2]
            dy[g] = -wz * uy + dux  # ω' = ω × u_B + δu_B
            dy[g + 1] = wz * ux + duy
            dy[g + 2] = wx * uy - wy * ux
            for r in range(3):  # δp' = R (ω × e3) = ω_y R[:,0] − ω_x R[:,1]
                dy[g + 3 + r] = wy * y[r0 + 3 * r] - wx * y[r0 + 3 * r + 1]


@njit(cache=True, inline="always")
def tube_flags(P, beta, i, lo, hi):
    """(present, curved) of tube i on the open interval (lo, hi), decided at its midpoint."""
    mid = 0.5 * (lo + hi)
    b = beta[i]
    present = (mid > b) and (mid < b + P[i, LEN])
    curved = present and (mid > b + P[i, LS])
    return present, curved


@njit(cache=True)
def breakpoints(P, beta, s_tip, smooth):
    """Sorted, merged breakpoints in [0, s_tip] (docs/model.md §2.6)."""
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
    srt = np.sort(raw[:m])
    out = np.empty(m)
    k = 0
    for v in srt:
        if k == 0 or v - out[k - 1] > MERGE_TOL:
            out[k] = v
            k += 1
    return out[:k]
