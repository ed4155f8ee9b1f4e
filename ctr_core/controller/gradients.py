"""∇S and ∇σ_C over q by centred differences (paper §2.2.4; docs/model.md §5.4), compiled."""

from __future__ import annotations

import numpy as np
from numba import njit

from ..kinematics import WANT_COMPLIANCE, WANT_STABILITY, kernel
from .gains import G_FDA, G_FDL


@njit(cache=True)
def fd_gradients(P, q, h_max, steps, g, want_S, want_C, S0, sigma0):
    """Centred differences of S and σ_C over q (2N,): 0.05° for ψ_L, 0.01 mm for r (Gains.fd_angle, fd_length),
    reusing the nominal RK4 step counts ``steps`` so that each difference is of one smooth map.  A perturbation
    the joints cannot take (r < 0, tube too short) falls back to a one-sided difference against the nominal
    values S0, sigma0 [m/N].  Returns (∇S (2N,), ∇σ_C (2N,)); ∇S is zero unless ``want_S``."""
    n = P.shape[0]
    gS = np.zeros(2 * n)
    gC = np.zeros(2 * n)
    what = WANT_STABILITY | (WANT_COMPLIANCE if want_C else 0)
    for k in range(2 * n):
        h = g[G_FDA] if k < n else g[G_FDL]
        vals = np.zeros((2, 2))
        ok = np.zeros(2, dtype=np.bool_)
        for side in range(2):
            qq = q.copy()
            qq[k] += h if side == 0 else -h
            sol = kernel(P, qq, h_max, 0.0, what, steps, 1e-6)
            if sol.code == 0:
                ok[side] = True
                vals[side, 0] = sol.S
                vals[side, 1] = sol.sigma_c
        if ok[0] and ok[1]:
            gS[k] = (vals[0, 0] - vals[1, 0]) / (2 * h)
            gC[k] = (vals[0, 1] - vals[1, 1]) / (2 * h)
        elif ok[0] or ok[1]:
            sgn = 1.0 if ok[0] else -1.0
            j = 0 if ok[0] else 1
            gS[k] = sgn * (vals[j, 0] - S0) / h
            gC[k] = sgn * (vals[j, 1] - sigma0) / h
    if not want_S:
        gS[:] = 0.0
    return gS, gC
