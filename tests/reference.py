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


def _hat(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def loaded_tip(tubes, q, force_base=(0.0, 0.0, 0.0), moment_base=(0.0, 0.0, 0.0), rtol=1e-11, atol=1e-13):
    """Tip position (3,) [m] and rotation (3,3) in the base frame and actuator angles α (N,) [rad] of the robot at
    tip angles ψ_L = q[:N] and exposed lengths r = q[N:], under a tip wrench given in the base frame
    (force [N], moment about the tip [N·m]).

    The wrench is applied in the tip frame of the unloaded robot (equivalent to first order in the load)."""
    ts = as_tube_set(tubes)
    n = ts.n
    kb = np.array([t.bending_stiffness for t in ts])
    kt = np.array([t.torsional_stiffness for t in ts])
    kap = np.array([t.curvature for t in ts])
    Ls = np.array([t.straight_length for t in ts])
    L = np.array([t.length for t in ts])
    q = np.asarray(q, float)
    psiL = q[:n]
    beta = beta_from_r(L, q[n:].copy())
    d = beta + L
    sL = d.max()
    bps = sorted(set([b for b in np.r_[0.0, beta, beta + Ls, d] if beta.min() <= b <= sL]))
    fb = np.asarray(force_base, float)
    mb = np.asarray(moment_base, float)

    def run(f_tip, tau_tip):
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

            def rhs(s, y):
                psi = y[:n]
                R = y[2 * n : 2 * n + 9].reshape(3, 3)
                nv = y[2 * n + 12 : 2 * n + 15]
                mv = y[2 * n + 15 : 2 * n + 18]
                Fi = np.stack([np.cos(psi) * kloc, np.sin(psi) * kloc], axis=1)
                K = kb[present].sum()
                if above and K > 0:
                    u = ((kb[:, None] * Fi)[present].sum(axis=0) + (R.T @ mv)[:2]) / K
                else:
                    u = np.zeros(2)
                dy = np.zeros_like(y)
                dy[:n] = np.where(present, y[n : 2 * n] / kt, 0.0)
                dy[n : 2 * n] = np.where(present & above, kb * (Fi[:, 1] * u[0] - Fi[:, 0] * u[1]), 0.0)
                u3 = np.array([u[0], u[1], 0.0])
                dy[2 * n : 2 * n + 9] = (R @ _hat(u3)).ravel()
                dy[2 * n + 9 : 2 * n + 12] = R[:, 2]
                if above:
                    dy[2 * n + 15 : 2 * n + 18] = np.cross(nv, R[:, 2])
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

    R_tip, p_tip, alpha = run(np.zeros(3), np.zeros(3))
    if fb.any() or mb.any():
        R_tip, p_tip, alpha = run(R_tip.T @ fb, R_tip.T @ mb)
    return p_tip, R_tip, alpha
