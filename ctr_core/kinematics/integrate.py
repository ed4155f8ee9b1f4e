"""The tip→base RK4 pass of the unloaded CTR model with its variational equations (docs/model.md §2.7).

The model (docs/model.md §2; Rucker 2010 / Dupont 2010 in the Bishop-frame form of Gilbert 2016,
paper §2.1): with the tip angles ψ_L as joint variables the torsion problem is an initial value problem from the
tip s = s_L down to the most proximal actuator s = β_min.  Along the way we carry linearised (Jacobi) columns:

* N columns ∂/∂ψ_L — their torsion block gives A = ∂α/∂ψ_L and Gilbert's stability measure S = det A
  (docs/model.md §3.2), their geometry block the ψ_L columns of the hybrid Jacobian (§4.1);
* 6 columns ∂/∂(f, τ) of a tip wrench — the tip compliance C = X_w − X_ψ A⁻¹ B (§5.2);
* N columns ∂/∂β_j with breakpoint jump terms — the r columns of the Jacobian (§4.2 option B).

State layout of the flat RK4 vector y:
    y[0:N] ψ_i,  y[N:2N] m_i (torsional moments),  y[2N:2N+9] R (row-major),  y[2N+9:2N+12] p,
    y[2N+12:4N+12] (cos ψ_i, sin ψ_i) pairs, integrated as e_i' = 𝐉 e_i ψ_i' so the RHS needs no trigonometry;
    then per variational column c, at offset o = 4N+12 + c·W with W = 2N+6 (W = 2N when no column needs ω, δp):
    y[o:o+N] δψ,  y[o+N:o+2N] δm,  y[o+2N:o+2N+3] ω (body rotation δR = R ω̂),  y[o+2N+3:o+2N+6] δp.
Column order: ψ_L columns, then wrench columns (f_x f_y f_z τ_x τ_y τ_z, tip frame), then β columns.

Only s ∈ [0, s_L] is integrated.  Behind the plate (s < 0) the tubes are straight and torque-free in bending, so
m is constant and ψ linear in s: α_i = ψ_i(0) + β_i m_i(0)/k_it (§2.5), and the same closed form maps each
variational column to the actuators.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..tubes import LEN, LS
from .linalg import det, orthonormalise
from .rhs import MERGE_TOL, NOM, breakpoints, nominal_rhs, rhs, tube_flags


@njit(cache=True)
def integrate(P, psi_tip, beta, h_max, smooth, ncol, ngeom, nwr, nbeta, want_nodes, steps_in):
    """One RK4 pass from the tip s_L down to the plate s = 0 (docs/model.md §2.7, with §3.2/§4/§5.2 columns).

    Args:
        P: (N, k) tube parameters (TubeSet.params; columns named in tubes.py).  psi_tip: (N,) ψ_L [rad].  beta: (N,) β [m].
        h_max: largest RK4 step [m]; a segment of length ℓ takes ⌈ℓ/h_max⌉ equal steps.
        smooth: curvature smoothing width [m] (0 = sharp steps).
        ncol: number of variational columns; ngeom of them carry (ω, δp); nwr wrench columns start at index N;
        nbeta β columns are the last ``nbeta`` columns (they receive the breakpoint jump terms).
        want_nodes: store backbone nodes.  steps_in: (nseg,) step counts to reuse, or an empty array.
    Returns:
        y (state at s = 0), min_det (smallest det Ψ over the integration nodes, +inf if ncol < N),
        node_s (k,), node_y (k, 12) [R row-major, p] in tip coordinates ordered tip→base, steps (nseg,).
    """
    n = beta.shape[0]
    W = 2 * n + (6 if ngeom > 0 else 0)  # column stride: (δψ, δm) plus (ω, δp) when geometry is carried
    base = 4 * n + NOM
    size = base + ncol * W
    s_tip = -1e300
    for i in range(n):
        s_tip = max(s_tip, beta[i] + P[i, LEN])
    y = np.zeros(size)
    y[:n] = psi_tip
    y[2 * n] = 1.0
    y[2 * n + 4] = 1.0
    y[2 * n + 8] = 1.0
    for i in range(n):
        y[2 * n + NOM + 2 * i] = math.cos(psi_tip[i])
        y[2 * n + NOM + 2 * i + 1] = math.sin(psi_tip[i])
    for c in range(min(ncol, n)):  # Ψ(s_L) = I
        y[base + c * W + c] = 1.0
    for w in range(nwr):  # wrench columns: δm_1 = 1 in the τ_z column (§5.2)
        if w == 5:
            y[base + (n + w) * W + n] = 1.0
    bps = breakpoints(P, beta, max(s_tip, 0.0), smooth)
    nseg = bps.shape[0] - 1
    steps = np.empty(max(nseg, 0), dtype=np.int64)
    total = 0
    for k in range(nseg):
        if steps_in.shape[0] == nseg:
            steps[k] = max(steps_in[k], 1)
        else:
            steps[k] = max(1, int(math.ceil((bps[k + 1] - bps[k]) / h_max - 1e-9)))
        total += steps[k]
    nnodes = total + 1 if want_nodes else 0
    node_s = np.empty(nnodes)
    node_y = np.empty((nnodes, 12))
    F = np.empty((n, 2))
    u = np.empty(2)
    kk = np.zeros((4, size))  # entries a column does not integrate stay zero
    yt = np.empty(size)
    present = np.zeros(n, dtype=np.bool_)
    curved = np.zeros(n, dtype=np.bool_)
    pres_b = np.zeros(n, dtype=np.bool_)
    curv_b = np.zeros(n, dtype=np.bool_)
    fa = np.empty(size)
    fb = np.empty(size)
    ua = np.empty(2)
    ub = np.empty(2)
    Psi = np.empty((n, n))
    min_det = np.inf
    inode = 0
    if want_nodes:
        node_s[0] = max(s_tip, 0.0)
        node_y[0, :] = y[2 * n : 2 * n + 12]
        inode = 1

    for k in range(nseg - 1, -1, -1):
        lo = bps[k]
        hi = bps[k + 1]
        for i in range(n):
            present[i], curved[i] = tube_flags(P, beta, i, lo, hi)
        above = 0.5 * (lo + hi) > 0.0
        if nbeta > 0:
            beta_jumps(
                y, k + 1, bps, n, P, beta, smooth, base + (ncol - nbeta) * W, W, F, fa, fb, ua, ub, pres_b, curv_b
            )
        ns = steps[k]
        hstep = (hi - lo) / ns
        s = hi
        hh = -hstep  # integrate towards the base
        for _ in range(ns):
            for stage in range(4):  # classic RK4, one call site so the RHS can be inlined
                if stage == 0:
                    for i in range(size):
                        yt[i] = y[i]
                    ss = s
                else:
                    c = hh if stage == 3 else 0.5 * hh
                    for i in range(size):
                        yt[i] = y[i] + c * kk[stage - 1, i]
                    ss = s + c
                rhs(yt, ss, n, P, beta, present, curved, above, smooth, ncol, ngeom, nwr, F, u, kk[stage])
            for i in range(size):
                y[i] += hh / 6.0 * (kk[0, i] + 2.0 * (kk[1, i] + kk[2, i]) + kk[3, i])
            s += hh
            if ncol >= n:  # conjugate-point check: det Ψ(s) at every node (§3.2 robustness note)
                for a in range(n):
                    for b in range(n):
                        Psi[a, b] = y[base + b * W + a]
                min_det = min(min_det, det(Psi, n))
            if want_nodes:
                node_s[inode] = s
                node_y[inode, :] = y[2 * n : 2 * n + 12]
                inode += 1
        orthonormalise(y, 2 * n)
        for i in range(n):
            e = 2 * n + NOM + 2 * i
            nrm = math.sqrt(y[e] ** 2 + y[e + 1] ** 2)
            y[e] /= nrm
            y[e + 1] /= nrm
    if nbeta > 0:
        beta_jumps(y, 0, bps, n, P, beta, smooth, base + (ncol - nbeta) * W, W, F, fa, fb, ua, ub, pres_b, curv_b)
    return y, min_det, node_s, node_y, steps


@njit(cache=True)
def beta_jumps(y, m, bps, n, P, beta, smooth, o_beta, W, F, fa, fb, ua, ub, pres, curv):
    """Jump terms of the β columns at breakpoint node bps[m] (docs/model.md §4.2 B, one-sided for increasing β).

    Moving a breakpoint of tube j up by ε turns the sliver (b, b+ε) from `flags above b` into `flags above b with
    tube j in its state below b`, so z_j += f(above) − f(above, j switched), evaluated at the state y(b).  Above the
    tip there is no robot: f(above) = 0 there, which gives the tip shift z_j = −f(s_L⁻) of the distal-most tube.
    """
    nseg = bps.shape[0] - 1
    b = bps[m]
    is_tip = m == nseg
    nom = 4 * n + NOM
    for j in range(n):
        bj = beta[j]
        if not (abs(b - bj) < MERGE_TOL or abs(b - bj - P[j, LS]) < MERGE_TOL or abs(b - bj - P[j, LEN]) < MERGE_TOL):
            continue
        for i in range(n):
            if is_tip:
                pres[i] = False
                curv[i] = False
            else:
                pres[i], curv[i] = tube_flags(P, beta, i, b, bps[m + 1])
        nominal_rhs(y, b, n, P, beta, pres, curv, True, smooth, F, ua, fa)
        if m > 0:
            pres[j], curv[j] = tube_flags(P, beta, j, bps[m - 1], b)
        else:  # just behind the plate
            pres[j], curv[j] = tube_flags(P, beta, j, -2.0 * MERGE_TOL, 0.0)
        nominal_rhs(y, b, n, P, beta, pres, curv, True, smooth, F, ub, fb)
        if is_tip:
            for i in range(nom):
                fa[i] = 0.0
            ua[0] = 0.0
            ua[1] = 0.0
        o = o_beta + j * W
        for i in range(2 * n):
            y[o + i] += fa[i] - fb[i]
        y[o + 2 * n] += ua[0] - ub[0]
        y[o + 2 * n + 1] += ua[1] - ub[1]
        for r in range(3):  # δp: p' = R e3 on both sides, except at the tip where it switches on
            y[o + 2 * n + 3 + r] += fa[2 * n + 9 + r] - fb[2 * n + 9 + r]
