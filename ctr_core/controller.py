"""Weighted damped least-squares (WDLS) resolved-rates controller (paper §2.2, eqs 3–20, 23–24).

Each objective of eq. 5 is one small compiled function giving its weight matrix W_i and preferred velocity v_i:

    tracking_velocity        eqs 7–9 (Table 2 profile) and W_0 = α_0 I (eq 10)
    damping_weight           eq 11
    joint_limit_weight       eqs 12–14
    stability_weight         eq 15 (W_S, capped; controller-notes.md)  with v_S = α_S ∇S (eq 16)
    compliance terms         eq 19 (W_C = k_C I) with v_C = α_C ∇σ_C (eq 20)

and :func:`wdls_step` assembles eq. 6, q̇ = (JᵀW_0J + W_D + W_J + W_S + W_C)⁻¹ (JᵀW_0ẋ_d + W_S v_S + W_C v_C),
and its split q̇ = q̇_r + q̇_s (eq 23) with φ_s (eq 24) for the rotational and translational joints.

Units (controller-notes.md): SI throughout — q in rad and m, ẋ_d in m/s, J in m/rad and m/m, σ_C in m/N, S raw.
The whole step, including the 12 perturbed solves for the centred-difference gradients (0.05°, 0.01 mm; paper
§2.2.4), runs compiled; the perturbed solves reuse the nominal solve's RK4 step counts.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np
from numba import njit

from .joints import JointLimits
from .kinematics import DEFAULT_STEP, WANT_COMPLIANCE, WANT_JACOBIAN, WANT_STABILITY, kernel

__all__ = ["Gains", "GAIN_RANGES", "JointLimits", "wdls_step", "evaluate_model", "law", "StepResult", "MODE_STABILITY", "MODE_COMPLIANCE",
           "MODE_PAPER_LIMITS"]

MODE_STABILITY = 1  # instability avoidance objective on (eqs 15–16)
MODE_COMPLIANCE = 2  # stiffness tuning objective on (eqs 19–20)
MODE_PAPER_LIMITS = 4  # eq 13 taken literally: the barrier weight acts whichever way a joint moves
LIMIT_EPS = 1e-9  # [m] an exposed length this close to a limit is at it


@dataclass(frozen=True)
class Gains:
    """Controller gains (paper Tables 1 and 2, in SI) and the stability threshold S*."""

    a0: float = 1.0e8  # tracking proportional gain α_0
    aD: float = 0.1  # general damping gain α_D
    bT: float = 5.0e8  # translational damping b_T
    bR: float = (180.0 / (2.0 * math.pi)) ** 2  # rotational damping b_R
    aJ: float = 20.0  # joint-limit gain α_J
    aS: float = 10.0  # stability gain α_S
    threshold: float = 0.0  # stability threshold S*
    aC: float = 300.0  # compliance gain α_C (> 0 maximise σ_C, < 0 minimise)
    kC: float = 1000.0  # compliance weight k_C
    v_max: float = 0.1  # [m/s]
    v_min: float = 0.013  # [m/s]
    e_max: float = 5e-3  # [m]
    e_min: float = 1e-3  # [m]
    rho: float = 1e-8  # converged radius [m]
    ws_cap: float = 1e12  # cap of W_S, used at and below S* (controller-notes.md)
    fd_angle: float = math.radians(0.05)  # centred-difference step for ψ_L [rad]
    fd_length: float = 1e-5  # centred-difference step for r [m]
    dt: float = 0.005  # control period [s]; the commanded speed never overshoots the target within one period
    psidot_max: float = 6.0 * math.pi  # actuator rate limit for ψ_L [rad/s] (1080°/s; q̇ is scaled down to it)
    rdot_max: float = 0.1  # actuator rate limit for r [m/s]

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"gain {f.name} must be a finite number, got {v!r}")
            object.__setattr__(self, f.name, float(v))
        for name in ("a0", "aD", "bT", "bR", "aJ", "aS", "kC", "v_max", "v_min", "e_max", "e_min", "rho",
                     "ws_cap", "fd_angle", "fd_length"):
            if getattr(self, name) < 0:
                raise ValueError(f"gain {name} must not be negative, got {getattr(self, name)!r}")
        if not self.e_max > self.e_min:
            raise ValueError(f"e_max ({self.e_max}) must exceed e_min ({self.e_min})")
        if self.fd_angle == 0 or self.fd_length == 0:
            raise ValueError("finite-difference steps must be positive")
        for name, (lo, hi) in GAIN_RANGES.items():
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise ValueError(f"gain {name} = {v:g} is outside its valid range [{lo:g}, {hi:g}]")
        if not (0.0 < self.psidot_max <= 100.0 and 0.0 < self.rdot_max <= 1.0 and 0.0 < self.dt <= 0.1):
            raise ValueError("rate limits and dt must be positive (psidot_max <= 100 rad/s, rdot_max <= 1 m/s, "
                             "dt <= 0.1 s)")

    def to_array(self) -> np.ndarray:
        return np.array([getattr(self, f.name) for f in fields(self)], dtype=np.float64)

    def replace(self, **changes) -> "Gains":
        return Gains(**{**asdict(self), **changes})


# Valid ranges of the operator-facing gains (SI).  Within them the live loop keeps stepping for any value and any
# change (the step guard and the rate limits bound what a step can do); outside them a value is refused.  The
# positive floors keep eq 6's matrix positive definite without the tracking term.
GAIN_RANGES = {
    "a0": (0.0, 1e12), "aD": (1e-4, 1e3), "bT": (1e2, 1e12), "bR": (1e-2, 1e7), "aJ": (0.0, 1e5),
    "aS": (0.0, 1e6), "threshold": (-1.0, 10.0), "aC": (-1e8, 1e8), "kC": (0.0, 1e7),
}

# indices into Gains.to_array()
(G_A0, G_AD, G_BT, G_BR, G_AJ, G_AS, G_THR, G_AC, G_KC, G_VMAX, G_VMIN, G_EMAX, G_EMIN, G_RHO, G_CAP, G_FDA,
 G_FDL, G_DT, G_PSIDOT, G_RDOT) = range(20)


# --------------------------------------------------------------------------------------------- the objectives
@njit(cache=True)
def tracking_velocity(p_tip, p_des, g):
    """ẋ_des (3,) [m/s] from eqs 7–9 with the converged radius ρ; also returns ‖e‖ [m].

    Eqs 7–9 are continuous-time: at v_min = 13 mm/s a 5 ms step would carry the tip 65 µm past a held target and
    make it chatter around it, so in discrete time the speed is also capped at ‖e‖/dt (dt = 0 turns that off)."""
    e = p_des - p_tip
    ne = math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2)
    xd = np.zeros(3)
    if ne < g[G_RHO]:
        return xd, ne
    if ne <= g[G_EMIN]:
        v = g[G_VMIN]
    elif ne >= g[G_EMAX]:
        v = g[G_VMAX]
    else:
        v = (g[G_VMAX] - g[G_VMIN]) / (g[G_EMAX] - g[G_EMIN]) * (ne - g[G_EMIN]) + g[G_VMIN]
    if g[G_DT] > 0.0:
        v = min(v, ne / g[G_DT])
    for i in range(3):
        xd[i] = v * e[i] / ne
    return xd, ne


@njit(cache=True)
def damping_weight(n, g):
    """W_D (2N,) diagonal, eq 11: α_D b_R for ψ_L, α_D b_T for r."""
    w = np.empty(2 * n)
    for i in range(n):
        w[i] = g[G_AD] * g[G_BR]
        w[n + i] = g[G_AD] * g[G_BT]
    return w


@njit(cache=True)
def joint_limit_gradient(q, limits):
    """∂J/∂r_i (N,) of the joint-limit penalty J(r) = Σ ¼ (r_max−r_min)² / ((r_max−r)(r−r_min)) (eq 12) [1/m].

    Eq 12 is infinite at a limit; it is evaluated 1e-6 of the range inside (r is clamped to its limits)."""
    n = limits.shape[1]
    dJ = np.empty(n)
    for i in range(n):
        lo, hi, r = limits[0, i], limits[1, i], q[n + i]
        inset = 1e-6 * (hi - lo)
        a = max(hi - r, inset)
        b = max(r - lo, inset)
        dJ[i] = 0.25 * (hi - lo) ** 2 * (b - a) / (a * a * b * b)  # ∂/∂r of ¼Δ²/(ab)
    return dJ


@njit(cache=True)
def joint_limit_weight(q, limits, g):
    """W_J(q) (2N,) diagonal, eqs 12–14: α_J (1 + |∂J/∂r|) for r, α_J for ψ_L (no rotational limits)."""
    n = limits.shape[1]
    w = np.full(2 * n, g[G_AJ])
    dJ = joint_limit_gradient(q, limits)
    for i in range(n):
        w[n + i] = g[G_AJ] * (1.0 + abs(dJ[i]))
    return w


@njit(cache=True)
def stability_weight(S, g):
    """Scalar of W_S = (exp(1/(S − S*)) − 1) I, eq 15, capped at ws_cap (and equal to the cap for S ≤ S*).
    Returns (weight, capped)."""
    d = S - g[G_THR]
    cap = g[G_CAP]
    if not d > 0.0:
        return cap, True
    x = 1.0 / d
    if x > math.log(cap + 1.0):
        return cap, True
    return math.expm1(x), False


# ------------------------------------------------------------------------------------------- gradients by FD
@njit(cache=True)
def fd_gradients(P, q, h_max, steps, g, want_S, want_C, S0, sigma0):
    """Centred differences of S and σ_C over q (paper §2.2.4): 0.05° for ψ_L, 0.01 mm for r, reusing the nominal
    RK4 step counts.  A perturbation the joints cannot take (r < 0, tube too short) falls back to a one-sided
    difference against the nominal values S0, sigma0."""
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
            out = kernel(P, qq, h_max, 0.0, what, steps, 1e-6)
            if out[0] == 0:
                ok[side] = True
                vals[side, 0] = out[6]
                vals[side, 1] = out[13]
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


# -------------------------------------------------------------------------------------------------- the law
@njit(cache=True)
def _solve_sym(M, b):
    """x = M⁻¹ b for a small symmetric positive definite M (Cholesky)."""
    n = M.shape[0]
    Lc = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            acc = M[i, j]
            for k in range(j):
                acc -= Lc[i, k] * Lc[j, k]
            if i == j:
                Lc[i, i] = math.sqrt(acc) if acc > 0.0 else 1e-300
            else:
                Lc[i, j] = acc / Lc[j, j]
    z = np.empty(n)
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc -= Lc[i, k] * z[k]
        z[i] = acc / Lc[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        acc = z[i]
        for k in range(i + 1, n):
            acc -= Lc[k, i] * x[k]
        x[i] = acc / Lc[i, i]
    return x


@njit(cache=True)
def _phi(a, b, lo, hi):
    na = 0.0
    nb = 0.0
    for i in range(lo, hi):
        na += a[i] * a[i]
        nb += b[i] * b[i]
    na = math.sqrt(na)
    nb = math.sqrt(nb)
    return na / (na + nb) if na + nb > 0.0 else 0.0


@njit(cache=True)
def _solve_law(M0, dJ, q, limits, g, rhs_r, rhs_s, rhs_c, want_S, want_C, paper_limits):
    """Eq 6 for the three right-hand sides (tracking, stability, compliance) with the joint-limit term applied.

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
        qr = _solve_sym(M, br)
        qs = _solve_sym(M, bs) if want_S else np.zeros(m)
        qc = _solve_sym(M, bc) if want_C else np.zeros(m)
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
def evaluate_model(P, q, g, mode, h_max, steps_in):
    """The model's part of a WDLS step at joints q (2N,): everything eq 6 needs that does not depend on the target
    or on the gains (one J (+C) solve and, for the stability / compliance objectives, the 12 perturbed solves).

    Returns ``ev`` = (code, p_tip (3,) [m], S, min det Ψ, J (6, 2N) hybrid base frame, α (N,) [rad], σ_C [m/N]
    (NaN unless compliance mode), ∇S (2N,), ∇σ_C (2N,), RK4 step counts).  Only g's finite-difference steps are
    used.  ``code`` ≠ 0 means q was invalid (joints.check_joints codes).
    """
    n = P.shape[0]
    want_S = (mode & MODE_STABILITY) != 0
    want_C = (mode & MODE_COMPLIANCE) != 0
    what = WANT_JACOBIAN | WANT_STABILITY | (WANT_COMPLIANCE if want_C else 0)
    out = kernel(P, q, h_max, 0.0, what, steps_in, 1e-6)
    gS = np.zeros(2 * n)
    gC = np.zeros(2 * n)
    if out[0] == 0 and (want_S or want_C):
        gS, gC = fd_gradients(P, q, h_max, out[17], g, want_S, want_C, out[6], out[13])
    return out[0], out[2], out[6], out[7], out[10], out[4], out[13], gS, gC, out[17]


@njit(cache=True)
def law(ev, q, p_des, g, limits, mode):
    """Eq 6 at joints q (2N,) towards the tip target p_des (3,) [m] from the model evaluation ``ev`` at q
    (:func:`evaluate_model`, which must be valid: code 0).  Returns (q̇ (2N,), info (16 + N,)) as wdls_step."""
    code, p_tip, S, min_det, J, alpha, sigma_c, gS, gC, steps = ev
    n = alpha.shape[0]
    want_S = (mode & MODE_STABILITY) != 0
    want_C = (mode & MODE_COMPLIANCE) != 0
    info = np.full(16 + n, np.nan)
    qdot = np.zeros(2 * n)
    xd, ne = tracking_velocity(p_tip, p_des, g)
    m = 2 * n
    M = np.zeros((m, m))
    rhs_r = np.zeros(m)
    for a in range(m):  # JᵀW_0J and JᵀW_0ẋ_d with the 3×2N position block (W_0 = α_0 I, eq 10)
        for b in range(m):
            acc = 0.0
            for k in range(3):
                acc += J[k, a] * J[k, b]
            M[a, b] = g[G_A0] * acc
        acc = 0.0
        for k in range(3):
            acc += J[k, a] * xd[k]
        rhs_r[a] = g[G_A0] * acc
    wD = damping_weight(n, g)
    dJ = joint_limit_gradient(q, limits)
    for a in range(m):
        M[a, a] += wD[a]
    rhs_s = np.zeros(m)
    rhs_c = np.zeros(m)
    ws = 0.0
    capped = False
    if want_S:
        ws, capped = stability_weight(S, g)
        for a in range(m):
            M[a, a] += ws
            rhs_s[a] = ws * g[G_AS] * gS[a]  # W_S v_S, v_S = α_S ∇S (eq 16)
    if want_C:
        for a in range(m):
            M[a, a] += g[G_KC]
            rhs_c[a] = g[G_KC] * g[G_AC] * gC[a]  # W_C v_C, v_C = α_C ∇σ_C (eqs 19–20)
    qr, qs, qc, relaxed, locked = _solve_law(M, dJ, q, limits, g, rhs_r, rhs_s, rhs_c, want_S, want_C,
                                             (mode & MODE_PAPER_LIMITS) != 0)
    for a in range(m):
        qdot[a] = qr[a] + qs[a] + qc[a]
    info[0:3] = p_tip
    info[3] = ne
    info[4] = S
    info[5] = sigma_c if want_C else np.nan
    info[6] = ws
    info[7] = 1.0 if capped else 0.0
    info[8] = _phi(qs, qr, 0, n)
    info[9] = _phi(qs, qr, n, m)
    info[10] = math.sqrt(np.sum(qr * qr))
    info[11] = math.sqrt(np.sum(qs * qs))
    info[12] = math.sqrt(np.sum(qc * qc))
    info[13] = min_det
    info[14] = 1.0 if (min_det > 0.0 and S > 0.0) else 0.0
    info[15] = relaxed + (locked << n)  # bit i: r_i's eq-13 barrier relaxed (moving away); bit N+i: r_i locked
    info[16:16 + n] = alpha
    return qdot, info


@njit(cache=True)
def wdls_step(P, q, p_des, g, limits, mode, h_max, steps_in):
    """One WDLS step at joints q (2N,) towards the tip target p_des (3,) [m] (eq 6): :func:`evaluate_model`
    then :func:`law`.

    Returns (code, qdot (2N,), info (16 + N,), steps) where info holds
        [0:3] model tip [m], [3] ‖e‖ [m], [4] S, [5] σ_C [m/N] (nan unless compliance mode), [6] W_S, [7] W_S capped,
        [8] φ_s rotation, [9] φ_s translation (eq 24), [10] ‖q̇_r‖, [11] ‖q̇_s‖, [12] ‖q̇_c‖ (compliance part),
        [13] min det Ψ, [14] stable flag, [15] joint-limit bits (see _solve_law),
        [16:16+N] actuator angles α [rad] (the command, §2.5).
    ``code`` ≠ 0 means q was invalid (joints.check_joints codes).
    """
    n = P.shape[0]
    ev = evaluate_model(P, q, g, mode, h_max, steps_in)
    if ev[0] != 0:
        return ev[0], np.zeros(2 * n), np.full(16 + n, np.nan), ev[9]
    qdot, info = law(ev, q, p_des, g, limits, mode)
    return ev[0], qdot, info, ev[9]


@dataclass
class StepResult:
    """One controller step, SI: qdot (2N,) [rad/s, m/s] and the diagnostics of :func:`wdls_step`."""

    qdot: np.ndarray
    norm_qdot_r: float
    norm_qdot_s: float
    tip: np.ndarray
    error: float
    stability: float
    sigma_c: float
    w_s: float
    w_s_capped: bool
    phi_rotation: float
    phi_translation: float
    steps: np.ndarray


def step(tubes, q, target, *, gains: Gains | None = None, limits: JointLimits | None = None,
         stability_aware: bool = True, compliance: bool = False, max_step: float = DEFAULT_STEP,
         steps=None) -> StepResult:
    """Python entry to :func:`wdls_step` (validates its inputs; raises ValueError on bad ones)."""
    from .joints import BAD_SHAPE, check_joints, pose_error
    from .tubes import LEN, as_tube_set

    ts = as_tube_set(tubes)
    gains = gains or Gains()
    limits = limits or JointLimits.uniform(ts.n, 1e-3, 40e-3)
    qa = np.asarray(q, dtype=np.float64)
    if qa.shape != (2 * ts.n,):
        raise ValueError(pose_error(BAD_SHAPE, -1, ts.n, qa))
    tg = np.asarray(target, dtype=np.float64)
    if tg.shape != (3,) or not np.all(np.isfinite(tg)):
        raise ValueError(f"target must be 3 finite numbers in metres, got {target!r}")
    mode = (MODE_STABILITY if stability_aware else 0) | (MODE_COMPLIANCE if compliance else 0)
    st_in = np.empty(0, np.int64) if steps is None else np.asarray(steps, np.int64)
    code, qdot, info, st = wdls_step(ts.params, qa, tg, gains.to_array(), limits.to_array(), mode, max_step, st_in)
    if code != 0:
        code, bad = check_joints(ts.params[:, LEN].copy(), qa)
        raise ValueError(pose_error(code, bad, ts.n, qa))
    return StepResult(qdot, float(info[10]), float(info[11]), info[0:3].copy(), float(info[3]), float(info[4]), float(info[5]), float(info[6]),
                      bool(info[7]), float(info[8]), float(info[9]), st)
