"""The tip→base RK4 pass of the unloaded CTR model with its variational equations (docs/model.md §2.7), for
``LANES`` robots side by side.

The model (docs/model.md §2; Rucker 2010 / Dupont 2010 in the Bishop-frame form of Gilbert 2016,
paper §2.1): with the tip angles ψ_L as joint variables the torsion problem is an initial value problem from the
tip s = s_L down to the most proximal actuator s = β_min.  Along the way we carry linearised (Jacobi) columns:

* N columns ∂/∂ψ_L — their torsion block gives A = ∂α/∂ψ_L and Gilbert's stability measure S = det A
  (docs/model.md §3.2), their geometry block the ψ_L columns of the hybrid Jacobian (§4.1);
* 6 columns ∂/∂(f, τ) of a tip wrench — the tip compliance C = X_w − X_ψ A⁻¹ B (§5.2);
* N columns ∂/∂β_j with breakpoint jump terms — the r columns of the Jacobian (§4.2 option B).

Lanes.  The state is an array Y (rows, LANES): column b is one lane, a robot with its own ψ_L and β carrying ``ncl``
variational columns.  One solve spreads its columns over the lanes (all lanes then hold the same robot, see
kernel.py); the finite differences of ∇S and ∇σ_C put one perturbed robot in each lane (gradients.py).  All lanes
of one pass share the breakpoint structure and the RK4 step counts (:func:`lane_groups` makes such batches).

Rows of a lane:
    0:N ψ_i,  N:2N m_i (torsional moments),  2N:2N+9 R (row-major),  2N+9:2N+12 p,
    2N+12:4N+12 (cos ψ_i, sin ψ_i) pairs, integrated as e_i' = 𝐉 e_i ψ_i' so the RHS needs no trigonometry;
    then per variational column c, at offset o = 4N+12 + c·W with W = 2N+6 (W = 2N when no column needs ω, δp):
    o:o+N δψ,  o+N:o+2N δm,  o+2N:o+2N+3 ω (body rotation δR = R ω̂),  o+2N+3:o+2N+6 δp.

Only s ∈ [0, s_L] is integrated.  Behind the plate (s < 0) the tubes are straight and torque-free in bending, so
m is constant and ψ linear in s: α_i = ψ_i(0) + β_i m_i(0)/k_it (§2.5), and the same closed form maps each
variational column to the actuators.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.extending import register_jitable

from ..tubes import LEN, LS
from .lanes import LANES, add, ld, mul, scale, st
from .linalg import det, det3, orthonormalise
from .rhs import MERGE_TOL, NOM, breakpoints, nominal_rhs, rhs, tube_flags

SMOOTH_STEPS = 4  # RK4 steps per smoothing width on a curvature-smoothing ramp (docs/model.md §2.6)


@njit(cache=True)
def segment_steps(P, beta, bps, h_max, smooth):
    """RK4 step counts (nseg,) for the segments between breakpoints bps (nseg+1,) [m] of the robot at β (N,) [m]:
    ⌈ℓ/h_max⌉ equal steps, and on a curvature-smoothing ramp (docs/model.md §2.6), where the precurvature changes
    fastest, steps no longer than smooth / SMOOTH_STEPS."""
    nseg = bps.shape[0] - 1
    steps = np.empty(max(nseg, 0), dtype=np.int64)
    for k in range(nseg):
        ell = bps[k + 1] - bps[k]
        steps[k] = max(1, int(math.ceil(ell / h_max - 1e-9)))
        if smooth > 0.0:
            for i in range(beta.shape[0]):
                _, cu = tube_flags(P, beta[i], i, bps[k], bps[k + 1])
                sig = 0.5 * (bps[k] + bps[k + 1]) - beta[i]
                if cu and (sig < P[i, LS] + smooth or sig > P[i, LEN] - smooth):
                    steps[k] = max(steps[k], int(math.ceil(SMOOTH_STEPS * ell / smooth - 1e-9)))
    return steps


@njit(cache=True)
def segment_code(P, beta, lo, hi):
    """The tube flags of one segment as an integer (bits 2i, 2i+1: tube i present, curved)."""
    code = 0
    for i in range(beta.shape[0]):
        pr, cu = tube_flags(P, beta[i], i, lo, hi)
        code |= (1 if pr else 0) << (2 * i)
        code |= (1 if cu else 0) << (2 * i + 1)
    return code


@njit(cache=True)
def s_tip(P, beta):
    """Arc length of the robot's tip, max_i β_i + L_i [m]."""
    s = -1e300
    for i in range(beta.shape[0]):
        s = max(s, beta[i] + P[i, LEN])
    return s


@njit(cache=True)
def structure(P, beta, smooth):
    """Breakpoints (nseg+1,) and segment flag codes (nseg,) of the robot at β (N,) [m]."""
    bps = breakpoints(P, beta, max(s_tip(P, beta), 0.0), smooth)
    codes = np.empty(max(bps.shape[0] - 1, 0), dtype=np.int64)
    for k in range(codes.shape[0]):
        codes[k] = segment_code(P, beta, bps[k], bps[k + 1])
    return bps, codes


@njit(cache=True)
def pass_signature(P, beta, smooth, h_max, steps_in):
    """What robots sharing one pass must agree on: each segment's tube flags and RK4 step count (steps_in if it
    fits the segments, else segment_steps), as one array (2·nseg,)."""
    bps, codes = structure(P, beta, smooth)
    nseg = codes.shape[0]
    steps = steps_in if steps_in.shape[0] == nseg else segment_steps(P, beta, bps, h_max, smooth)
    sig = np.empty(2 * nseg, dtype=np.int64)
    for k in range(nseg):
        sig[2 * k] = codes[k]
        sig[2 * k + 1] = max(steps[k], 1)
    return sig


@njit(cache=True)
def lane_groups(P, betas, smooth, h_max, steps_in):
    """Batches of at most LANES robots (betas (B, N) [m]) that can share a pass of :func:`integrate`: the same
    segments (tubes present and curved on each) and the same RK4 step counts (``steps_in`` where it fits, else
    chosen from h_max [m]).  Returns (group (B,), count): robot b goes to batch group[b]; batches fill in order."""
    B = betas.shape[0]
    sigs = [pass_signature(P, betas[b], smooth, h_max, steps_in) for b in range(B)]
    group = np.full(B, -1, dtype=np.int64)
    count = 0
    for lead in range(B):
        if group[lead] >= 0:
            continue
        c0 = sigs[lead]
        group[lead] = count
        size = 1
        for b in range(lead + 1, B):
            if size == LANES:
                break
            if group[b] >= 0:
                continue
            cb = sigs[b]
            same = cb.shape[0] == c0.shape[0]
            for k in range(cb.shape[0] if same else 0):
                same = same and cb[k] == c0[k]
            if same:
                group[b] = count
                size += 1
        count += 1
    return group, count


@register_jitable(cache=True)
def integrate(
    P, psi, beta, h_max, smooth, Z0, ncl, geom, frame, forced, Fdir, Tdir, jb, want_nodes, want_det, steps_in
):
    """One RK4 pass from the tip s_L down to the plate s = 0 for LANES robots (docs/model.md §2.7, with the
    §3.2/§4/§5.2 columns).

    Args:
        P: (N, k) tube parameters (TubeSet.params; columns named in tubes.py).
        psi, beta: (N, LANES) ψ_L [rad] and β [m] of each lane (lane 0 decides the segments; see lane_groups).
        h_max: largest RK4 step [m].  smooth: curvature smoothing width [m] (0 = sharp steps).
        Z0: (ncl·W, LANES) the variational columns at the tip.  geom: columns carry (ω, δp).  frame: integrate R, p
        (geometry columns need them).  forced, Fdir, Tdir (3·ncl, LANES): the tip-wrench columns (rhs.rhs).
        jb: (ncl, LANES) column c of lane b is ∂/∂β_jb (gets the breakpoint jump terms), or −1.
        want_nodes: store lane 0's backbone nodes.  want_det: track det Ψ(s) of the ψ_L columns, which are the
        first N columns in the order (lane 0 slots 0..ncl−1, lane 1 ...).
        steps_in: (nseg,) step counts to reuse, or an empty array (then segment_steps).
    Returns:
        Y (rows, LANES) at s = 0, min_det (smallest det Ψ over the nodes, +inf unless want_det),
        node_s (k,), node_y (k, 12) [R row-major, p] of lane 0 in tip coordinates ordered tip→base, steps (nseg,).
    """
    n = P.shape[0]
    W = 2 * n + (6 if geom else 0)
    base = 4 * n + NOM
    size = base + ncl * W
    r0 = 2 * n
    Y = np.zeros((size, LANES))
    for b in range(LANES):
        for i in range(n):
            Y[i, b] = psi[i, b]
            Y[r0 + NOM + 2 * i, b] = math.cos(psi[i, b])
            Y[r0 + NOM + 2 * i + 1, b] = math.sin(psi[i, b])
        Y[r0, b] = 1.0
        Y[r0 + 4, b] = 1.0
        Y[r0 + 8, b] = 1.0
    for i in range(ncl * W):
        st(Y, base + i, ld(Z0, i))
    b0 = np.empty(n)
    for i in range(n):
        b0[i] = beta[i, 0]
    bps0 = breakpoints(P, b0, max(s_tip(P, b0), 0.0), smooth)
    nbp = bps0.shape[0]
    nseg = nbp - 1
    bps = np.empty((nbp, LANES))
    for b in range(LANES):
        same = True
        for i in range(n):
            same = same and beta[i, b] == b0[i]
        bl = bps0
        if not same:
            bb = np.empty(n)
            for i in range(n):
                bb[i] = beta[i, b]
            bl = breakpoints(P, bb, max(s_tip(P, bb), 0.0), smooth)
            if bl.shape[0] != nbp:
                raise ValueError("integrate: the lanes of one pass must share their breakpoint structure")
        for k in range(nbp):
            bps[k, b] = bl[k]
    if steps_in.shape[0] == nseg:
        steps = steps_in.copy()
        for k in range(nseg):
            steps[k] = max(steps[k], 1)
    else:
        steps = segment_steps(P, b0, bps0, h_max, smooth)
    total = 0
    for k in range(nseg):
        total += steps[k]
    nnodes = total + 1 if want_nodes else 0
    node_s = np.empty(nnodes)
    node_y = np.empty((nnodes, 12))
    # scratch, allocated once per pass
    F = np.empty((2 * n, LANES))
    # the RHS's one work array: rows 0:size the stage's state, then k1 … k4 (rows a pass does not integrate stay 0)
    K = np.zeros((5 * size, LANES))
    present = np.zeros(n, dtype=np.bool_)
    curved = np.zeros(n, dtype=np.bool_)
    Psi = np.empty((n, n))
    psi_row = np.empty(n, dtype=np.int64)  # where det Ψ's column c lives: row offset and lane (no division per step)
    psi_lane = np.empty(n, dtype=np.int64)
    for c in range(n):
        psi_row[c] = base + (c % max(ncl, 1)) * W
        psi_lane[c] = c // max(ncl, 1)
    M3 = np.empty((3, 3))
    R9 = np.empty(9)
    # the rows this pass integrates, as two ranges: all rows, or all but R and p (rows r0:r0+12) without the frame
    spans = ((0, r0), (r0 if frame else r0 + NOM, size))
    inv_smooth = 1.0 / smooth if smooth > 0.0 else 0.0
    jumps = False
    for c in range(ncl):
        for b in range(LANES):
            jumps = jumps or jb[c, b] >= 0
    JW = np.zeros((3 * base if jumps else 0, LANES))  # beta_jumps' work array
    min_det = np.inf
    inode = 0
    if want_nodes:
        node_s[0] = bps0[nseg]
        for i in range(12):
            node_y[0, i] = Y[r0 + i, 0]
        inode = 1

    for k in range(nseg - 1, -1, -1):
        for i in range(n):
            present[i], curved[i] = tube_flags(P, b0[i], i, bps0[k], bps0[k + 1])
        if jumps:
            beta_jumps(Y, k + 1, bps, n, P, beta, inv_smooth, ncl, W, jb, F, JW)
        ns = steps[k]
        hh = (  # integrate towards the base: h = −(hi − lo)/ns in each lane
            -((bps[k + 1, 0] - bps[k, 0]) / ns),
            -((bps[k + 1, 1] - bps[k, 1]) / ns),
            -((bps[k + 1, 2] - bps[k, 2]) / ns),
            -((bps[k + 1, 3] - bps[k, 3]) / ns),
        )
        half = scale(hh, 0.5)
        sixth = (hh[0] / 6.0, hh[1] / 6.0, hh[2] / 6.0, hh[3] / 6.0)
        s = ld(bps, k + 1)
        for _ in range(ns):
            for stage in range(4):  # classic RK4, one call site so that the RHS is inlined once
                if stage == 0:
                    for lo, hi in spans:
                        for i in range(lo, hi):
                            st(K, i, ld(Y, i))
                    ss = s
                else:
                    cst = hh if stage == 3 else half
                    prev = size * stage
                    for lo, hi in spans:
                        for i in range(lo, hi):
                            st(K, i, add(ld(Y, i), mul(cst, ld(K, prev + i))))
                    ss = add(s, cst)
                rhs(
                    K,
                    size * (stage + 1),
                    ss,
                    n,
                    P,
                    beta,
                    present,
                    curved,
                    inv_smooth,
                    frame,
                    ncl,
                    geom,
                    forced,
                    Fdir,
                    Tdir,
                    F,
                )
            for lo, hi in spans:
                for i in range(lo, hi):
                    k1, k2, k3, k4 = ld(K, size + i), ld(K, 2 * size + i), ld(K, 3 * size + i), ld(K, 4 * size + i)
                    st(Y, i, add(ld(Y, i), mul(sixth, add(add(k1, scale(add(k2, k3), 2.0)), k4))))
            s = add(s, hh)
            if want_det:  # conjugate-point check: det Ψ(s) at every node (§3.2 robustness note)
                if n == 3:  # on Y itself, without gathering Ψ: Ψ[a, c] = Y[psi_row[c] + a, psi_lane[c]]
                    r_0, r_1, r_2 = psi_row[0], psi_row[1], psi_row[2]
                    l0, l1, l2 = psi_lane[0], psi_lane[1], psi_lane[2]
                    d = det3(
                        Y[r_0, l0],
                        Y[r_1, l1],
                        Y[r_2, l2],
                        Y[r_0 + 1, l0],
                        Y[r_1 + 1, l1],
                        Y[r_2 + 1, l2],
                        Y[r_0 + 2, l0],
                        Y[r_1 + 2, l1],
                        Y[r_2 + 2, l2],
                    )
                else:
                    for c in range(n):
                        rc, lc = psi_row[c], psi_lane[c]
                        for a in range(n):
                            Psi[a, c] = Y[rc + a, lc]
                    d = det(Psi, n)
                min_det = min(min_det, d)
            if want_nodes:
                node_s[inode] = s[0]
                for i in range(12):
                    node_y[inode, i] = Y[r0 + i, 0]
                inode += 1
        if frame:
            orthonormalise(Y, r0, LANES, M3, R9)
        for i in range(n):
            e = r0 + NOM + 2 * i
            for b in range(LANES):
                nrm = math.sqrt(Y[e, b] ** 2 + Y[e + 1, b] ** 2)
                Y[e, b] /= nrm
                Y[e + 1, b] /= nrm
    if jumps:
        beta_jumps(Y, 0, bps, n, P, beta, inv_smooth, ncl, W, jb, F, JW)
    return Y, min_det, node_s, node_y, steps


@register_jitable(cache=True)
def beta_jumps(Y, m, bps, n, P, beta, inv_smooth, ncl, W, jb, F, JW):
    """Jump terms of the β columns at breakpoint node bps[m] (docs/model.md §4.2 B, one-sided for increasing β).

    Moving a breakpoint of tube j up by ε turns the sliver (b, b+ε) from `flags above b` into `flags above b with
    tube j in its state below b`, so z_j += f(above) − f(above, j switched), evaluated at the state y(b).  Above the
    tip there is no robot: f(above) = 0 there, which gives the tip shift z_j = −f(s_L⁻) of the distal-most tube.
    Lane 0 decides where tube j's breakpoints are (lanes with β columns hold one robot).  JW (3·(4N+12), LANES)
    is scratch: the nominal state, then f(above), then f(switched)."""
    nseg = bps.shape[0] - 1
    b = bps[m, 0]
    s = ld(bps, m)
    is_tip = m == nseg
    base = 4 * n + NOM
    pres = np.zeros(n, dtype=np.bool_)
    curv = np.zeros(n, dtype=np.bool_)
    U = np.empty((4, LANES))  # u_B above, then switched
    for j in range(n):
        bj = beta[j, 0]
        if not (abs(b - bj) < MERGE_TOL or abs(b - bj - P[j, LS]) < MERGE_TOL or abs(b - bj - P[j, LEN]) < MERGE_TOL):
            continue
        for i in range(n):
            if is_tip:
                pres[i] = False
                curv[i] = False
            else:
                pres[i], curv[i] = tube_flags(P, beta[i, 0], i, b, bps[m + 1, 0])
        for i in range(base):
            st(JW, i, ld(Y, i))
        for side in range(2):  # f(above), then f(above, tube j switched to its state below b)
            if side == 1:
                if m > 0:
                    pres[j], curv[j] = tube_flags(P, bj, j, bps[m - 1, 0], b)
                else:  # just behind the plate
                    pres[j], curv[j] = tube_flags(P, bj, j, -2.0 * MERGE_TOL, 0.0)
            ux, uy, _ = nominal_rhs(JW, (side + 1) * base, s, n, P, beta, pres, curv, inv_smooth, True, F)
            st(U, 2 * side, ux)
            st(U, 2 * side + 1, uy)
        if is_tip:
            for i in range(base):
                st(JW, base + i, (0.0, 0.0, 0.0, 0.0))
            st(U, 0, (0.0, 0.0, 0.0, 0.0))
            st(U, 1, (0.0, 0.0, 0.0, 0.0))
        for c in range(ncl):
            o = base + c * W
            for lane in range(LANES):
                if jb[c, lane] != j:
                    continue
                for i in range(2 * n):
                    Y[o + i, lane] += JW[base + i, lane] - JW[2 * base + i, lane]
                Y[o + 2 * n, lane] += U[0, lane] - U[2, lane]
                Y[o + 2 * n + 1, lane] += U[1, lane] - U[3, lane]
                for r in range(3):  # δp: p' = R e3 on both sides, except at the tip where it switches on
                    Y[o + 2 * n + 3 + r, lane] += JW[base + 2 * n + 9 + r, lane] - JW[2 * base + 2 * n + 9 + r, lane]
