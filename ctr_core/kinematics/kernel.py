"""The compiled solve at one joint vector: tip pose, S, A = ∂α/∂ψ_L, the hybrid Jacobian, the compliance, the
backbone (docs/model.md §2–§5), returned as a named record :class:`Solution`."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit
from numba.extending import register_jitable

from ..joints import OK, beta_from_r, check_joints
from ..tubes import INVKT, LEN
from .integrate import integrate, lane_groups
from .lanes import LANES
from .linalg import det, largest_singular_value_3x3, put, solve_linear
from .rhs import NOM

# Bits of the `what` argument of `kernel`.
WANT_JACOBIAN = 1
WANT_COMPLIANCE = 2
WANT_BACKBONE = 4
WANT_STABILITY = 8  # ψ_L columns (A, S); implied by the other two derivative requests
SKIP_TIP = 16  # no tip pose (NaN): R and p are not integrated, about a third less work; ignored with J, C or nodes


class Solution(NamedTuple):
    """What :func:`kernel` returns (SI, base frame unless said).  Entries not requested are zeros (or empty)."""

    code: int  # 0, or the joints.check_joints code of an invalid q
    bad_index: int  # the offending joint for a nonzero code
    tip_position: np.ndarray  # (3,) [m]
    tip_rotation: np.ndarray  # (3, 3) tip Bishop frame
    alpha: np.ndarray  # (N,) actuator angles [rad]
    beta: np.ndarray  # (N,) actuator positions [m]
    S: float  # Gilbert's stability measure det A
    min_det: float  # smallest det Ψ(s) along the robot (conjugate-point check)
    A: np.ndarray  # (N, N) ∂α/∂ψ_L
    dalpha_dbeta: np.ndarray  # (N, N) ∂α/∂β at fixed ψ_L (with the Jacobian, sharp model)
    J: np.ndarray  # (6, 2N) hybrid Jacobian [v; ω]
    C: np.ndarray  # (6, 6) tip compliance, base frame
    C_material: np.ndarray  # (6, 6) tip-frame compliance with tube 1's material rotation
    sigma_c: float  # σ_C, largest singular value of C_f [m/N]
    node_s: np.ndarray  # (k,) backbone arc lengths [m]
    node_p: np.ndarray  # (k, 3) backbone points [m], plate → tip
    node_R: np.ndarray  # (k, 3, 3) backbone Bishop frames
    steps: np.ndarray  # (nseg,) RK4 step counts per segment


@njit(cache=True)
def column_twist(y0, o, n, Rtip, ptip, out, col):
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
def column_layout(n, npsi, nwr, nbeta, geom, spread):
    """The variational columns at the tip, as :func:`integrate.integrate` takes them: column c is a ψ_L column
    (c < npsi), a wrench column (f_x f_y f_z τ_x τ_y τ_z, tip frame; the next nwr) or a β column (the last nbeta).

    ``spread``: one robot's columns spread over the lanes, column c being slot c % ncl of lane c // ncl (a solve
    at one q); else every lane carries all the columns (one robot per lane, batch_solve).
    Returns (ncl, Z0, Fdir, Tdir, jb)."""
    ncol = npsi + nwr + nbeta
    ncl = (ncol + LANES - 1) // LANES if spread else ncol
    W = 2 * n + (6 if geom else 0)
    Z0 = np.zeros((ncl * W, LANES))
    Fdir = np.zeros((3 * ncl, LANES))
    Tdir = np.zeros((3 * ncl, LANES))
    jb = np.full((ncl, LANES), -1, dtype=np.int64)
    for c in range(ncol):
        slot = c % ncl if spread else c
        o = slot * W
        for lane in range(LANES):
            if spread and lane != c // ncl:
                continue
            if c < npsi:
                Z0[o + c, lane] = 1.0  # Ψ(s_L) = I
            elif c < npsi + nwr:
                w = c - npsi
                if w < 3:
                    Fdir[3 * slot + w, lane] = 1.0
                else:
                    Tdir[3 * slot + w - 3, lane] = 1.0
                if w == 5:  # δm_1 = 1 in the τ_z column (§5.2)
                    Z0[o + n, lane] = 1.0
            else:
                jb[slot, lane] = c - npsi - nwr
    return ncl, Z0, Fdir, Tdir, jb


@njit(cache=True)
def gather_columns(Y, n, ncol, ncl, W):
    """The flat one-robot state (4N+12 + ncol·W,) at s = 0 from a pass over :func:`column_layout`'s spread
    lanes."""
    base = 4 * n + NOM
    y0 = np.empty(base + ncol * W)
    for i in range(base):
        y0[i] = Y[i, 0]
    for c in range(ncol):
        o = base + (c % ncl) * W
        for k in range(W):
            y0[base + c * W + k] = Y[o + k, c // ncl]
    return y0


@njit(cache=True)
def lane_state(Y, lane):
    """Lane ``lane`` of a pass as a flat state vector (rows,)."""
    y0 = np.empty(Y.shape[0])
    for i in range(Y.shape[0]):
        y0[i] = Y[i, lane]
    return y0


@njit(cache=True)
def tip_pose(y0, n):
    """Tip pose in the base frame from the state at s = 0: R_tip = R₀ᵀ, p_tip = −R₀ᵀ p₀ (§2.3)."""
    r0 = 2 * n
    R_tip = np.empty((3, 3))
    p_tip = np.empty(3)
    for a in range(3):
        for b in range(3):
            R_tip[a, b] = y0[r0 + 3 * b + a]
    for a in range(3):
        p_tip[a] = -(R_tip[a, 0] * y0[r0 + 9] + R_tip[a, 1] * y0[r0 + 10] + R_tip[a, 2] * y0[r0 + 11])
    return R_tip, p_tip


@njit(cache=True)
def base_frame_nodes(node_s, node_y, R_tip, p0):
    """A pass's backbone nodes (node_s (k,) [m], node_y (k, 12) [R row-major, p] in tip coordinates, ordered
    tip → plate) in the base frame, ordered plate → tip: (s (k,), p (k,3), R (k,3,3)) with p_b = R₀ᵀ (p − p₀),
    R_b = R₀ᵀ R, where R_tip = R₀ᵀ and p0 (3,) is the plate point in tip coordinates (§2.3)."""
    k = node_s.shape[0]
    out_s = np.empty(k)
    out_p = np.empty((k, 3))
    out_R = np.empty((k, 3, 3))
    for t in range(k):
        src = k - 1 - t
        out_s[t] = node_s[src]
        for a in range(3):
            acc = 0.0
            for b in range(3):
                acc += R_tip[a, b] * (node_y[src, 9 + b] - p0[b])
            out_p[t, a] = acc
            for c in range(3):
                acc = 0.0
                for b in range(3):
                    acc += R_tip[a, b] * node_y[src, 3 * b + c]
                out_R[t, a, c] = acc
    return out_s, out_p, out_R


@njit(cache=True)
def actuator_columns(y0, n, ncol, W, beta, P):
    """Each column's actuator-angle sensitivity (N, ncol), δα_i = δψ_i(0) + β_i δm_i(0)/k_it (§2.5)."""
    base = 4 * n + NOM
    dal = np.empty((n, ncol))
    for c in range(ncol):
        o = base + c * W
        for i in range(n):
            dal[i, c] = y0[o + i] + beta[i] * y0[o + n + i] * P[i, INVKT]
    return dal


@register_jitable(cache=True)
def tip_compliance(X, dal, A, R_tip, n, nw):
    """C = X_w − X_ψ A⁻¹ B (§5.2) for the first ``nw`` wrench columns (3: forces only, 6: forces and moments),
    X (6, ≥N+nw) the columns' base twists, dal (N, ≥N+nw) their actuator sensitivities.  The wrench is rotated
    from the tip frame to the base frame.  Returns (C (6, 6), base frame, columns ≥ nw zero; Ct (6, nw) per
    tip-frame wrench; A⁻¹B (N, nw))."""
    AiB = solve_linear(A, dal[:, n : n + nw].copy())
    Ct = X[:, n : n + nw].copy()
    for a in range(6):
        for b in range(nw):
            for k in range(n):
                Ct[a, b] -= X[a, k] * AiB[k, b]
    C = np.zeros((6, 6))
    for a in range(6):
        for b in range(nw):
            acc = 0.0
            bb = b - 3 if b >= 3 else b
            off = 3 if b >= 3 else 0
            for k in range(3):
                acc += Ct[a, off + k] * R_tip[bb, k]  # R₀ = R_tipᵀ
            C[a, b] = acc
    return C, Ct, AiB


@njit(cache=True)
def kernel(P, q, h_max, smooth, what, steps_in, fd_step):
    """Solve the model at joints q (2N,) = [ψ_L (rad), r (m)]; returns a :class:`Solution`.

    ``what`` is a bit set of WANT_* flags; entries that were not requested are zeros (or empty for the backbone).
    A nonzero ``code`` means q was invalid (see joints.check_joints).  ``steps_in`` (nseg,) reuses RK4 step
    counts (empty: choose them from ``h_max`` [m]); ``smooth`` [m] is the curvature smoothing width (0 = sharp).
    With smoothing on (``smooth`` > 0) the r columns of J are left zero here: they are central differences
    (step ``fd_step`` [m]; the jump terms of docs/model.md §4.2 assume sharp curvature steps) that
    :func:`kernel_packed` (behind ``solve()``) adds with :func:`r_columns_fd`.  Compiled callers use the sharp model.
    """
    n = P.shape[0]
    lengths = P[:, LEN].copy()
    code, bad = check_joints(lengths, q)
    if code != OK:
        z3, zn, znn = np.zeros(3), np.zeros(n), np.zeros((n, n))
        return Solution(
            code,
            bad,
            z3,
            np.eye(3),
            zn,
            zn.copy(),
            np.nan,
            np.nan,
            znn,
            znn.copy(),
            np.zeros((6, 2 * n)),
            np.zeros((6, 6)),
            np.zeros((6, 6)),
            np.nan,
            np.empty(0),
            np.empty((0, 3)),
            np.empty((0, 3, 3)),
            np.empty(0, dtype=np.int64),
        )
    alpha = np.zeros(n)
    A = np.zeros((n, n))
    dadb = np.zeros((n, n))
    J = np.zeros((6, 2 * n))
    C = np.zeros((6, 6))
    Cm = np.zeros((6, 6))
    node_s = np.empty(0)
    node_p = np.empty((0, 3))
    node_R = np.empty((0, 3, 3))
    beta = beta_from_r(lengths, q[n:])
    want_J = (what & WANT_JACOBIAN) != 0
    want_C = (what & WANT_COMPLIANCE) != 0
    want_nodes = (what & WANT_BACKBONE) != 0
    want_S = want_J or want_C or (what & WANT_STABILITY) != 0
    analytic_r = want_J and smooth <= 0.0
    nwr = 6 if want_C else 0
    nbeta = n if analytic_r else 0
    ncol = (n if want_S else 0) + nwr + nbeta
    geom = want_J or want_C
    frame = geom or want_nodes or (what & SKIP_TIP) == 0
    npsi = n if want_S else 0
    ncl, Z0, Fdir, Tdir, jb = column_layout(n, npsi, nwr, nbeta, geom, True)
    psiL = np.empty((n, LANES))
    betaL = np.empty((n, LANES))
    for i in range(n):
        for b in range(LANES):
            psiL[i, b] = q[i]
            betaL[i, b] = beta[i]
    Y, min_det, ns, ny, steps = integrate(
        P, psiL, betaL, h_max, smooth, Z0, ncl, geom, frame, nwr > 0, Fdir, Tdir, jb, want_nodes, want_S, steps_in
    )
    W = 2 * n + (6 if geom else 0)  # column stride: (δψ, δm) plus (ω, δp) when geometry is carried
    y0 = gather_columns(Y, n, ncol, ncl, W)
    if frame:
        R_tip, p_tip = tip_pose(y0, n)
    else:
        R_tip, p_tip = np.full((3, 3), np.nan), np.full(3, np.nan)
    r0 = 2 * n
    # straight transmission: α_i = ψ_i(0) + β_i m_i(0)/k_it (§2.5)
    for i in range(n):
        alpha[i] = y0[i] + beta[i] * y0[n + i] * P[i, INVKT]
    base = 4 * n + NOM
    dal = actuator_columns(y0, n, ncol, W, beta, P)
    S = np.nan
    if want_S:
        for i in range(n):
            for c in range(n):
                A[i, c] = dal[i, c]
        S = det(A, n)
        # conjugate-point check behind the plate, where row i of Ψ(s) = Ψ_i(0) + max(s, β_i) M_i(0)/k_it
        bmin = beta.min()
        if bmin < 0.0:
            Ps = np.empty((n, n))
            Ms = np.empty((n, n))  # M_i(0)/k_it, the slope of row i
            for i in range(n):
                for c in range(n):
                    o = base + c * W
                    Ms[i, c] = y0[o + n + i] * P[i, INVKT]
            for t in range(1, 17):
                s = bmin * t / 16.0
                for i in range(n):
                    ss = max(s, beta[i])
                    for c in range(n):
                        Ps[i, c] = y0[base + c * W + i] + ss * Ms[i, c]
                min_det = min(min_det, det(Ps, n))
    if nbeta > 0:
        for j in range(n):  # direct term: ∂α_j/∂β_j includes m_j(0)/k_jt (the tube's own grip moves)
            c = ncol - nbeta + j
            for i in range(n):
                dadb[i, j] = dal[i, c]
            dadb[j, j] += y0[n + j] * P[j, INVKT]
    if want_J or want_C:
        X = np.zeros((6, ncol))
        for c in range(ncol):
            column_twist(y0, base + c * W, n, R_tip, p_tip, X, c)
        if want_J:
            for a in range(6):
                for c in range(n):
                    J[a, c] = X[a, c]
            if analytic_r:
                for k in range(n):  # J_r = J_β T: column k = Σ_{i≤k} J_β[:, i]
                    for i in range(k + 1):
                        for a in range(6):
                            J[a, n + k] += X[a, ncol - nbeta + i]
            # else: with smoothing the r columns are central differences, filled by kernel_packed (r_columns_fd);
            # kept out of this kernel so that every compiled caller does not carry batch_solve's code
        if want_C:
            C, Ct, AiB = tip_compliance(X, dal, A, R_tip, n, 6)
            # tip-frame compliance with tube 1's material rotation: rotate rows into the tip frame, add δψ_1L
            for a in range(6):
                aa = a - 3 if a >= 3 else a
                off = 3 if a >= 3 else 0
                for b in range(6):
                    acc = 0.0
                    for k in range(3):
                        acc += R_tip[k, aa] * Ct[off + k, b]
                    Cm[a, b] = acc
            for b in range(6):
                Cm[5, b] -= AiB[0, b]
    sigma_c = np.nan
    if want_C:
        sigma_c = largest_singular_value_3x3(C[:3, :3].copy())
    if want_nodes:
        node_s, node_p, node_R = base_frame_nodes(ns, ny, R_tip, y0[r0 + 9 : r0 + 12])
    return Solution(
        code, bad, p_tip, R_tip, alpha, beta, S, min_det, A, dadb, J, C, Cm, sigma_c, node_s, node_p, node_R, steps
    )


@register_jitable(cache=True)
def batch_solve(P, Q, h_max, smooth, steps_in, want_tip, want_S, want_C, check):
    """Solve B robots at joints Q (B, 2N) [rad, m], LANES at a time, for what the finite differences need: the
    tip position, S, and σ_C (perturbed solves of J's r columns with smoothing, of ∇S and of ∇σ_C).

    Each lane is one robot carrying the ψ_L columns (for S) and, for σ_C, the three tip-force columns with their
    geometry.  ``steps_in`` (nseg,) RK4 step counts are shared by every batch whose segments match them (each
    difference is then of one smooth map), else chosen from h_max [m].  ``check``: refuse joints the tubes cannot
    take (joints.check_joints); those robots get ok = False.
    Returns (ok (B,), tip (B, 3) [m], S (B,), σ_C (B,) [m/N]); entries not asked for are NaN."""
    n = P.shape[0]
    B = Q.shape[0]
    L = P[:, LEN].copy()
    ok = np.zeros(B, dtype=np.bool_)
    tips = np.full((B, 3), np.nan)
    Sv = np.full(B, np.nan)
    sig = np.full(B, np.nan)
    idx = np.empty(B, dtype=np.int64)
    nv = 0
    for b in range(B):
        code = OK
        if check:
            code, _ = check_joints(L, Q[b])
        if code == OK:
            idx[nv] = b
            nv += 1
    betas = np.empty((nv, n))
    for k in range(nv):
        bk = beta_from_r(L, Q[idx[k], n:].copy())
        for i in range(n):
            betas[k, i] = bk[i]
    group, count = lane_groups(P, betas, smooth, h_max, steps_in)
    frame = want_tip or want_C
    npsi = n if (want_S or want_C) else 0
    ncl, Z0, Fdir, Tdir, jb = column_layout(n, npsi, 3 if want_C else 0, 0, want_C, False)  # forces only for σ_C
    W = 2 * n + (6 if want_C else 0)
    base = 4 * n + NOM
    psiL = np.empty((n, LANES))
    betaL = np.empty((n, LANES))
    members = np.empty(LANES, dtype=np.int64)
    R_tip = np.eye(3)
    p_tip = np.zeros(3)
    X = np.zeros((6, ncl))
    for gi in range(count):
        m = 0
        for k in range(nv):
            if group[k] == gi:
                members[m] = k
                m += 1
        for lane in range(LANES):
            k = members[lane if lane < m else 0]  # spare lanes repeat the batch's first robot
            for i in range(n):
                psiL[i, lane] = Q[idx[k], i]
                betaL[i, lane] = betas[k, i]
        Y, _, _, _, _ = integrate(
            P, psiL, betaL, h_max, smooth, Z0, ncl, want_C, frame, want_C, Fdir, Tdir, jb, False, False, steps_in
        )
        for lane in range(m):
            b = idx[members[lane]]
            ok[b] = True
            y0 = lane_state(Y, lane)
            if frame:
                R_tip, p_tip = tip_pose(y0, n)
                for a in range(3):
                    tips[b, a] = p_tip[a]
            if npsi > 0:
                dal = actuator_columns(y0, n, ncl, W, betaL[:, lane].copy(), P)
                A = dal[:, :n].copy()
                Sv[b] = det(A, n)
                if want_C:
                    for c in range(ncl):
                        column_twist(y0, base + c * W, n, R_tip, p_tip, X, c)
                    C, _, _ = tip_compliance(X, dal, A, R_tip, n, 3)
                    sig[b] = largest_singular_value_3x3(C[:3, :3].copy())
    return ok, tips, Sv, sig


@njit(cache=True)
def r_columns_fd(P, q, h_max, smooth, steps, fd_step, J):
    """Central differences of the tip position in r (used with curvature smoothing), same step counts."""
    n = P.shape[0]
    Q = np.empty((2 * n, 2 * n))
    for k in range(n):
        for j in range(2 * n):
            Q[2 * k, j] = q[j]
            Q[2 * k + 1, j] = q[j]
        Q[2 * k, n + k] += fd_step
        Q[2 * k + 1, n + k] = max(q[n + k] - fd_step, 0.0)
    _, tips, _, _ = batch_solve(P, Q, h_max, smooth, steps, True, False, False, False)
    for k in range(n):
        dr = Q[2 * k, n + k] - Q[2 * k + 1, n + k]
        for a in range(3):
            J[a, n + k] = (tips[2 * k, a] - tips[2 * k + 1, a]) / dr


_HEADER = 5  # S, min_det, sigma_c, node count, segment count


@njit(cache=True)
def kernel_packed(P, q, h_max, smooth, what, steps_in, fd_step):
    """:func:`kernel` with its results packed into one flat buffer (one array to hand back to Python):
    returns (code, bad_index, buf); the layout is given by ``_layout``."""
    sol = kernel(P, q, h_max, smooth, what, steps_in, fd_step)
    n = P.shape[0]
    if sol.code == OK and smooth > 0.0 and (what & WANT_JACOBIAN) != 0:
        r_columns_fd(P, q, h_max, smooth, sol.steps, fd_step, sol.J)
    k = sol.node_s.shape[0]
    nseg = sol.steps.shape[0]
    size = _HEADER + 3 + 9 + 2 * n + 2 * n * n + 12 * n + 72 + 13 * k + nseg
    buf = np.empty(size)
    buf[0] = sol.S
    buf[1] = sol.min_det
    buf[2] = sol.sigma_c
    buf[3] = k
    buf[4] = nseg
    o = _HEADER
    for arr in (
        sol.tip_position.ravel(),
        sol.tip_rotation.ravel(),
        sol.alpha,
        sol.beta,
        sol.A.ravel(),
        sol.dalpha_dbeta.ravel(),
        sol.J.ravel(),
        sol.C.ravel(),
        sol.C_material.ravel(),
        sol.node_s,
        sol.node_p.ravel(),
        sol.node_R.ravel(),
    ):
        m = arr.shape[0]
        put(buf, o, arr)
        o += m
    for i in range(nseg):
        buf[o + i] = sol.steps[i]
    return sol.code, sol.bad_index, buf
