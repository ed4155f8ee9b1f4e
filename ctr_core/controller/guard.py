"""Per-period guarantees of the closed loop: what one explicit-Euler step of the WDLS law may do.

The law (eq 6) gives a joint rate q̇ at q; the loop moves to q + s q̇ with s = dt = 5 ms.  Taken literally that
step can jump across S = 0 (a snap in stability-aware mode), cross a joint limit, or overshoot the law's own rest
point and buzz between two configurations.  :func:`advance` chooses s ∈ [0, dt] instead:

1. **Rate limits.** q̇ is scaled down uniformly (its direction kept) until |ψ̇_i| ≤ ψ̇_max and |ṙ_i| ≤ ṙ_max
   (``Gains.psidot_max``, ``Gains.rdot_max``): actuators have a top speed, and no gain can command more.
2. **Stability guard** (stability-aware mode).  The step is taken only if the configuration it leads to, and the
   one halfway there, are stable — S > 0 and det Ψ(s) > 0 at every node (no conjugate point) — and, whenever the
   current S is above S*, above S* too (from an unstable model, left by unaware mode, a step must raise S).  Otherwise s is halved, up to ``HALVINGS`` times; if no step is safe, the
   robot holds (s = 0).  While the physical robot coincides with the model (always, unless it snapped while
   stability-unaware and was not re-synced) this means it never snaps.
3. **No overshoot.**  Along its own direction u the law's rate is φ(s) = ⟨u, q̇(q + s u)⟩ / ⟨u, u⟩ (the metric of
   the damping weights, eq 11).  If it has reversed at the candidate (φ(s) < −``PHI_TOL``·φ(0)), the step has
   passed the rest point of the law on that line; s is cut to the secant estimate of that rest point,
   s φ(0) / (φ(0) − φ(s)), but at least halved, and checked again (``OVERSHOOT_TRIES`` law evaluations; if the law
   still reverses, q is that rest point and the robot holds).  This removes the period-2 (and longer) motion that
   a stiff or switching law — a joint-limit barrier, W_S near S*, a Jacobian that turns within 0.1 mm out of
   reach — otherwise excites when the target is out of reach.
4. r stays within its limits (clamped; the law already locks a joint it pushes into a limit).

:func:`error_hessian` supports the saddle escape of :class:`ctr_core.controller.reach.Monitor`: at the symmetric home
pose, targets in its plane are a critical point of the tracking error where the law commands no rotation.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..kinematics import SKIP_TIP, WANT_STABILITY, kernel
from .gains import G_BR, G_BT, G_DT, G_PSIDOT, G_RDOT, G_THR
from .wdls import evaluate_model, evaluate_model_with, law

__all__ = [
    "advance",
    "error_hessian",
    "half_sq_error",
    "stability_at",
    "HALVINGS",
    "PHI_TOL",
    "RATE_LIMITED",
    "SHORTENED",
    "HELD",
    "OVERSHOOT",
    "NONFINITE_RATE",
    "CLAMPED",
    "WAY_OUT",
]

HALVINGS = 5  # the stability guard tries s = dt, dt/2, … dt/32, then holds
PHI_TOL = 0.25  # reversal of the law's rate (relative) that counts as an overshoot
OVERSHOOT_TRIES = 5  # law evaluations of the no-overshoot search per step
# bits of advance()'s flags
RATE_LIMITED, SHORTENED, HELD, OVERSHOOT, NONFINITE_RATE, CLAMPED = 1, 2, 4, 8, 16, 32
WAY_OUT = 64  # not advance()'s: the robot held for or followed a planned way out of a trap (controller/escape.py)


@njit(cache=True)
def _candidate(q, u, s, lim):
    n = q.shape[0] // 2
    qc = q + s * u
    for i in range(n):
        qc[n + i] = min(max(qc[n + i], lim[0, i]), lim[1, i])
    return qc


@njit(cache=True)
def _clamps(q, u, s, lim):
    n = q.shape[0] // 2
    for i in range(n):
        r = q[n + i] + s * u[n + i]
        if r < lim[0, i] or r > lim[1, i]:
            return True
    return False


@njit(cache=True, inline="always")
def _safe(P, q, h_max, S_now, thr):
    """Is q stable (S > 0, no conjugate point) and above S* if the present S is?  From an unstable model
    (S_now ≤ 0, possible after switching from unaware mode) a step is safe if it raises S.  Returns (ok, S)."""
    sol = kernel(P, q, h_max, 0.0, np.int64(WANT_STABILITY | SKIP_TIP), np.empty(0, np.int64), 1e-6)
    S = sol.S
    if sol.code != 0 or not np.isfinite(S):
        return False, S
    if not (S_now > 0.0):
        return S > S_now, S
    if not (S > 0.0) or not (sol.min_det > 0.0):
        return False, S
    if S_now > thr and not (S > thr):
        return False, S
    return True, S


@njit(cache=True)
def _metric(a, b, n, g):
    acc = 0.0
    for i in range(2 * n):
        acc += a[i] * b[i] * (g[G_BR] if i < n else g[G_BT])
    return acc


@njit(cache=True)
def advance(P, q, ev, qdot, target, g, lim, mode, h_max, aware, reuse):
    """The next joints from q (2N,), the model evaluation ``ev`` at q (wdls.evaluate_model) and the law's
    rate q̇ (2N,) there (module docstring, steps 1–4).  ``target`` (3,) [m] is the target the law was evaluated
    for, ``mode`` its mode.  ``reuse``: the candidates' evaluations take ev's ∇S and ∇σ_C instead of new ones
    (wdls.evaluate_model_with; the multi-rate step of a loop faster than 200 Hz, simulate.GRADIENT_DT).

    Returns (q_next (2N,), s/dt ∈ [0, 1], flags (bits RATE_LIMITED, SHORTENED, HELD, OVERSHOOT, NONFINITE_RATE,
    CLAMPED), the model evaluation at q_next if one was made there (else ``ev``), and whether it is at q_next) —
    the next period can then use it instead of solving the same model again.
    """
    n = q.shape[0] // 2
    flags = 0
    dt = g[G_DT]
    S_now = ev.S
    for a in range(2 * n):
        if not np.isfinite(qdot[a]):
            return q.copy(), 0.0, HELD | NONFINITE_RATE, ev, True
    scale = 1.0
    for i in range(n):
        if abs(qdot[i]) * scale > g[G_PSIDOT]:
            scale = g[G_PSIDOT] / abs(qdot[i])
        if abs(qdot[n + i]) * scale > g[G_RDOT]:
            scale = g[G_RDOT] / abs(qdot[n + i])
    if scale < 1.0:
        flags |= RATE_LIMITED
    u = qdot * scale
    if _metric(u, u, n, g) == 0.0:
        return q.copy(), 0.0, flags, ev, True
    s = dt
    thr = g[G_THR]
    if aware:
        ok = False
        for _ in range(HALVINGS + 1):
            ok_end, _S = _safe(P, _candidate(q, u, s, lim), h_max, S_now, thr)
            if ok_end:
                ok_mid, _S = _safe(P, _candidate(q, u, 0.5 * s, lim), h_max, S_now, thr)
                if ok_mid:
                    ok = True
                    break
            s *= 0.5
            flags |= SHORTENED
        if not ok:
            return q.copy(), 0.0, flags | HELD, ev, True
    uu = _metric(u, u, n, g)
    phi0 = _metric(u, qdot, n, g) / uu
    checked = s  # the step the stability guard accepted (its half was checked too)
    ev_next = ev
    ev_s = -1.0  # the step at which ev_next was evaluated
    for _ in range(OVERSHOOT_TRIES):
        qc = _candidate(q, u, s, lim)
        if reuse:
            ev_c = evaluate_model_with(P, qc, mode, h_max, np.empty(0, np.int64), ev.grad_S, ev.grad_sigma_c)
        else:
            ev_c = evaluate_model(P, qc, g, mode, h_max, np.empty(0, np.int64))
        if ev_c.code != 0:
            break
        ev_next = ev_c
        ev_s = s
        qd_c, _info = law(ev_c, qc, target, g, lim, mode)
        finite = True
        for a in range(2 * n):
            if not np.isfinite(qd_c[a]):
                finite = False
        if not finite:
            break
        phi = _metric(u, qd_c, n, g) / uu
        if phi >= -PHI_TOL * phi0:
            break
        flags |= OVERSHOOT
        s = min(s * phi0 / (phi0 - phi), 0.5 * s)  # the secant estimate of the rest point, at least a halving
    else:
        s = 0.0  # the law reverses however short the step: q is a rest point of the law on this line
        flags |= HELD
        ev_next = ev
        ev_s = 0.0
    if aware and 0.0 < s < checked and s != 0.5 * checked:
        ok, _S = _safe(P, _candidate(q, u, s, lim), h_max, S_now, thr)
        if not ok:
            s = 0.5 * checked
    qc = _candidate(q, u, s, lim) if s > 0.0 else q.copy()
    if _clamps(q, u, s, lim):
        flags |= CLAMPED
    return qc, s / dt, flags, ev_next, ev_s == s


@njit(cache=True)
def stability_at(P, q, h_max):
    """S at q (NaN for an invalid pose); a stability-only solve."""
    sol = kernel(P, q, h_max, 0.0, np.int64(WANT_STABILITY | SKIP_TIP), np.empty(0, np.int64), 1e-6)
    return sol.S if sol.code == 0 else np.nan


@njit(cache=True)
def half_sq_error(P, q, target, h_max):
    """½‖p_tip(q) − target‖² [m²] (NaN for an invalid pose); a tip-only solve."""
    sol = kernel(P, q, h_max, 0.0, np.int64(0), np.empty(0, np.int64), 1e-6)
    if sol.code != 0:
        return np.nan
    e = sol.tip_position - target
    return 0.5 * (e[0] * e[0] + e[1] * e[1] + e[2] * e[2])


@njit(cache=True)
def error_hessian(P, q, target, h, h_max):
    """f = ½‖p_tip(q) − p_des‖² [m²], its gradient (N,) and Hessian (N, N) over the tip angles ψ_L at fixed r, by
    central differences with step h [rad] (1 + 2N² tip solves).  Used to tell a saddle (a direction of negative
    curvature) from a minimum of the tracking error."""
    n = q.shape[0] // 2
    f0 = half_sq_error(P, q, target, h_max)
    grad = np.zeros(n)
    H = np.zeros((n, n))
    fp = np.zeros(n)
    fm = np.zeros(n)
    for i in range(n):
        qq = q.copy()
        qq[i] += h
        fp[i] = half_sq_error(P, qq, target, h_max)
        qq[i] -= 2 * h
        fm[i] = half_sq_error(P, qq, target, h_max)
        grad[i] = (fp[i] - fm[i]) / (2 * h)
        H[i, i] = (fp[i] - 2 * f0 + fm[i]) / (h * h)
    for i in range(n):
        for j in range(i + 1, n):
            acc = 0.0
            for si in (-1.0, 1.0):
                for sj in (-1.0, 1.0):
                    qq = q.copy()
                    qq[i] += si * h
                    qq[j] += sj * h
                    acc += si * sj * half_sq_error(P, qq, target, h_max)
            H[i, j] = acc / (4 * h * h)
            H[j, i] = H[i, j]
    return f0, grad, H
