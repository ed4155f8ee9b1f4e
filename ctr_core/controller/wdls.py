"""Eq 6 assembled in one place: the weighted damped least-squares (WDLS) resolved-rates step (paper §2.2).

    q̇ = (Σ_i H_i + W_J)⁻¹ Σ_i c_i      over the objectives of objectives.py, W_J of eqs 12–14 in the solve,

split as q̇ = q̇_r + q̇_s (+ q̇_c) (eq 23) by solving for the tracking, stability and compliance right-hand sides
separately, with φ_s of eq 24 for the rotational and translational joints.  A step is
:func:`evaluate_model` (the model's part: one J (+C) solve and, with the stability or compliance objective, the
12 perturbed solves for the gradients) followed by :func:`law` (the rest), so that an evaluation can be reused.

Units (docs/controller.md §1): SI — q in rad and m, ẋ in m/s, J in m/rad and m/m, σ_C in m/N, S raw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from numba.extending import register_jitable

from ..joints import JointLimits
from ..kinematics import DEFAULT_STEP, WANT_COMPLIANCE, WANT_JACOBIAN, WANT_STABILITY, kernel
from ..kinematics.linalg import solve_spd
from .gains import G_AJ, Gains
from .gradients import fd_gradients
from .objectives import (
    compliance,
    damping,
    joint_limit_gradient,
    stability,
    stability_weight,
    tracking,
    tracking_velocity,
)
from .priority import null_space_compliance

MODE_STABILITY = 1  # instability avoidance objective on (eqs 15–16)
MODE_COMPLIANCE = 2  # stiffness tuning objective on (eqs 19–20)
MODE_PAPER_LIMITS = 4  # eq 13 taken literally: the barrier weight acts whichever way a joint moves
MODE_PRIORITY = 8  # tracking first: the compliance objective in the tracking null space (priority.py), not eq 6's sum
LIMIT_EPS = 1e-9  # [m] an exposed length this close to a limit is at it
PRIORITIES = ("weighted", "tracking")  # how compliance meets tracking: eq 6's sum, or tracking first (MODE_PRIORITY)


class Evaluation(NamedTuple):
    """The model at joints q, all eq 6 needs that depends neither on the target nor on the gains."""

    code: int  # 0, or the joints.check_joints code of an invalid q
    tip: np.ndarray  # (3,) model tip [m]
    S: float
    min_det: float  # smallest det Ψ(s) (conjugate-point check)
    J: np.ndarray  # (6, 2N) hybrid Jacobian, base frame
    alpha: np.ndarray  # (N,) actuator angles [rad]: the command (§2.5)
    sigma_c: float  # [m/N]; NaN unless compliance mode
    grad_S: np.ndarray  # (2N,) ∇S (zeros unless stability mode)
    grad_sigma_c: np.ndarray  # (2N,) ∇σ_C [m/N per rad or m] (zeros unless compliance mode)
    steps: np.ndarray  # RK4 step counts of the nominal solve


class StepInfo(NamedTuple):
    """Diagnostics of one law evaluation (SI)."""

    tip: np.ndarray  # (3,) model tip [m]
    error: float  # ‖p_des − p_tip‖ [m]
    S: float
    sigma_c: float  # [m/N]; NaN unless compliance mode
    w_s: float  # W_S (eq 15)
    w_s_capped: bool
    phi_rotation: float  # φ_s of eq 24 over ψ_L
    phi_translation: float  # φ_s of eq 24 over r
    norm_qdot_r: float  # ‖q̇_r‖, the tracking part (eq 23)
    norm_qdot_s: float  # ‖q̇_s‖, the stability part
    norm_qdot_c: float  # ‖q̇_c‖, the compliance part
    min_det: float
    stable: bool  # S > 0 and no conjugate point
    limits_relaxed: int  # bit i: r_i's eq-13 barrier relaxed (the joint moves away from its limit)
    limits_locked: int  # bit i: r_i locked at its limit (an active constraint)
    alpha: np.ndarray  # (N,) actuator angles [rad]
    compliance_hold: int  # MODE_PRIORITY: priority.HOLD_* (what stops the tuning; 0 while it tunes or off)


@njit(cache=True)
def evaluate_model(P, q, g, mode, h_max, steps_in):
    """The model's part of a WDLS step at joints q (2N,) → :class:`Evaluation`.  Only g's finite-difference
    steps are used; ``mode`` is a bit set of MODE_*; ``steps_in`` RK4 step counts to reuse (or empty)."""
    n = P.shape[0]
    want_S = (mode & MODE_STABILITY) != 0
    want_C = (mode & MODE_COMPLIANCE) != 0
    sol = _solve_model(P, q, mode, h_max, steps_in)
    gS = np.zeros(2 * n)
    gC = np.zeros(2 * n)
    if sol.code == 0 and (want_S or want_C):
        gS, gC = fd_gradients(P, q, h_max, sol.steps, g, want_S, want_C, sol.S, sol.sigma_c)
    return _evaluation(sol, gS, gC)


@njit(cache=True)
def evaluate_model_with(P, q, mode, h_max, steps_in, grad_S, grad_sigma_c):
    """As :func:`evaluate_model`, one J (+C) solve at q (2N,), but with the gradients ∇S, ∇σ_C (2N,) given (those
    of a full evaluation made near q, at most ``simulate.GRADIENT_DT`` earlier) instead of the 12 perturbed solves:
    the multi-rate step of a loop faster than 200 Hz (ctr_core/simulate.py, docs/controller.md §5)."""
    return _evaluation(_solve_model(P, q, mode, h_max, steps_in), grad_S.copy(), grad_sigma_c.copy())


@register_jitable(cache=True)
def _solve_model(P, q, mode, h_max, steps_in):
    """The one solve of an evaluation: tip, S, J, and C in compliance mode."""
    what = WANT_JACOBIAN | WANT_STABILITY | (WANT_COMPLIANCE if (mode & MODE_COMPLIANCE) != 0 else 0)
    return kernel(P, q, h_max, 0.0, what, steps_in, 1e-6)


@register_jitable(cache=True)
def _evaluation(sol, grad_S, grad_sigma_c):
    return Evaluation(
        sol.code, sol.tip_position, sol.S, sol.min_det, sol.J, sol.alpha, sol.sigma_c, grad_S, grad_sigma_c,
        sol.steps,
    )  # fmt: skip


@register_jitable(cache=True)
def _phi(a, b, lo, hi):
    """φ_s of eq 24 over the joints lo..hi−1: ‖a‖ / (‖a‖ + ‖b‖)."""
    na = 0.0
    nb = 0.0
    for i in range(lo, hi):
        na += a[i] * a[i]
        nb += b[i] * b[i]
    na = math.sqrt(na)
    nb = math.sqrt(nb)
    return na / (na + nb) if na + nb > 0.0 else 0.0


@njit(cache=True)
def solve_with_limits(M0, dJ, q, limits, g, rhs_r, rhs_s, rhs_c, want_S, want_C, paper_limits):
    """Eq 6 for the three right-hand sides (tracking, stability, compliance) with the joint-limit term applied
    (eqs 12–14; docs/controller.md §3).

    Paper (``paper_limits``): W_J of eq 13 on every r joint, whichever way it moves.  Default, after Chan & Dubey
    (1995), whose rule eq 13 follows: the barrier part of W_J only weighs motion *toward* the nearer limit; a joint
    whose solved rate moves it away gets the plain α_J (otherwise a joint at its limit is frozen there by a
    weight of ~1e13).  Either way, a joint at a limit that the law pushes further into it is locked (its rate is
    0 and the others are solved without it: the limit is an active constraint).  ``dJ`` (N,) is
    :func:`joint_limit_gradient`; W_J = α_J (1 + |dJ|) as in :func:`joint_limit_weight`.  Returns
    (q̇_r, q̇_s, q̇_c, relaxed bits, locked bits)."""
    m = M0.shape[0]
    n = m // 2
    relax = np.zeros(n, dtype=np.bool_)
    lock = np.zeros(n, dtype=np.bool_)
    qr = np.zeros(m)
    qs = np.zeros(m)
    qc = np.zeros(m)
    for _ in range(2 * n + 1):
        M = M0.copy()
        br = rhs_r.copy()
        bs = rhs_s.copy()
        bc = rhs_c.copy()
        for a in range(m):
            barrier = a >= n and not relax[a - n]
            M[a, a] += g[G_AJ] * (1.0 + abs(dJ[a - n])) if barrier else g[G_AJ]
        for i in range(n):
            if lock[i]:
                a = n + i
                for b in range(m):
                    M[a, b] = 0.0
                    M[b, a] = 0.0
                M[a, a] = 1.0
                br[a] = 0.0
                bs[a] = 0.0
                bc[a] = 0.0
        qr = solve_spd(M, br)
        qs = solve_spd(M, bs) if want_S else np.zeros(m)
        qc = solve_spd(M, bc) if want_C else np.zeros(m)
        changed = False
        for i in range(n):
            if lock[i]:
                continue
            a = n + i
            v = qr[a] + qs[a] + qc[a]
            r = q[a]
            if (r <= limits[0, i] + LIMIT_EPS and v < 0.0) or (r >= limits[1, i] - LIMIT_EPS and v > 0.0):
                lock[i] = True
                changed = True
            elif not paper_limits and not relax[i] and v * dJ[i] < 0.0:
                relax[i] = True
                changed = True
        if not changed:
            break
    rb = 0
    lb = 0
    for i in range(n):
        if relax[i]:
            rb += 1 << i
        if lock[i]:
            lb += 1 << i
    return qr, qs, qc, rb, lb


@njit(cache=True)
def law(ev, q, p_des, g, limits, mode):
    """Eq 6 at joints q (2N,) towards the tip target p_des (3,) [m] from the model evaluation ``ev`` at q
    (:func:`evaluate_model`, which must be valid: code 0).  ``limits`` (2, N) [m].
    Returns (q̇ (2N,) [rad/s, m/s], :class:`StepInfo`)."""
    n = ev.alpha.shape[0]
    m = 2 * n
    want_S = (mode & MODE_STABILITY) != 0
    want_C = (mode & MODE_COMPLIANCE) != 0
    prio = want_C and (mode & MODE_PRIORITY) != 0
    xd, ne = tracking_velocity(ev.tip, p_des, g)
    track = tracking(ev.J, xd, g)
    M = track.H + damping(n, g).H
    rhs_s = np.zeros(m)
    rhs_c = np.zeros(m)
    ws = 0.0
    capped = False
    if want_S:
        ws, capped = stability_weight(ev.S, g)
        obj = stability(ws, ev.grad_S, g)
        M += obj.H
        rhs_s = obj.c
    if want_C and not prio:
        obj = compliance(ev.grad_sigma_c, g)
        M += obj.H
        rhs_c = obj.c
    dJ = joint_limit_gradient(q, limits)
    qr, qs, qc, relaxed, locked = solve_with_limits(
        M, dJ, q, limits, g, track.c, rhs_s, rhs_c, want_S, want_C and not prio, (mode & MODE_PAPER_LIMITS) != 0
    )
    hold = 0
    if prio:
        qc, hold = null_space_compliance(
            ev.J, ev.grad_sigma_c, ev.sigma_c, ev.grad_S, ev.S, ne, q, limits, dJ, qr + qs, g, want_S
        )
    qdot = qr + qs + qc
    info = StepInfo(
        ev.tip,
        ne,
        ev.S,
        ev.sigma_c if want_C else np.nan,
        ws,
        capped,
        _phi(qs, qr, 0, n),
        _phi(qs, qr, n, m),
        math.sqrt(np.sum(qr * qr)),
        math.sqrt(np.sum(qs * qs)),
        math.sqrt(np.sum(qc * qc)),
        ev.min_det,
        ev.min_det > 0.0 and ev.S > 0.0,
        relaxed,
        locked,
        ev.alpha,
        hold,
    )
    return qdot, info


@njit(cache=True)
def _invalid_info(n):
    return StepInfo(
        np.full(3, np.nan),
        np.nan,
        np.nan,
        np.nan,
        np.nan,
        False,
        np.nan,
        np.nan,
        np.nan,
        np.nan,
        np.nan,
        np.nan,
        False,
        0,
        0,
        np.full(n, np.nan),
        0,
    )


@njit(cache=True)
def wdls_step(P, q, p_des, g, limits, mode, h_max, steps_in):
    """One WDLS step at joints q (2N,) towards the tip target p_des (3,) [m]: :func:`evaluate_model` then
    :func:`law`.  Returns (code, q̇ (2N,), :class:`StepInfo`, RK4 steps); a nonzero ``code`` means q was invalid
    (joints.check_joints codes), and q̇ is then zero and the info NaN."""
    n = P.shape[0]
    ev = evaluate_model(P, q, g, mode, h_max, steps_in)
    if ev.code != 0:
        return ev.code, np.zeros(2 * n), _invalid_info(n), ev.steps
    qdot, info = law(ev, q, p_des, g, limits, mode)
    return ev.code, qdot, info, ev.steps


@dataclass
class StepResult:
    """One controller step, SI: qdot (2N,) [rad/s, m/s] and the diagnostics of :func:`wdls_step`."""

    qdot: np.ndarray
    info: StepInfo
    steps: np.ndarray

    def __getattr__(self, name: str):  # the diagnostics by name: result.error, result.phi_rotation, ...
        return getattr(self.__dict__["info"], name)


def step(
    tubes,
    q,
    target,
    *,
    gains: Gains | None = None,
    limits: JointLimits | None = None,
    stability_aware: bool = True,
    compliance: bool = False,
    priority: str = "weighted",
    max_step: float = DEFAULT_STEP,
    steps=None,
) -> StepResult:
    """Python entry to :func:`wdls_step` (validates its inputs; raises ValueError on bad ones).  ``priority``:
    "weighted" (eq 6, the paper) or "tracking" (compliance in the tracking null space, priority.py)."""
    if priority not in PRIORITIES:
        raise ValueError(f"priority must be one of {PRIORITIES}, got {priority!r}")
    from ..joints import BAD_SHAPE, check_joints, pose_error
    from ..tubes import LEN, as_tube_set

    ts = as_tube_set(tubes)
    gains = gains or Gains()
    limits = limits or JointLimits.uniform(ts.n, 1e-3, 40e-3)
    qa = np.array(q, dtype=np.float64)  # copies: a read-only or strided array is another signature to compile
    if qa.shape != (2 * ts.n,):
        raise ValueError(pose_error(BAD_SHAPE, -1, ts.n, qa))
    tg = np.array(target, dtype=np.float64)
    if tg.shape != (3,) or not np.all(np.isfinite(tg)):
        raise ValueError(f"target must be 3 finite numbers in metres, got {target!r}")
    mode = (
        (MODE_STABILITY if stability_aware else 0)
        | (MODE_COMPLIANCE if compliance else 0)
        | (MODE_PRIORITY if priority == "tracking" else 0)
    )
    st_in = np.empty(0, np.int64) if steps is None else np.asarray(steps, np.int64)
    code, qdot, info, st = wdls_step(ts.params, qa, tg, gains.to_array(), limits.to_array(), mode, max_step, st_in)
    if code != 0:
        code, bad = check_joints(ts.params[:, LEN].copy(), qa)
        raise ValueError(pose_error(code, bad, ts.n, qa))
    return StepResult(qdot, info, st)
