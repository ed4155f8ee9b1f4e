"""∇S and ∇σ_C over q by centred differences (paper §2.2.4; docs/model.md §5.4), compiled."""

from __future__ import annotations

import numpy as np
from numba import njit

from ..kinematics import batch_solve
from .gains import G_FDA, G_FDL


@njit(cache=True, inline="always")
def fd_gradients(P, q, h_max, steps, g, want_S, want_C, S0, sigma0):
    """Centred differences of S and σ_C over q (2N,): 0.05° for ψ_L, 0.01 mm for r (Gains.fd_angle, fd_length),
    reusing the nominal RK4 step counts ``steps`` so that each difference is of one smooth map.  The 4N perturbed
    robots are solved side by side (kinematics.batch_solve).  A perturbation the joints cannot take (r < 0, tube
    too short) falls back to a one-sided difference against the nominal values S0, sigma0 [m/N].
    Returns (∇S (2N,), ∇σ_C (2N,)); ∇S is zero unless ``want_S``, ∇σ_C unless ``want_C``."""
    m = q.shape[0]
    Q = np.empty((2 * m, m))
    for k in range(m):
        h = g[G_FDA] if k < m // 2 else g[G_FDL]
        for j in range(m):
            Q[2 * k, j] = q[j]
            Q[2 * k + 1, j] = q[j]
        Q[2 * k, k] += h
        Q[2 * k + 1, k] -= h
    ok, _, Sv, sig = batch_solve(P, Q, h_max, 0.0, steps, False, True, want_C, True)
    gS = np.zeros(m)
    gC = np.zeros(m)
    for k in range(m):
        h = g[G_FDA] if k < m // 2 else g[G_FDL]
        p, n = 2 * k, 2 * k + 1
        if ok[p] and ok[n]:
            gS[k] = (Sv[p] - Sv[n]) / (2 * h)
            gC[k] = (sig[p] - sig[n]) / (2 * h)
        elif ok[p] or ok[n]:
            sgn = 1.0 if ok[p] else -1.0
            j = p if ok[p] else n
            gS[k] = sgn * (Sv[j] - S0) / h
            gC[k] = sgn * (sig[j] - sigma0) / h
    for k in range(m):
        if not want_S:
            gS[k] = 0.0
        if not want_C:
            gC[k] = 0.0
    return gS, gC
