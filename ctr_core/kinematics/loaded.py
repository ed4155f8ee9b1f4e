"""The CTR under a tip load (docs/model.md §5.1): the exact nonlinear equilibrium at fixed actuators, compiled.

The loaded model adds the internal force n and moment m to the unloaded IVP (rhs.py), in the coordinates of the
tip frame (R(s_L) = I):

    n' = 0,   m' = n × (R e3),   u_B = (Σ_i k_ib F_i + (Rᵀ m)_xy) / K        (the body moment adds curvature)
    ψ_i' = m_i / k_it,   m_i' = k_ib F_iᵀ 𝐉 u_B,   R' = R û_B,   p' = R e3
    at the tip: n = f_t, m = τ_t (the wrench in the tip frame, moment about the tip), m_1 = τ_t,z

It is still an IVP in the tip angles ψ_L (:func:`loaded_pass`).  Behind the plate the plate takes every load, so
α_i = ψ_i(0) + β_i m_i(0)/k_it as in the unloaded model.  A load given in the base frame with the actuators held
(α, β fixed) is the root x = (ψ_L, f_t, τ_t) of

    α(ψ_L, f_t, τ_t) = α₀,     R_tip f_t = f_base,     R_tip τ_t = τ_base

(the tip frame rotates with the load, so the tip-frame wrench is an unknown too).  A load a point back from the
tip (``load_back`` [m] of arc length, on the inner tube) is one more breakpoint where n, m and m_1 jump; the
stretch beyond it carries nothing (docs/model.md §5.1).  :func:`loaded_equilibrium`
solves it by Newton's method with a finite-difference Jacobian (N + 6 passes per iteration) and a backtracking
line search, ramping the load up from zero so that the equilibrium found is the one the robot reaches as the
load is applied (a loaded CTR can have several).  α₀ is the actuator angles of the unloaded robot at the given ψ_L, from the same pass with zero
load, so a zero load returns the unloaded robot exactly.  The pass is the unloaded kernel's nominal pass (same
breakpoints, RK4 steps, (cos ψ, sin ψ) states and re-orthonormalisation; integrate.py) with n and m added, so its
zero-load tip equals ``solve()``'s to rounding.  Sharp model only.  Units: SI (m, rad, N, N·m).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..joints import beta_from_r
from ..tubes import INVKT, KAPPA, KB, LEN
from .integrate import s_tip, segment_steps
from .kernel import base_frame_nodes
from .linalg import put, solve_linear
from .rhs import MERGE_TOL, breakpoints, tube_flags

__all__ = ["loaded_pass", "loaded_equilibrium", "load_breakpoints", "LOAD_TOL", "LOAD_MAX_ITER", "LOAD_BUDGET"]

LOAD_TOL = 1e-12  # Newton stops when |α − α₀| [rad] and the wrench residual (relative) are below this
LOAD_MAX_ITER = 20  # Newton iterations per load step
LOAD_BUDGET = 100_000  # Newton iterations in all, for callers without a deadline
RAMP_JUMP = 0.25  # rad: a load step may move no tip angle further than this (else it is halved)
RAMP_MIN = 1.0 / 4096  # the smallest load step, as a fraction of the load
_FD_PSI = 1e-7  # rad: finite-difference steps of the Newton Jacobian
_FD_FORCE = 1e-7  # N
_FD_MOMENT = 1e-9  # N·m


@njit(cache=True)
def _rhs(y, n, P, present, curved, dy):
    """d/ds of the loaded state y (4N+18,): rows ψ 0:N, m_i N:2N, R 2N:2N+9 (row-major), p 2N+9:2N+12,
    (cos ψ_i, sin ψ_i) 2N+12:4N+12, n 4N+12:4N+15, m 4N+15:4N+18."""
    r0 = 2 * n
    e0 = r0 + 12
    nv = 4 * n + 12
    mv = nv + 3
    K = 0.0
    for i in range(n):
        if present[i]:
            K += P[i, KB]
    invK = 1.0 / K if K > 0.0 else 0.0
    ux = 0.0
    uy = 0.0
    for i in range(n):
        if curved[i]:
            ux += P[i, KB] * P[i, KAPPA] * y[e0 + 2 * i]
            uy += P[i, KB] * P[i, KAPPA] * y[e0 + 2 * i + 1]
    for k in range(3):  # (Rᵀ m)_xy: the internal moment in the body frame
        ux += y[r0 + 3 * k] * y[mv + k]
        uy += y[r0 + 3 * k + 1] * y[mv + k]
    ux *= invK
    uy *= invK
    for i in range(n):
        if present[i]:
            dpsi = y[n + i] * P[i, INVKT]
            dy[i] = dpsi
            dy[e0 + 2 * i] = -y[e0 + 2 * i + 1] * dpsi
            dy[e0 + 2 * i + 1] = y[e0 + 2 * i] * dpsi
            if curved[i]:
                fx = P[i, KAPPA] * y[e0 + 2 * i]
                fy = P[i, KAPPA] * y[e0 + 2 * i + 1]
                dy[n + i] = P[i, KB] * (fy * ux - fx * uy)
            else:
                dy[n + i] = 0.0
        else:
            dy[i] = 0.0
            dy[n + i] = 0.0
            dy[e0 + 2 * i] = 0.0
            dy[e0 + 2 * i + 1] = 0.0
    for r in range(3):  # R' = R û_B,  p' = R e3
        a = y[r0 + 3 * r]
        b = y[r0 + 3 * r + 1]
        c = y[r0 + 3 * r + 2]
        dy[r0 + 3 * r] = -uy * c
        dy[r0 + 3 * r + 1] = ux * c
        dy[r0 + 3 * r + 2] = uy * a - ux * b
        dy[r0 + 9 + r] = c
    for k in range(3):  # n' = 0,  m' = n × (R e3)
        dy[nv + k] = 0.0
    t0 = y[r0 + 2]
    t1 = y[r0 + 5]
    t2 = y[r0 + 8]
    dy[mv] = y[nv + 1] * t2 - y[nv + 2] * t1
    dy[mv + 1] = y[nv + 2] * t0 - y[nv] * t2
    dy[mv + 2] = y[nv] * t1 - y[nv + 1] * t0


@njit(cache=True)
def loaded_pass(P, psi, beta, f_tip, tau_tip, bps, steps, load_k, want_nodes):
    """One RK4 pass of the loaded model from the tip to the plate.

    Args:
        P: (N, k) tube parameters.  psi (N,) tip angles ψ_L [rad], beta (N,) actuator positions [m].
        f_tip (3,) [N], tau_tip (3,) [N·m]: the load's wrench in the tip frame (moment about the load point).
        bps (nseg+1,), steps (nseg,): breakpoints [m] and RK4 step counts (``breakpoints``, ``segment_steps``).
        load_k: the breakpoint the load acts at (``nseg``: the tip; ``load_breakpoints``).  Between the tip and
            it the robot carries no load (n = m = 0); there n jumps by f_tip, m by tau_tip and tube 1's torsion
            m_1 by tau_tip's component along the backbone (docs/model.md §5.1).
        want_nodes: also return the backbone nodes.
    Returns:
        alpha (N,) actuator angles [rad]; R0 (3, 3) and p0 (3,): the plate frame and point in tip coordinates
        (so R_tip = R0ᵀ, p_tip = −R0ᵀ p0 in the base frame); node_s (k,) [m] and node_y (k, 12) [R row-major, p]
        in tip coordinates, ordered tip → plate (k = 0 unless want_nodes).
    """
    n = P.shape[0]
    size = 4 * n + 18
    r0 = 2 * n
    e0 = r0 + 12
    y = np.zeros(size)
    for i in range(n):
        y[i] = psi[i]
        y[e0 + 2 * i] = math.cos(psi[i])
        y[e0 + 2 * i + 1] = math.sin(psi[i])
    y[r0] = 1.0
    y[r0 + 4] = 1.0
    y[r0 + 8] = 1.0
    nseg = bps.shape[0] - 1
    total = 0
    for k in range(nseg):
        total += steps[k]
    nnodes = total + 1 if want_nodes else 0
    node_s = np.empty(nnodes)
    node_y = np.empty((nnodes, 12))
    if want_nodes:
        node_s[0] = bps[nseg]
        for i in range(12):
            node_y[0, i] = y[r0 + i]
    inode = 1
    k1 = np.empty(size)
    k2 = np.empty(size)
    k3 = np.empty(size)
    k4 = np.empty(size)
    tmp = np.empty(size)
    present = np.zeros(n, dtype=np.bool_)
    curved = np.zeros(n, dtype=np.bool_)
    for k in range(nseg - 1, -1, -1):
        if k + 1 == load_k:  # the load's point: n and m jump, the torque along the backbone goes into tube 1
            for a in range(3):
                y[4 * n + 12 + a] += f_tip[a]
                y[4 * n + 15 + a] += tau_tip[a]
                y[n] += y[r0 + 3 * a + 2] * tau_tip[a]
        for i in range(n):
            present[i], curved[i] = tube_flags(P, beta[i], i, bps[k], bps[k + 1])
        ns = max(steps[k], 1)
        h = -((bps[k + 1] - bps[k]) / ns)
        s = bps[k + 1]
        for _ in range(ns):
            _rhs(y, n, P, present, curved, k1)
            for i in range(size):
                tmp[i] = y[i] + 0.5 * h * k1[i]
            _rhs(tmp, n, P, present, curved, k2)
            for i in range(size):
                tmp[i] = y[i] + 0.5 * h * k2[i]
            _rhs(tmp, n, P, present, curved, k3)
            for i in range(size):
                tmp[i] = y[i] + h * k3[i]
            _rhs(tmp, n, P, present, curved, k4)
            for i in range(size):
                y[i] += h / 6.0 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
            s += h
            if want_nodes:
                node_s[inode] = s
                for i in range(12):
                    node_y[inode, i] = y[r0 + i]
                inode += 1
        # back onto SO(3) (one polar-decomposition Newton step) and the unit circle, as the unloaded pass does
        M = np.empty((3, 3))
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for c in range(3):
                    acc += y[r0 + 3 * c + a] * y[r0 + 3 * c + b]
                M[a, b] = -0.5 * acc
            M[a, a] += 1.5
        Rn = np.empty(9)
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for c in range(3):
                    acc += y[r0 + 3 * a + c] * M[c, b]
                Rn[3 * a + b] = acc
        for i in range(9):
            y[r0 + i] = Rn[i]
        for i in range(n):
            nrm = math.sqrt(y[e0 + 2 * i] ** 2 + y[e0 + 2 * i + 1] ** 2)
            y[e0 + 2 * i] /= nrm
            y[e0 + 2 * i + 1] /= nrm
    alpha = np.empty(n)
    for i in range(n):  # straight transmission behind the plate (the plate reacts the external load)
        alpha[i] = y[i] + beta[i] * y[n + i] * P[i, INVKT]
    R0 = np.empty((3, 3))
    p0 = np.empty(3)
    for a in range(3):
        p0[a] = y[r0 + 9 + a]
        for b in range(3):
            R0[a, b] = y[r0 + 3 * a + b]
    return alpha, R0, p0, node_s, node_y


@njit(cache=True)
def _residual(P, x, beta, alpha0, f_base, tau_base, fs, ts, bps, steps, load_k, out):
    """out (N+6,) = (α − α₀ [rad], (R_tip f_t − f_base)/fs, (R_tip τ_t − τ_base)/ts) at x = (ψ_L, f_t, τ_t);
    returns the pass's R0 (3, 3)."""
    n = P.shape[0]
    alpha, R0, _p0, _s, _y = loaded_pass(P, x[:n], beta, x[n : n + 3], x[n + 3 : n + 6], bps, steps, load_k, False)
    for i in range(n):
        out[i] = alpha[i] - alpha0[i]
    for a in range(3):  # R_tip = R0ᵀ
        fa = 0.0
        ta = 0.0
        for b in range(3):
            fa += R0[b, a] * x[n + b]
            ta += R0[b, a] * x[n + 3 + b]
        out[n + a] = (fa - f_base[a]) / fs
        out[n + 3 + a] = (ta - tau_base[a]) / ts
    return R0


@njit(cache=True)
def _gauss(A, b):
    """x = A⁻¹ b (m,) for a small dense A (m, m) (linalg.solve_linear); NaN if singular: an exactly singular Newton
    matrix (a wrench component with no effect, e.g. an axial force on a straight robot) ends the Newton iteration,
    not the control step."""
    return solve_linear(A, np.ascontiguousarray(b).reshape(b.shape[0], 1))[:, 0]


@njit(cache=True)
def _norm(v):
    acc = 0.0
    for i in range(v.shape[0]):
        acc = max(acc, abs(v[i]))
    return acc


@njit(cache=True)
def _newton(P, x, beta, alpha0, f_base, tau_base, bps, steps, load_k, tol, max_iter):
    """Newton's method with a forward-difference Jacobian and backtracking on x (N+6,) in place, for the load
    (f_base [N], tau_base [N·m]); returns (converged, iterations)."""
    n = P.shape[0]
    m = n + 6
    fs = max(math.sqrt(f_base[0] ** 2 + f_base[1] ** 2 + f_base[2] ** 2), 1e-3)
    ts = max(math.sqrt(tau_base[0] ** 2 + tau_base[1] ** 2 + tau_base[2] ** 2), 1e-5)
    g = np.empty(m)
    gt = np.empty(m)
    Jm = np.empty((m, m))
    xt = np.empty(m)
    _residual(P, x, beta, alpha0, f_base, tau_base, fs, ts, bps, steps, load_k, g)
    res = _norm(g)
    converged = res < tol
    it = 0
    while not converged and it < max_iter and np.isfinite(res):
        it += 1
        for c in range(m):  # forward-difference Jacobian
            d = _FD_PSI if c < n else (_FD_FORCE if c < n + 3 else _FD_MOMENT)
            put(xt, 0, x)
            xt[c] += d
            _residual(P, xt, beta, alpha0, f_base, tau_base, fs, ts, bps, steps, load_k, gt)
            for a in range(m):
                Jm[a, c] = (gt[a] - g[a]) / d
        dx = _gauss(Jm, -g)
        if not np.all(np.isfinite(dx)):
            break
        t = 1.0
        accepted = False
        rt = res
        for _ in range(12):  # backtracking: accept the first step that lowers the residual
            for a in range(m):
                xt[a] = x[a] + t * dx[a]
            _residual(P, xt, beta, alpha0, f_base, tau_base, fs, ts, bps, steps, load_k, gt)
            rt = _norm(gt)
            if np.isfinite(rt) and rt < res:
                accepted = True
                break
            t *= 0.5
        if not accepted:
            break
        put(x, 0, xt)
        put(g, 0, gt)
        step = 0.0
        for a in range(n):
            step = max(step, abs(t * dx[a]))
        res = rt
        converged = res < tol or (step < 1e-15 and res < 1e3 * tol)
    return converged, it


@njit(cache=True)
def load_breakpoints(bps, s_load):
    """The breakpoints bps (nseg+1,) [m] with the load's arc length s_load [m] among them (merged with one within
    MERGE_TOL), and its index: (bps', load_k).  s_load = bps[-1] (the tip) gives bps itself and nseg."""
    k = bps.shape[0] - 1
    while k > 0 and bps[k] - s_load > MERGE_TOL:
        k -= 1
    if abs(bps[k] - s_load) <= MERGE_TOL:
        return bps, k
    out = np.empty(bps.shape[0] + 1)
    put(out, 0, bps[: k + 1])
    out[k + 1] = s_load
    put(out, k + 2, bps[k + 1 :])
    return out, k + 1


@njit(cache=True)
def loaded_equilibrium(P, psi0, r, f_base, tau_base, load_back, h_max, guess, tol, max_iter, budget):
    """The robot under a point wrench (f_base [N], tau_base [N·m] about the load's point, base frame) on the
    backbone load_back [m] of arc length from the tip (0: on the tip), with its actuators where the unloaded robot
    at tip angles psi0 (N,) [rad] and exposed lengths r (N,) [m] has them.  load_back is clamped to
    [0, exposed length].

    A loaded CTR can have several equilibria at the same actuators.  The one returned is the one the robot
    reaches when the load is applied gradually: the load is ramped from 0 to its value (steps halved where Newton
    fails or a tip angle would move by more than RAMP_JUMP at once, doubled after a success), each step starting
    from the last.  If the ramp cannot go on (a fold: the robot would snap under the load) the result is not
    converged.  ``guess`` (N+6,) is the solution for a nearby load (a live loop's last period), tried first at
    the full load; an empty array skips it.  ``budget`` caps the Newton iterations in all (a real-time caller's
    time limit); running out of it is not converged.

    Returns (converged, iterations, x (N+6,) = (ψ_L, f_t, τ_t), alpha0 (N,), tip0 (3,), R_tip (3,3),
    p_tip (3,), node_s (k,), node_p (k,3), node_R (k,3,3)): alpha0/tip0 of the unloaded robot (the same pass at
    zero load), the loaded tip pose and backbone in the base frame, nodes ordered plate → tip.
    """
    n = P.shape[0]
    m = n + 6
    beta = beta_from_r(P[:, LEN].copy(), r)
    sl = max(s_tip(P, beta), 0.0)
    bps, load_k = load_breakpoints(breakpoints(P, beta, sl, 0.0), max(sl - max(load_back, 0.0), 0.0))
    steps = segment_steps(P, beta, bps, h_max, 0.0)
    zero = np.zeros(3)
    alpha0, R00, p00, _s, _y = loaded_pass(P, psi0, beta, zero, zero, bps, steps, load_k, False)
    tip0 = np.empty(3)
    for a in range(3):
        tip0[a] = -(R00[0, a] * p00[0] + R00[1, a] * p00[1] + R00[2, a] * p00[2])
    x = np.empty(m)
    put(x, 0, psi0)
    x[n:] = 0.0
    its = 0
    converged = False
    if guess.shape[0] == m:
        xt = guess.copy()
        converged, it = _newton(P, xt, beta, alpha0, f_base, tau_base, bps, steps, load_k, tol, min(max_iter, budget))
        its += it
        for i in range(n):
            converged = converged and abs(xt[i] - guess[i]) <= RAMP_JUMP
        if converged:
            put(x, 0, xt)
    if not converged:
        lam = 0.0
        dlam = 1.0
        R0 = R00.copy()
        fl = np.empty(3)
        tl = np.empty(3)
        while lam < 1.0:
            lt = min(1.0, lam + dlam)
            xt = x.copy()
            for a in range(3):  # the next load in the last tip frame: R_tipᵀ f = R0 f
                fl[a] = lt * f_base[a]
                tl[a] = lt * tau_base[a]
            for a in range(3):
                xt[n + a] = R0[a, 0] * fl[0] + R0[a, 1] * fl[1] + R0[a, 2] * fl[2]
                xt[n + 3 + a] = R0[a, 0] * tl[0] + R0[a, 1] * tl[1] + R0[a, 2] * tl[2]
            ok, it = _newton(P, xt, beta, alpha0, fl, tl, bps, steps, load_k, tol, min(max_iter, max(budget - its, 1)))
            its += it
            for i in range(n):
                ok = ok and abs(xt[i] - x[i]) <= RAMP_JUMP
            if ok:
                put(x, 0, xt)
                lam = lt
                dlam = min(2.0 * dlam, 1.0)
                _a, R0, _p, _s, _y = loaded_pass(
                    P, x[:n], beta, x[n : n + 3], x[n + 3 : n + 6], bps, steps, load_k, False
                )
            else:
                dlam *= 0.5
                if dlam < RAMP_MIN:
                    break
            if its >= budget:
                break
        converged = lam >= 1.0
    _alpha, R0, p0, node_s, node_y = loaded_pass(
        P, x[:n], beta, x[n : n + 3], x[n + 3 : n + 6], bps, steps, load_k, True
    )
    R_tip = R0.T.copy()
    p_tip = -(R_tip @ p0)
    out_s, out_p, out_R = base_frame_nodes(node_s, node_y, R_tip, p0)
    return converged, its, x, alpha0, tip0, R_tip, p_tip, out_s, out_p, out_R
