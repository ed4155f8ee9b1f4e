"""Kinematics kernel: one compiled tip→base pass of the unloaded CTR model with its variational equations.

The model (``shared/spec/mechanics.md`` §2, Rucker 2010 / Dupont 2010 in the Bishop-frame form of Gilbert 2016,
paper §2.1): with the tip angles ψ_L as joint variables the torsion problem is an initial value problem from the
tip s = s_L down to the most proximal actuator s = β_min.  Along the way we carry linearised (Jacobi) columns:

* N columns ∂/∂ψ_L — their torsion block gives A = ∂α/∂ψ_L and Gilbert's stability measure S = det A
  (mechanics.md §3.2), their geometry block the ψ_L columns of the hybrid Jacobian (§4.1);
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

Units: SI (m, rad, N, N·m).  All arrays are float64.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .joints import BAD_SHAPE, OK, beta_from_r, check_joints, pose_error
from .tubes import INVKT, KAPPA, KB, LEN, LS, as_tube_set

MERGE_TOL = 1e-12  # [m] breakpoints closer than this are one breakpoint
NOM = 12  # nominal states besides the 4N torsion states: R (9) + p (3)


# --------------------------------------------------------------------------------------------- small helpers
@njit(cache=True, inline="always")
def _curvature(P, beta, i, s, curved, smooth):
    """Local precurvature κ_i(σ) of tube i at arc length s [1/m]; optional C¹ smoothstep ramps of width ``smooth``
    at the curvature onset and at the distal end (the lab library's mollifier, mechanics.md §2.6)."""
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
def _nominal_rhs(y, s, n, P, beta, present, curved, above, smooth, F, u, dy):
    """Nominal RHS (mechanics.md §2.1–2.3) into dy[0:2N+12]; fills F (N,2) Bishop-frame precurvatures and
    u (2,) the bending curvature u_B; returns K = Σ k_ib over present tubes."""
    K = 0.0
    ux = 0.0
    uy = 0.0
    e0 = 2 * n + NOM
    for i in range(n):
        if present[i]:
            k = _curvature(P, beta, i, s, curved[i], smooth)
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
def _rhs(y, s, n, P, beta, present, curved, above, smooth, ncol, ngeom, nwr, F, u, dy):
    """Full RHS: nominal states plus ``ncol`` variational columns (§3.2, §4.1, §5.2).  The first ``ngeom`` columns
    carry the geometry block (ω, δp); columns n..n+nwr−1 are the tip-wrench columns."""
    K = _nominal_rhs(y, s, n, P, beta, present, curved, above, smooth, F, u, dy)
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
                    dy[o + n + i] = P[i, KB] * ((F[i, 0] * ux + F[i, 1] * uy) * y[o + i]
                                                + F[i, 1] * dux - F[i, 0] * duy)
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
def _tube_flags(P, beta, i, lo, hi):
    """(present, curved) of tube i on the open interval (lo, hi), decided at its midpoint."""
    mid = 0.5 * (lo + hi)
    b = beta[i]
    present = (mid > b) and (mid < b + P[i, LEN])
    curved = present and (mid > b + P[i, LS])
    return present, curved


@njit(cache=True)
def _breakpoints(P, beta, s_tip, smooth):
    """Sorted, merged breakpoints in [0, s_tip] (mechanics.md §2.6)."""
    n = beta.shape[0]
    raw = np.empty(5 * n + 2)
    m = 0
    raw[m] = 0.0
    m += 1
    raw[m] = s_tip
    m += 1
    for i in range(n):
        pts = (beta[i], beta[i] + P[i, LS], beta[i] + P[i, LEN],
               beta[i] + P[i, LS] + smooth, beta[i] + P[i, LEN] - smooth)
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


@njit(cache=True)
def _det(A, n):
    """Determinant of the leading n×n block of A (Gaussian elimination with partial pivoting)."""
    if n == 1:
        return A[0, 0]
    if n == 2:
        return A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    if n == 3:
        return (A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
                - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
                + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]))
    M = A[:n, :n].copy()
    d = 1.0
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(M[i, k]) > abs(M[p, k]):
                p = i
        if M[p, k] == 0.0:
            return 0.0
        if p != k:
            for j in range(n):
                M[k, j], M[p, j] = M[p, j], M[k, j]
            d = -d
        d *= M[k, k]
        for i in range(k + 1, n):
            f = M[i, k] / M[k, k]
            for j in range(k, n):
                M[i, j] -= f * M[k, j]
    return d


@njit(cache=True)
def _solve_linear(A, B):
    """X = A⁻¹ B for small square A (n,n) and B (n,m), Gaussian elimination with partial pivoting."""
    n = A.shape[0]
    M = A.copy()
    X = B.copy()
    m = X.shape[1]
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(M[i, k]) > abs(M[p, k]):
                p = i
        if p != k:
            for j in range(n):
                M[k, j], M[p, j] = M[p, j], M[k, j]
            for j in range(m):
                X[k, j], X[p, j] = X[p, j], X[k, j]
        piv = M[k, k]
        for i in range(k + 1, n):
            f = M[i, k] / piv
            for j in range(k, n):
                M[i, j] -= f * M[k, j]
            for j in range(m):
                X[i, j] -= f * X[k, j]
    for k in range(n - 1, -1, -1):
        for j in range(m):
            acc = X[k, j]
            for i in range(k + 1, n):
                acc -= M[k, i] * X[i, j]
            X[k, j] = acc / M[k, k]
    return X


@njit(cache=True)
def largest_singular_value_3x3(C):
    """σ_max of a 3×3 matrix: sqrt of the largest eigenvalue of CᵀC by cyclic Jacobi rotations."""
    A = np.zeros((3, 3))
    for a in range(3):
        for b in range(3):
            for k in range(3):
                A[a, b] += C[k, a] * C[k, b]
    for _sweep in range(30):
        off = A[0, 1] ** 2 + A[0, 2] ** 2 + A[1, 2] ** 2
        if off <= 1e-30 * (A[0, 0] ** 2 + A[1, 1] ** 2 + A[2, 2] ** 2) or off == 0.0:
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            if A[p, q] == 0.0:
                continue
            theta = (A[q, q] - A[p, p]) / (2.0 * A[p, q])
            t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
            c = 1.0 / math.sqrt(t * t + 1.0)
            s = t * c
            for k in range(3):  # A ← Gᵀ A G
                akp = A[k, p]
                akq = A[k, q]
                A[k, p] = c * akp - s * akq
                A[k, q] = s * akp + c * akq
            for k in range(3):
                apk = A[p, k]
                aqk = A[q, k]
                A[p, k] = c * apk - s * aqk
                A[q, k] = s * apk + c * aqk
    lam = max(A[0, 0], A[1, 1], A[2, 2])
    return math.sqrt(max(lam, 0.0))


# ------------------------------------------------------------------------------------------- the tip→base pass
@njit(cache=True)
def integrate(P, psi_tip, beta, h_max, smooth, ncol, ngeom, nwr, nbeta, want_nodes, steps_in):
    """One RK4 pass from the tip s_L down to the plate s = 0 (mechanics.md §2.7, with §3.2/§4/§5.2 columns).

    Args:
        P: (N, 5) tube parameters (TubeSet.params).  psi_tip: (N,) ψ_L [rad].  beta: (N,) β [m].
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
    bps = _breakpoints(P, beta, max(s_tip, 0.0), smooth)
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
        node_y[0, :] = y[2 * n:2 * n + 12]
        inode = 1

    for k in range(nseg - 1, -1, -1):
        lo = bps[k]
        hi = bps[k + 1]
        for i in range(n):
            present[i], curved[i] = _tube_flags(P, beta, i, lo, hi)
        above = 0.5 * (lo + hi) > 0.0
        if nbeta > 0:
            _beta_jumps(y, k + 1, bps, n, P, beta, smooth, base + (ncol - nbeta) * W, W, F, fa, fb, ua, ub,
                        pres_b, curv_b)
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
                _rhs(yt, ss, n, P, beta, present, curved, above, smooth, ncol, ngeom, nwr, F, u, kk[stage])
            for i in range(size):
                y[i] += hh / 6.0 * (kk[0, i] + 2.0 * (kk[1, i] + kk[2, i]) + kk[3, i])
            s += hh
            if ncol >= n:  # conjugate-point check: det Ψ(s) at every node (§3.2 robustness note)
                for a in range(n):
                    for b in range(n):
                        Psi[a, b] = y[base + b * W + a]
                min_det = min(min_det, _det(Psi, n))
            if want_nodes:
                node_s[inode] = s
                node_y[inode, :] = y[2 * n:2 * n + 12]
                inode += 1
        _orthonormalise(y, 2 * n)
        for i in range(n):
            e = 2 * n + NOM + 2 * i
            nrm = math.sqrt(y[e] ** 2 + y[e + 1] ** 2)
            y[e] /= nrm
            y[e + 1] /= nrm
    if nbeta > 0:
        _beta_jumps(y, 0, bps, n, P, beta, smooth, base + (ncol - nbeta) * W, W, F, fa, fb, ua, ub, pres_b, curv_b)
    return y, min_det, node_s, node_y, steps


@njit(cache=True)
def _beta_jumps(y, m, bps, n, P, beta, smooth, o_beta, W, F, fa, fb, ua, ub, pres, curv):
    """Jump terms of the β columns at breakpoint node bps[m] (mechanics.md §4.2 B, one-sided for increasing β).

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
                pres[i], curv[i] = _tube_flags(P, beta, i, b, bps[m + 1])
        _nominal_rhs(y, b, n, P, beta, pres, curv, True, smooth, F, ua, fa)
        if m > 0:
            pres[j], curv[j] = _tube_flags(P, beta, j, bps[m - 1], b)
        else:  # just behind the plate
            pres[j], curv[j] = _tube_flags(P, beta, j, -2.0 * MERGE_TOL, 0.0)
        _nominal_rhs(y, b, n, P, beta, pres, curv, True, smooth, F, ub, fb)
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


@njit(cache=True)
def _orthonormalise(y, r0):
    """Pull the rotation stored row-major at y[r0:r0+9] back onto SO(3) with one Newton step of the polar
    decomposition, R ← R (3I − RᵀR)/2.  Unlike Gram–Schmidt it treats all axes alike, so it keeps the model's
    symmetry under a global rotation of the tip angles."""
    M = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            acc = 0.0
            for k in range(3):
                acc += y[r0 + 3 * k + a] * y[r0 + 3 * k + b]
            M[a, b] = -0.5 * acc
        M[a, a] += 1.5
    Rn = np.empty(9)
    for a in range(3):
        for b in range(3):
            acc = 0.0
            for k in range(3):
                acc += y[r0 + 3 * a + k] * M[k, b]
            Rn[3 * a + b] = acc
    for i in range(9):
        y[r0 + i] = Rn[i]


# ------------------------------------------------------------------------------------------------ the solve
# Bits of the `what` argument of `kernel`.
WANT_JACOBIAN = 1
WANT_COMPLIANCE = 2
WANT_BACKBONE = 4
WANT_STABILITY = 8  # ψ_L columns (A, S); implied by the other two derivative requests


@njit(cache=True)
def _column_twist(y0, o, n, Rtip, ptip, out, col):
    """Base-frame twist (v; ω) of the tip for the variational column at offset o (§4.1):
    v = p_tip × ω₀ − R₀ᵀ δp₀,  ω = −ω₀."""
    g = o + 2 * n
    wx, wy, wz = y0[g], y0[g + 1], y0[g + 2]
    dpx, dpy, dpz = y0[g + 3], y0[g + 4], y0[g + 5]
    for r in range(3):
        # R₀ᵀ = Rtip, so R₀ᵀ δp₀ = Rtip @ δp₀
        out[r, col] = -(Rtip[r, 0] * dpx + Rtip[r, 1] * dpy + Rtip[r, 2] * dpz)
    out[0, col] += ptip[1] * wz - ptip[2] * wy
    out[1, col] += ptip[2] * wx - ptip[0] * wz
    out[2, col] += ptip[0] * wy - ptip[1] * wx
    out[3, col] = -wx
    out[4, col] = -wy
    out[5, col] = -wz


@njit(cache=True)
def kernel(P, q, h_max, smooth, what, steps_in, fd_step):
    """Solve the model at joints q (2N,) = [ψ_L (rad), r (m)].

    ``what`` is a bit set of WANT_* flags.  Returns a tuple
        (code, bad_index, p_tip (3,), R_tip (3,3), alpha (N,), beta (N,), S, min_det,
         A (N,N) = ∂α/∂ψ_L, dalpha_dbeta (N,N), J (6,2N) hybrid [v; ω] base frame, C (6,6) base frame,
         C_material (6,6) tip frame with tube-1 material rotation, sigma_c, node_s (k,), node_p (k,3),
         node_R (k,3,3), steps (nseg,))
    Entries that were not requested are zeros (or empty for the backbone).  ``code`` ≠ 0 means q was invalid
    (see joints.check_joints).  ``fd_step`` [m] is the central-difference step for the r columns of J when
    smoothing is on (the jump terms of §4.2 B assume sharp curvature steps).
    """
    n = P.shape[0]
    code, bad = check_joints(P[:, LEN].copy(), q)
    beta = np.zeros(n)
    p_tip = np.zeros(3)
    R_tip = np.eye(3)
    alpha = np.zeros(n)
    A = np.zeros((n, n))
    dadb = np.zeros((n, n))
    J = np.zeros((6, 2 * n))
    C = np.zeros((6, 6))
    Cm = np.zeros((6, 6))
    node_s = np.empty(0)
    node_p = np.empty((0, 3))
    node_R = np.empty((0, 3, 3))
    steps = np.empty(0, dtype=np.int64)
    if code != OK:
        return (code, bad, p_tip, R_tip, alpha, beta, np.nan, np.nan, A, dadb, J, C, Cm, np.nan,
                node_s, node_p, node_R, steps)
    psi = q[:n].copy()
    beta = beta_from_r(P[:, LEN].copy(), q[n:])
    want_J = (what & WANT_JACOBIAN) != 0
    want_C = (what & WANT_COMPLIANCE) != 0
    want_nodes = (what & WANT_BACKBONE) != 0
    want_S = want_J or want_C or (what & WANT_STABILITY) != 0
    analytic_r = want_J and smooth <= 0.0
    nwr = 6 if want_C else 0
    nbeta = n if analytic_r else 0
    ncol = (n if want_S else 0) + nwr + nbeta
    ngeom = ncol if (want_J or want_C) else 0
    y0, min_det, ns, ny, steps = integrate(P, psi, beta, h_max, smooth, ncol, ngeom, nwr, nbeta, want_nodes,
                                           steps_in)
    # tip pose in the base frame: R_tip = R₀ᵀ, p_tip = −R₀ᵀ p₀ (§2.3)
    r0 = 2 * n
    for a in range(3):
        for b in range(3):
            R_tip[a, b] = y0[r0 + 3 * b + a]
    for a in range(3):
        p_tip[a] = -(R_tip[a, 0] * y0[r0 + 9] + R_tip[a, 1] * y0[r0 + 10] + R_tip[a, 2] * y0[r0 + 11])
    # straight transmission: α_i = ψ_i(0) + β_i m_i(0)/k_it (§2.5)
    for i in range(n):
        alpha[i] = y0[i] + beta[i] * y0[n + i] * P[i, INVKT]
    W = 2 * n + (6 if ngeom > 0 else 0)  # column stride: (δψ, δm) plus (ω, δp) when geometry is carried
    base = 4 * n + NOM
    # each column's actuator-angle sensitivity, δα_i = δψ_i(0) + β_i δm_i(0)/k_it
    dal = np.empty((n, ncol))
    for c in range(ncol):
        o = base + c * W
        for i in range(n):
            dal[i, c] = y0[o + i] + beta[i] * y0[o + n + i] * P[i, INVKT]
    S = np.nan
    if want_S:
        A[:, :] = dal[:, :n]
        S = _det(A, n)
        # conjugate-point check behind the plate, where row i of Ψ(s) = Ψ_i(0) + max(s, β_i) M_i(0)/k_it
        bmin = beta.min()
        if bmin < 0.0:
            Ps = np.empty((n, n))
            for t in range(1, 17):
                s = bmin * t / 16.0
                for i in range(n):
                    ss = max(s, beta[i])
                    for c in range(n):
                        o = base + c * W
                        Ps[i, c] = y0[o + i] + ss * y0[o + n + i] * P[i, INVKT]
                min_det = min(min_det, _det(Ps, n))
    if nbeta > 0:
        for j in range(n):  # direct term: ∂α_j/∂β_j includes m_j(0)/k_jt (the tube's own grip moves)
            c = ncol - nbeta + j
            for i in range(n):
                dadb[i, j] = dal[i, c]
            dadb[j, j] += y0[n + j] * P[j, INVKT]
    if want_J or want_C:
        X = np.zeros((6, ncol))
        for c in range(ngeom):
            _column_twist(y0, base + c * W, n, R_tip, p_tip, X, c)
        if want_J:
            J[:, :n] = X[:, :n]
            if analytic_r:
                Jb = X[:, ncol - nbeta:]
                for k in range(n):  # J_r = J_β T: column k = Σ_{i≤k} J_β[:, i]
                    for i in range(k + 1):
                        J[:, n + k] += Jb[:, i]
            else:
                _r_columns_fd(P, q, h_max, smooth, steps, fd_step, J)
        if want_C:
            # C = X_w − X_ψ A⁻¹ B (§5.2): base twist per tip-frame wrench; then wrench rotated from the base frame
            Bm = dal[:, n:n + 6].copy()
            AiB = _solve_linear(A, Bm)
            Ct = X[:, n:n + 6].copy()
            for a in range(6):
                for b in range(6):
                    for k in range(n):
                        Ct[a, b] -= X[a, k] * AiB[k, b]
            R0 = R_tip.T.copy()
            for a in range(6):
                for b in range(6):
                    acc = 0.0
                    bb = b - 3 if b >= 3 else b
                    off = 3 if b >= 3 else 0
                    for k in range(3):
                        acc += Ct[a, off + k] * R0[k, bb]
                    C[a, b] = acc
            # tip-frame compliance with tube 1's material rotation: rotate rows into the tip frame, add δψ_1L
            for a in range(6):
                aa = a - 3 if a >= 3 else a
                off = 3 if a >= 3 else 0
                for b in range(6):
                    acc = 0.0
                    for k in range(3):
                        acc += R0[aa, k] * Ct[off + k, b]
                    Cm[a, b] = acc
            for b in range(6):
                Cm[5, b] -= AiB[0, b]
    sigma_c = np.nan
    if want_C:
        sigma_c = largest_singular_value_3x3(C[:3, :3].copy())
    if want_nodes:
        k = ns.shape[0]
        node_s = np.empty(k)
        node_p = np.empty((k, 3))
        node_R = np.empty((k, 3, 3))
        p0 = y0[r0 + 9:r0 + 12]
        for t in range(k):  # base frame: p_b = R₀ᵀ (p − p₀), R_b = R₀ᵀ R; stored base→tip
            src = k - 1 - t
            node_s[t] = ns[src]
            for a in range(3):
                acc = 0.0
                for b in range(3):
                    acc += R_tip[a, b] * (ny[src, 9 + b] - p0[b])
                node_p[t, a] = acc
                for c2 in range(3):
                    acc = 0.0
                    for b in range(3):
                        acc += R_tip[a, b] * ny[src, 3 * b + c2]
                    node_R[t, a, c2] = acc
    return (code, bad, p_tip, R_tip, alpha, beta, S, min_det, A, dadb, J, C, Cm, sigma_c,
            node_s, node_p, node_R, steps)


@njit(cache=True)
def tip_position(P, psi, beta, h_max, smooth, steps_in):
    """Tip position in the base frame (3,) [m] for ψ_L (N,) and β (N,) — the nominal pass only."""
    n = beta.shape[0]
    y0, _, _, _, _ = integrate(P, psi, beta, h_max, smooth, 0, 0, 0, 0, False, steps_in)
    r0 = 2 * n
    p = np.empty(3)
    for a in range(3):
        p[a] = -(y0[r0 + a] * y0[r0 + 9] + y0[r0 + 3 + a] * y0[r0 + 10] + y0[r0 + 6 + a] * y0[r0 + 11])
    return p


@njit(cache=True)
def _r_columns_fd(P, q, h_max, smooth, steps, fd_step, J):
    """Central differences of the tip position in r (used with curvature smoothing), same step counts."""
    n = P.shape[0]
    L = P[:, LEN].copy()
    psi = q[:n].copy()
    for k in range(n):
        qp = q[n:].copy()
        qm = q[n:].copy()
        qp[k] += fd_step
        qm[k] = max(qm[k] - fd_step, 0.0)
        dr = qp[k] - qm[k]
        pp = tip_position(P, psi, beta_from_r(L, qp), h_max, smooth, steps)
        pm = tip_position(P, psi, beta_from_r(L, qm), h_max, smooth, steps)
        for a in range(3):
            J[a, n + k] = (pp[a] - pm[a]) / dr


_HEADER = 5  # S, min_det, sigma_c, node count, segment count


@njit(cache=True)
def kernel_packed(P, q, h_max, smooth, what, steps_in, fd_step):
    """:func:`kernel` with its results packed into one flat buffer (one array to hand back to Python):
    returns (code, bad_index, buf); the layout is given by ``_layout``."""
    (code, bad, p_tip, R_tip, alpha, beta, S, min_det, A, dadb, J, C, Cm, sigma_c,
     node_s, node_p, node_R, steps) = kernel(P, q, h_max, smooth, what, steps_in, fd_step)
    n = P.shape[0]
    k = node_s.shape[0]
    nseg = steps.shape[0]
    size = _HEADER + 3 + 9 + 2 * n + 2 * n * n + 12 * n + 72 + 13 * k + nseg
    buf = np.empty(size)
    buf[0] = S
    buf[1] = min_det
    buf[2] = sigma_c
    buf[3] = k
    buf[4] = nseg
    o = _HEADER
    for arr in (p_tip.ravel(), R_tip.ravel(), alpha, beta, A.ravel(), dadb.ravel(), J.ravel(), C.ravel(),
                Cm.ravel(), node_s, node_p.ravel(), node_R.ravel()):
        m = arr.shape[0]
        buf[o:o + m] = arr
        o += m
    for i in range(nseg):
        buf[o + i] = steps[i]
    return code, bad, buf


# ----------------------------------------------------------------------------------------------- Python API
DEFAULT_STEP = 2e-3  # [m] largest RK4 step; tests/test_kinematics.py bounds its error against a fine-step solve
_EMPTY_STEPS = np.empty(0, dtype=np.int64)


def _layout(n: int, k: int, nseg: int) -> dict:
    """Offsets and shapes of the fields in the flat buffer written by :func:`kernel_packed`."""
    fields = (("tip_position", (3,)), ("tip_rotation", (3, 3)), ("base_angles", (n,)), ("beta", (n,)),
              ("dalpha_dpsi", (n, n)), ("dalpha_dbeta", (n, n)), ("_jacobian", (6, 2 * n)),
              ("_compliance", (6, 6)), ("compliance_material", (6, 6)), ("backbone_s", (k,)),
              ("backbone", (k, 3)), ("backbone_rotations", (k, 3, 3)), ("_steps", (nseg,)))
    out, off = {}, _HEADER
    for name, shape in fields:
        size = int(np.prod(shape))
        out[name] = (off, off + size, shape)
        off += size
    return out


_LAYOUTS: dict = {}


class _Field:
    """A lazily sliced, read-only view into State._buf."""

    def __set_name__(self, owner, name):
        self.name = name

    def __get__(self, st, owner=None):
        if st is None:
            return self
        key = (st._n, st._k, st._nseg)
        lay = _LAYOUTS.get(key)
        if lay is None:
            lay = _LAYOUTS[key] = _layout(*key)
        a, b, shape = lay[self.name]
        v = st._buf[a:b].reshape(shape)
        v.flags.writeable = False
        return v


class State:
    """The solved robot at one joint vector (all SI; base frame at the front plate, z along insertion).

    Attributes:
        q: (2N,) joints [rad, m].  beta: (N,) actuator positions β [m].  base_angles: (N,) actuator angles α [rad].
        tip_position: (3,) [m].  tip_rotation: (3,3) tip Bishop frame in the base frame.
        stability: S = det(∂α/∂ψ_L) (raw, un-normalised; > 0 stable, < 0 unstable).
        stable: True when S > 0 and det Ψ(s) > 0 at every integration node (the conjugate-point check), which
            also catches an even number of conjugate points with S > 0.
        min_det: the smallest det Ψ(s) seen along the robot (≤ S).
        dalpha_dpsi: (N,N) A = ∂α/∂ψ_L.  dalpha_dbeta: (N,N) ∂α/∂β at fixed ψ_L (with the Jacobian, sharp model).
        jacobian: (6,2N) hybrid Jacobian: rows [ṗ_tip (m/s); ω_tip (rad/s)] in the base frame, columns q.
        compliance: (6,6) tip compliance C in the base frame at fixed actuators: wrench (f [N]; τ [N·m] about the
            tip point) → twist (δp [m]; δθ [rad], Bishop frame).  C_f = compliance[:3,:3] [m/N].
        compliance_material: (6,6) tip-frame compliance measuring the rotation of tube 1's material frame
            (symmetric positive definite at a stable pose).
        sigma_c: σ_C, the largest singular value of C_f [m/N].
        backbone: (n,3) centreline points [m] from the plate (s = 0) to the tip; backbone_s (n,) their arc lengths
            [m]; backbone_rotations (n,3,3) Bishop frames in the base frame.
        steps: (nseg,) RK4 step counts per segment (pass back as ``steps=`` to reuse them).
    """

    __slots__ = ("tubes", "q", "_buf", "_n", "_k", "_nseg", "_what")

    tip_position = _Field()
    tip_rotation = _Field()
    base_angles = _Field()
    beta = _Field()
    dalpha_dpsi = _Field()
    dalpha_dbeta = _Field()
    _jacobian = _Field()
    _compliance = _Field()
    compliance_material = _Field()
    backbone_s = _Field()
    backbone = _Field()
    backbone_rotations = _Field()
    _steps = _Field()

    @property
    def stability(self) -> float:
        return float(self._buf[0])

    @property
    def min_det(self) -> float:
        return float(self._buf[1])

    @property
    def sigma_c(self) -> float:
        return float(self._buf[2])

    @property
    def stable(self) -> bool:
        return bool(self._buf[1] > 0.0 and self._buf[0] > 0.0)

    @property
    def steps(self) -> np.ndarray:
        return self._steps.astype(np.int64)

    @property
    def jacobian(self) -> np.ndarray:
        if not self._what & WANT_JACOBIAN:
            raise AttributeError("the Jacobian was not requested (solve(..., jacobian=True))")
        return self._jacobian

    @property
    def compliance(self) -> np.ndarray:
        if not self._what & WANT_COMPLIANCE:
            raise AttributeError("the compliance was not requested (solve(..., compliance=True))")
        return self._compliance

    @property
    def compliance_force(self) -> np.ndarray:
        """C_f (3,3) [m/N], base frame."""
        return self.compliance[:3, :3]

    @property
    def psi_tip(self) -> np.ndarray:
        return self.q[: self._n]

    @property
    def r(self) -> np.ndarray:
        return self.q[self._n:]

    def __repr__(self) -> str:
        p = self.tip_position * 1e3
        return (f"State(tip=({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) mm, S={self.stability:.6g}"
                + (f", sigma_C={self.sigma_c * 1e3:.4g} mm/N" if self._what & WANT_COMPLIANCE else "") + ")")


def solve(tubes, q, *, jacobian: bool = True, compliance: bool = True, backbone: bool = True,
          stability: bool = True, max_step: float = DEFAULT_STEP, smoothing: float = 0.0,
          steps=None, fd_step: float = 1e-6) -> State:
    """Solve the unloaded CTR model at joints q.

    Args:
        tubes: a TubeSet (e.g. ``presets.get("table3")``) or any sequence of Tube, innermost first.
        q: (2N,) [ψ_1L … ψ_NL (rad), r_1 … r_N (m)] (paper eq. 1).
        jacobian, compliance, backbone, stability: what to compute (ask for less to go faster; a stability-only
            solve is ``solve(t, q, jacobian=False, compliance=False, backbone=False)``).
        max_step: largest RK4 step [m].  smoothing: curvature smoothing width [m] (0 = sharp, the exact model).
        steps: RK4 step counts per segment from an earlier State.steps (for finite differences of one smooth map).
        fd_step: central-difference step for J's r columns [m], used only when smoothing > 0.
    Raises:
        ValueError: invalid tubes, q of the wrong shape or non-finite, or r the tube lengths cannot give.
    """
    ts = as_tube_set(tubes)
    qa = np.asarray(q, dtype=np.float64)
    n = ts.n
    if qa.shape != (2 * n,):
        raise ValueError(pose_error(BAD_SHAPE, -1, n, qa))
    if not (max_step > 0.0 and math.isfinite(max_step)):
        raise ValueError(f"max_step must be a positive number of metres, got {max_step!r}")
    if not (smoothing >= 0.0 and math.isfinite(smoothing)):
        raise ValueError(f"smoothing must be a non-negative width in metres, got {smoothing!r}")
    what = ((WANT_JACOBIAN if jacobian else 0) | (WANT_COMPLIANCE if compliance else 0)
            | (WANT_BACKBONE if backbone else 0) | (WANT_STABILITY if stability else 0))
    st_in = _EMPTY_STEPS if steps is None else np.asarray(steps, dtype=np.int64)
    code, bad, buf = kernel_packed(ts.params, qa, max_step, smoothing, what, st_in, fd_step)
    if code != OK:
        raise ValueError(pose_error(code, bad, n, qa))
    st = State()
    st.tubes = ts
    st.q = qa
    st._what = what
    st._buf = buf
    st._n = n
    st._k = int(buf[3])
    st._nseg = int(buf[4])
    return st
