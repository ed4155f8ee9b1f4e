"""An independent, slow reference implementation of the *loaded* CTR model (docs/model.md §5.1) with scipy.

It integrates the full loaded IVP from the tip to the most proximal actuator with DOP853 at tight tolerances,
segment by segment, and knows nothing of the variational equations.  Tests derive S, Jacobians and compliances
from it by finite differences and compare them with the compiled kernel.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from ctr_core.joints import beta_from_r
from ctr_core.tubes import as_tube_set


def _pass(ts, psiL, r, f_tip, tau_tip, rtol, atol):
    """One tip→plate integration of the loaded IVP at tip angles psiL (N,) [rad] and exposed lengths r (N,) [m]
    under the tip-frame wrench (f_tip [N], tau_tip [N·m]); returns the tip pose in the base frame and α (N,)."""
    n = ts.n
    kb = np.array([t.bending_stiffness for t in ts])
    kt = np.array([t.torsional_stiffness for t in ts])
    kap = np.array([t.curvature for t in ts])
    Ls = np.array([t.straight_length for t in ts])
    L = np.array([t.length for t in ts])
    beta = beta_from_r(L, np.asarray(r, float).copy())
    d = beta + L
    sL = d.max()
    bps = sorted(set([b for b in np.r_[0.0, beta, beta + Ls, d] if beta.min() <= b <= sL]))
    # y = [psi (n), m_i (n), R (9), p (3), nvec (3), mvec (3)]
    y = np.zeros(2 * n + 18)
    y[:n] = psiL
    y[n] = tau_tip[2]
    y[2 * n : 2 * n + 9] = np.eye(3).ravel()
    y[2 * n + 12 : 2 * n + 15] = f_tip
    y[2 * n + 15 : 2 * n + 18] = tau_tip
    y0_plate = None
    for hi, lo in zip(bps[::-1][:-1], bps[::-1][1:]):
        mid = 0.5 * (hi + lo)
        present = (mid > beta) & (mid < d)
        kloc = np.where(present & (mid > beta + Ls), kap, 0.0)
        above = mid > 0
        if not above and y0_plate is None:
            y0_plate = y.copy()
        if not above:  # the plate reacts all external loads
            y[2 * n + 12 :] = 0.0

        pres = present.astype(float)  # the per-segment constants of the right-hand side
        kb_loc = kb * kloc  # k_b,i κ_i of the tubes present (kloc is 0 where a tube is absent or straight)
        K = kb[present].sum()
        bend = above and K > 0
        twist = kb_loc if above else np.zeros(n)  # zero below the plate (s < 0)
        inv_kt = pres / kt

        def rhs(s, y):
            # Plain scalar and small-vector arithmetic (the same equations): np.cross and np.stack in here cost
            # most of the reference's time.
            psi = y[:n]
            c, sn = np.cos(psi), np.sin(psi)
            R = y[2 * n : 2 * n + 9].reshape(3, 3)
            r0, r1, r2 = R[:, 0], R[:, 1], R[:, 2]
            dy = np.zeros(y.shape[0])
            if bend:  # u = (Σ k_b,i κ_i (cos ψ_i, sin ψ_i) + (Rᵀ m)_xy) / Σ k_b,i
                mv = y[2 * n + 15 : 2 * n + 18]
                u0 = (kb_loc @ c + r0 @ mv) / K
                u1 = (kb_loc @ sn + r1 @ mv) / K
            else:
                u0 = u1 = 0.0
            dy[:n] = y[n : 2 * n] * inv_kt
            dy[n : 2 * n] = twist * (sn * u0 - c * u1)
            # R' = R û with u = (u0, u1, 0): columns (-u1 R_z, u0 R_z, u1 R_x - u0 R_y)
            Rd = dy[2 * n : 2 * n + 9].reshape(3, 3)
            Rd[:, 0] = -u1 * r2
            Rd[:, 1] = u0 * r2
            Rd[:, 2] = u1 * r0 - u0 * r1
            dy[2 * n + 9 : 2 * n + 12] = r2
            if above:  # m' = n × R_z
                nv = y[2 * n + 12 : 2 * n + 15]
                dy[2 * n + 15] = nv[1] * r2[2] - nv[2] * r2[1]
                dy[2 * n + 16] = nv[2] * r2[0] - nv[0] * r2[2]
                dy[2 * n + 17] = nv[0] * r2[1] - nv[1] * r2[0]
            return dy

        sol = solve_ivp(rhs, (hi, lo), y, method="DOP853", rtol=rtol, atol=atol)
        y = sol.y[:, -1].copy()
        if lo == 0.0:
            y0_plate = y.copy()
    if y0_plate is None:
        y0_plate = y.copy()
    R0 = y0_plate[2 * n : 2 * n + 9].reshape(3, 3)
    p0 = y0_plate[2 * n + 9 : 2 * n + 12]
    # α from the state at β_min: every tube's ψ is frozen below its own β_i
    return R0.T, -R0.T @ p0, y[:n].copy()


def loaded_tip(tubes, q, force_base=(0.0, 0.0, 0.0), moment_base=(0.0, 0.0, 0.0), rtol=1e-11, atol=1e-13):
    """Tip position (3,) [m] and rotation (3,3) in the base frame and actuator angles α (N,) [rad] of the robot at
    tip angles ψ_L = q[:N] and exposed lengths r = q[N:], under a tip wrench given in the base frame
    (force [N], moment about the tip [N·m]).

    The wrench is applied in the tip frame of the unloaded robot (equivalent to first order in the load)."""
    ts = as_tube_set(tubes)
    n = ts.n
    q = np.asarray(q, float)
    fb = np.asarray(force_base, float)
    mb = np.asarray(moment_base, float)
    zero = np.zeros(3)
    R_tip, p_tip, alpha = _pass(ts, q[:n], q[n:], zero, zero, rtol, atol)
    if fb.any() or mb.any():
        R_tip, p_tip, alpha = _pass(ts, q[:n], q[n:], R_tip.T @ fb, R_tip.T @ mb, rtol, atol)
    return p_tip, R_tip, alpha


def loaded_equilibrium(tubes, q, force_base, moment_base=(0.0, 0.0, 0.0), rtol=1e-10, atol=1e-12, ramp=8):
    """The exact equilibrium under a base-frame tip wrench with the actuators held where the unloaded robot at
    q has them: scipy's ``root`` (MINPACK hybrd) on x = (ψ_L, f_t, τ_t) with α(x) = α₀ and R_tip(x)·(f_t, τ_t) =
    (f, τ), the load applied in ``ramp`` equal steps (the branch the robot follows as the load is hung on).
    RuntimeError if a step fails or a tip angle jumps by more than 0.5 rad.  Returns (tip position (3,) [m], tip rotation (3,3), ψ_L (N,) [rad], α (N,) [rad])."""
    from scipy.optimize import root

    ts = as_tube_set(tubes)
    n = ts.n
    q = np.asarray(q, float)
    r = q[n:]
    fb = np.asarray(force_base, float)
    mb = np.asarray(moment_base, float)
    zero = np.zeros(3)
    R0, _p0, alpha0 = _pass(ts, q[:n], r, zero, zero, rtol, atol)
    fs = max(np.linalg.norm(fb), 1e-3)
    ms = max(np.linalg.norm(mb), 1e-5)

    def residual(x, f, m):
        R, _p, al = _pass(ts, x[:n], r, x[n : n + 3], x[n + 3 :], rtol, atol)
        return np.r_[al - alpha0, (R @ x[n : n + 3] - f) / fs, (R @ x[n + 3 :] - m) / ms]

    x = np.r_[q[:n], R0.T @ fb, R0.T @ mb]
    for lam in np.linspace(0.0, 1.0, ramp + 1)[1:]:  # the load applied in equal steps, each from the last
        flam, mlam = lam * fb, lam * mb
        sol = root(lambda x: residual(x, flam, mlam), x, method="hybr", options={"xtol": 1e-13})
        if not sol.success:
            raise RuntimeError(f"reference equilibrium did not converge at {lam:.3f} of the load: {sol.message}")
        if np.abs(sol.x[:n] - x[:n]).max() > 0.5:
            raise RuntimeError(f"reference equilibrium jumped at {lam:.3f} of the load")
        x = sol.x
    R, p, al = _pass(ts, x[:n], r, x[n : n + 3], x[n + 3 :], rtol, atol)
    return p, R, x[:n], al
