"""Closed-loop simulation: WDLS controller (on the model) → actuators → physical robot (plant), at dt = 5 ms.

Per step k at time t_k = k·dt:
  1. the controller solves the model at q_k (tip, S, α_k = the actuator command, J, gradients) and gives q̇_k;
  2. the plant moves to (α_k, β(r_k)) and may snap (plant.py);
  3. q_{k+1} = q_k + s q̇_k (explicit Euler) with s ≤ dt chosen by the step guard (controller/guard.py: rate limits, no
     step into instability in aware mode, no overshoot), r within the joint limits; the reach monitor (controller/reach.py)
     judges whether the target can be reached and escapes the symmetric saddle at home.
Row k of the log describes the robot at t_k.  The robot starts at home (ψ_L = 0, r = 20 mm) unless told.

Summary errors: the run begins with an approach from home to the path; ``approach_time_s`` is the first time the
model tip is within 2 mm of the target, and the mean/max errors are taken from then on (the final errors are at
the last step).  σ_C is logged on every row (computed after the run where the controller did not need it).
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
from numba import njit

from . import logschema
from .controller.gains import G_AC, G_DT, G_FDA, G_FDL, G_THR, Gains
from .controller.guard import CLAMPED, HELD, OVERSHOOT, RATE_LIMITED, SHORTENED, WAY_OUT, advance
from .controller.reach import Monitor
from .controller.wdls import (
    MODE_COMPLIANCE,
    MODE_PAPER_LIMITS,
    MODE_PRIORITY,
    MODE_STABILITY,
    PRIORITIES,
    evaluate_model,
    law,
)
from .joints import JointLimits, beta_from_r, check_joints, pose_error
from .kinematics import DEFAULT_STEP, WANT_COMPLIANCE, kernel
from .plant import LAND_BUDGET, LANDING_RULE, Plant
from .tubes import LEN, as_tube_set

__all__ = [
    "simulate",
    "control_period",
    "GRADIENT_DT",
    "ModelCache",
    "gradient_periods",
    "StepFailed",
    "SimResult",
    "home",
    "COMPLIANCE_MODES",
    "LOG_COLUMNS",
    "reach_limit",
]

COMPLIANCE_MODES = {"off": 0.0, "max": 1.0, "min": -1.0}


HOME_R = 0.02  # m


def home(n: int = 3, limits=None) -> np.ndarray:
    """The home pose (2N,): ψ_L = 0 and r = 20 mm for every tube, or the nearest r within ``limits``
    (a JointLimits) for a robot whose range leaves 20 mm out."""
    r = np.full(n, HOME_R)
    if limits is not None:
        r = np.clip(r, limits.r_min, limits.r_max)
    return np.r_[np.zeros(n), r]


def LOG_COLUMNS(n: int) -> list[tuple[str, int]]:
    """(key, width) of the numeric log arrays, in order (ctr_core/logschema.py; the text column is left out)."""
    return [(c.key, c.size(n)) for c in logschema.COLUMNS if not c.text]


class StepFailed(RuntimeError):
    """The controller could not make a step (invalid joints or a non-finite q̇)."""


GRADIENT_DT = 0.005  # [s] ∇S and ∇σ_C are solved at least this often (every period at 200 Hz; see ModelCache)


def gradient_periods(dt: float) -> int:
    """How many periods of dt [s] one full evaluation's gradients serve (1 at dt ≥ GRADIENT_DT)."""
    return max(1, round(GRADIENT_DT / dt))


class ModelCache:
    """The model evaluated (controller.wdls.evaluate_model) at the joints the last period arrived at: the step guard
    evaluates it there to check the step, so the next period need not solve the same model again.  It is used
    only for the very same joints, tube set, objectives and finite-difference steps; results are identical.

    Multi-rate above 200 Hz: ``age`` counts the periods since the evaluation's ∇S and ∇σ_C (the 12 perturbed
    solves of eqs 16 and 20) were solved.  While it is below :func:`gradient_periods` the guard's candidates keep
    them (wdls.evaluate_model_with: the tip, J, S, σ_C and the stability checks are still solved every period),
    so at dt = 1 ms the gradients are as old as at 200 Hz, never older than GRADIENT_DT.  At 200 Hz every
    evaluation is a full one, as before."""

    def __init__(self) -> None:
        self._P = None  # held, not an id(): a freed tube set's id can be reused by a new one
        self._key = None
        self._ev = None
        self._age = 0
        self._hold = None

    @staticmethod
    def _make_key(q, mode, g, max_step):
        return q.tobytes(), int(mode), float(g[G_FDA]), float(g[G_FDL]), float(max_step)

    def get(self, P, q, mode, g, max_step):
        """The evaluation at q, or None."""
        if P is self._P and self._key == self._make_key(q, mode, g, max_step):
            return self._ev
        return None

    @property
    def age(self) -> int:
        """Periods since the held evaluation's gradients were solved (0: they are its own)."""
        return self._age

    def put(self, P, q, mode, g, max_step, ev, age: int = 0, hold=None, flags: int = 0) -> None:
        """Keep ``ev``, the evaluation at q (None: forget it), its gradients ``age`` periods old, and ``hold``, the
        inputs of a period that held with it (q_next = q), with that period's guard ``flags`` (None: it did not)."""
        if ev is None:
            self._P, self._key, self._ev, self._age, self._hold = None, None, None, 0, None
        else:
            self._P, self._key, self._ev, self._age = P, self._make_key(q, mode, g, max_step), ev, int(age)
            self._hold = None if hold is None else (self._hold_bytes(hold), int(flags))

    def arrive(self, P, q, qn, mode, g, max_step, ev, age: int, reuse: bool, hold, flags: int) -> None:
        """After a period from q to qn: keep ``ev``, the guard's evaluation at qn (q's own if the robot held; None:
        none is at qn), made from an evaluation whose gradients were ``age`` periods old, keeping them if
        ``reuse``; ``hold``: the period's inputs (None: not to be remembered), kept if it held, with its flags."""
        moved = not np.array_equal(qn, q)
        if ev is not None and not reuse and not moved and gradient_periods(float(g[G_DT])) > 1:
            ev = None  # held with q's own evaluation: above 200 Hz its gradients are due
        self.put(P, qn, mode, g, max_step, ev, age + 1 if reuse else 0, None if moved else hold, flags)

    # A period that held (q_next = q, its evaluation unchanged) from the given inputs of the step: the next period
    # from the same inputs (a robot held at the stability barrier: the same q, target, gains and mode) holds again,
    # with the same flags, so its no-overshoot search (five model evaluations, 1.5 ms in compliance mode) is not
    # repeated.  ``key`` = (q, target, g, lim, mode, max_step, aware, fine sub-steps, reuse of the gradients),
    # compared by value.
    @staticmethod
    def _hold_bytes(key):
        q, target, g, lim, *rest = key
        return q.tobytes(), target.tobytes(), g.tobytes(), lim.tobytes(), *rest

    def held(self, P, key) -> int | None:
        """The flags of the hold that ``key`` led to last period, or None."""
        if P is self._P and self._hold is not None and self._hold[0] == self._hold_bytes(key):
            return self._hold[1]
        return None


def control_period(
    P,
    plant: Plant,
    q,
    target,
    g,
    lim,
    stability_aware: bool,
    sign: float,
    a_c: float,
    t: float,
    max_step: float,
    monitor: Monitor | None = None,
    resync: bool = False,
    cache: ModelCache | None = None,
    paper_limits: bool = False,
    priority: bool = False,
):
    """One closed-loop period at time t [s] (the steps in the module docstring); the one loop body of
    :func:`simulate` and of the app's real-time Session.

    P: the tube set's kernel parameters; q (2N,) the model joints; target (3,) [m]; g (20,) Gains.to_array(), whose
    α_C is set here to sign·a_c (sign +1 maximise, −1 minimise, 0 compliance off); lim (2, N) exposed-length limits.
    The step from q is chosen by :func:`ctr_core.controller.guard.advance` (rate limits, stability guard in aware
    mode, no overshoot); ``monitor`` (:class:`ctr_core.controller.reach.Monitor`) adds the saddle escape and judges reach;
    ``resync`` makes the model take the physical robot's state once a snap has landed (tip sensing); ``cache``
    carries the guard's model evaluation at q_next over to the next period; ``paper_limits`` uses eq 13's
    joint-limit weight literally instead of only toward a limit (controller.wdls.solve_with_limits); ``priority``
    tunes σ_C in the tracking null space instead of eq 6's weighted sum (controller/priority.py).
    Returns (q_next (2N,), the law's StepInfo at q, the plant's SnapEvent or None, guard flags).  Raises StepFailed if q is invalid, leaving q as it was.
    """
    n = P.shape[0]
    mode = (
        (MODE_STABILITY if stability_aware else 0)
        | (MODE_COMPLIANCE if sign != 0.0 else 0)
        | (MODE_PAPER_LIMITS if paper_limits else 0)
        | (MODE_PRIORITY if priority and sign != 0.0 else 0)
    )
    g[G_AC] = sign * a_c
    ev = cache.get(P, q, mode, g, max_step) if cache is not None else None
    age = cache.age if ev is not None else 0
    if ev is None:
        ev = evaluate_model(P, q, g, mode, max_step, _NO_STEPS)
    if ev.code != 0:
        raise StepFailed(f"control step failed at t = {t:.3f} s: {pose_error(ev.code, -1, n, q)}")
    qdot, info = law(ev, q, target, g, lim, mode)
    snap = plant.update(t, q, info.alpha, info.S, info.tip)
    q_out = kick = None
    if monitor is not None:
        q_out = monitor.way_out_step(P, q, g, lim, max_step, stability_aware, HOME_R)
        kick = monitor.escape(P, q, target, float(info.error), max_step, stability_aware) if q_out is None else None
        if kick is not None:
            qdot = qdot + kick / g[G_DT]
    fine = monitor.fine if monitor is not None else 1
    # above 200 Hz the candidates keep ev's gradients while they are younger than GRADIENT_DT (ModelCache)
    reuse = cache is not None and fine == 1 and age + 1 < gradient_periods(float(g[G_DT]))
    hold_key = (
        None if cache is None or kick is not None else (q, target, g, lim, mode, max_step, stability_aware, fine, reuse)
    )
    held = cache.held(P, hold_key) if hold_key is not None else None
    if q_out is not None:  # following a way out of a trap (controller/escape.py): its path, not the law's step
        qn, flags, ev_next, at_next = q_out, WAY_OUT, ev, False
    elif held is not None:  # the same inputs as a period that held: the same hold (advance is a pure function)
        qn, flags, ev_next, at_next = q.copy(), held, ev, True
    elif fine > 1:  # a held robot's law integrated finer (controller/reach.py)
        qn, flags, ev_next, at_next = _fine_steps(P, q, ev, qdot, target, g, lim, mode, max_step, stability_aware, fine)
    else:
        qn, _fraction, flags, ev_next, at_next = advance(
            P, q, ev, qdot, target, g, lim, mode, max_step, stability_aware, reuse
        )
    if resync and snap is not None and not plant.snapping:
        qn = plant.resync()  # the model takes the measured configuration; the actuators do not move
        at_next = False
    if cache is not None:
        hold = hold_key if q_out is None else None
        cache.arrive(P, q, qn, mode, g, max_step, ev_next if at_next else None, age, reuse, hold, flags)
    if monitor is not None:
        monitor.observe(q, qn, target, float(info.error))
        monitor.explain(info, float(g[G_THR]), stability_aware)
    return qn, info, snap, flags


def _fine_steps(P, q, ev, qdot, target, g, lim, mode, max_step, aware, k):
    """One period as k guarded Euler steps of dt/k, the law re-evaluated at each (the first from q's ``ev`` and
    ``qdot``).  Returns (q_next, the steps' flags or-ed, the evaluation at q_next if made, whether it is there).

    A sub-step after the first that holds (s = 0: q and its evaluation unchanged) ends the period: every later
    sub-step would start from the same q, evaluation and law and repeat it exactly (advance is a pure function),
    and a robot held at the stability barrier paid for those repeats, each with its whole no-overshoot search
    (0.65 ms in compliance mode; 3.4 ms a period at 5 ms, Table 3 held below S*).  The first sub-step is not
    such a repeat: its rate is the law's at the full dt (the tracking cap is e/dt)."""
    gf = g.copy()
    gf[G_DT] = g[G_DT] / k
    flags = 0
    ev_next, at_next = ev, True
    for j in range(k):
        if j > 0:
            ev = ev_next if at_next else evaluate_model(P, q, gf, mode, max_step, _NO_STEPS)
            if ev.code != 0:
                break
            qdot, _info = law(ev, q, target, gf, lim, mode)
        q, fraction, f, ev_next, at_next = advance(P, q, ev, qdot, target, gf, lim, mode, max_step, aware, False)
        flags |= f
        if j > 0 and fraction == 0.0 and at_next:
            break
    return q, flags, ev_next, at_next


def reach_limit(limits: JointLimits) -> float:
    """Σ r_max [m]: no tip is farther from the base than the longest backbone."""
    return float(np.sum(limits.r_max))


_NO_STEPS = np.empty(0, np.int64)


@dataclass
class SimResult:
    """A closed-loop run: ``log`` maps each LOG_COLUMNS key to an array (steps, width) or (steps,), SI units;
    ``snaps`` the plant's SnapEvents; ``summary`` the headline numbers (mm, mm/N, s)."""

    log: dict
    snaps: list
    summary: dict
    config: dict = field(default_factory=dict)


MAX_DURATION_S = 3600.0  # one simulate() run; longer studies are sweeps of shorter runs


def simulate(
    tubes,
    trajectory: Callable[[float], np.ndarray],
    *,
    duration: float | None = None,
    stability_aware: bool = True,
    compliance: str | Callable[[float], str] = "off",
    gains: Gains | None = None,
    limits: JointLimits | None = None,
    q0=None,
    max_step: float = DEFAULT_STEP,
    progress: Callable[[float], None] | None = None,
    resync: bool = False,
    land_budget: int | None = LAND_BUDGET,
    paper_limits: bool = False,
    priority: str = "weighted",
    way_out: bool = False,
) -> SimResult:
    """Run the closed loop over ``trajectory`` (t [s] → target (3,) [m]) for ``duration`` s (default its own).

    ``compliance`` is "off", "max" or "min" (the sign given to |α_C|, eq 20) or a function of time returning one
    of these (Fig. 9 switches it).  ``limits`` default to r ∈ [1, 40] mm.  ``progress`` is called with the
    fraction done.  ``resync``: the model takes the physical robot's state after each snap.  ``paper_limits``: eq 13's
    joint-limit weight literally (``reproduce`` uses it), else only toward a limit.  ``priority``: how compliance
    meets tracking, "weighted" (eq 6, the paper; ``reproduce``) or "tracking" (σ_C tuned in the tracking null space,
    controller/priority.py; the live app's default).  ``way_out``: a robot held by the stability barrier retries
    with finer steps, then plans a stable way out through home and drives to the target again (controller/reach.py,
    controller/escape.py; beyond the paper, the live app's default).  Bad arguments raise ValueError.  If the run cannot go on (a non-finite target, a failed
    control step, a plant that finds no landing), it stops there: the log keeps every step already made and
    ``summary["failed"]`` says why.
    """
    ts = as_tube_set(tubes)
    n = ts.n
    gains = gains or Gains()
    limits = limits or JointLimits.uniform(n, 1e-3, 40e-3)
    duration = float(duration if duration is not None else getattr(trajectory, "duration"))
    if not math.isfinite(duration) or not 0 < duration <= MAX_DURATION_S:
        raise ValueError(
            f"duration must be a number of seconds in (0, {MAX_DURATION_S:g}], got {duration!r} (the log of a run is "
            "kept in memory: an hour is about 0.6 GB)"
        )
    if priority not in PRIORITIES:
        raise ValueError(f"priority must be one of {PRIORITIES}, got {priority!r}")
    comp_of_t = compliance if callable(compliance) else (lambda t, c=compliance: c)
    if not callable(compliance) and compliance not in COMPLIANCE_MODES:
        raise ValueError(f"compliance must be one of {sorted(COMPLIANCE_MODES)}, got {compliance!r}")
    q = np.array(home(n, limits) if q0 is None else q0, dtype=np.float64)
    code, bad = check_joints(ts.params[:, LEN].copy(), q) if q.shape == (2 * n,) else (1, -1)
    if code != 0:
        raise ValueError(pose_error(code, bad, n, q))
    lo, hi = np.asarray(limits.r_min), np.asarray(limits.r_max)
    if np.any(q[n:] < lo) or np.any(q[n:] > hi):
        raise ValueError(f"start r = {(q[n:] * 1e3).tolist()} mm is outside the joint limits")

    dt = gains.dt
    steps_total = int(round(duration / dt))
    cols = LOG_COLUMNS(n)
    log = {name: np.full((steps_total, w) if w > 1 else steps_total, np.nan) for name, w in cols}
    g = gains.to_array()
    lim = limits.to_array()
    P = ts.params
    plant = Plant(ts, q, max_step=max_step, budget=land_budget)
    monitor = Monitor(reach_limit(limits), gains.dt, plan_way_out=way_out)
    cache = ModelCache()
    a_c = abs(gains.aC)
    failure = None
    wall0 = _time.perf_counter()
    done = 0
    for k in range(steps_total):
        t = k * dt
        t0 = _time.perf_counter()
        wall_start = _time.time()
        target = np.array(trajectory(t), dtype=np.float64)  # a copy: a read-only target is another signature
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            failure = f"trajectory gave a non-finite or malformed target {target.tolist()} at t = {t:.3f} s"
            break
        cm = comp_of_t(t)
        if cm not in COMPLIANCE_MODES:
            raise ValueError(f"compliance schedule returned {cm!r}")
        sign = COMPLIANCE_MODES[cm]
        try:
            qn, info, ev, flags = control_period(
                P,
                plant,
                q,
                target,
                g,
                lim,
                stability_aware,
                sign,
                a_c,
                t,
                max_step,
                monitor,
                resync,
                cache,
                paper_limits,
                priority == "tracking",
            )
        except StepFailed as exc:
            failure = str(exc)
            break
        tip = info.tip
        log["time"][k] = t
        log["wall_time"][k] = wall_start
        log["target"][k] = target
        log["q_model"][k] = q
        log["q_physical"][k] = plant.q
        log["alpha"][k] = info.alpha
        log["beta"][k] = beta_from_r(P[:, LEN].copy(), q[n:])
        log["tip_model"][k] = tip
        log["tip_physical"][k] = plant.tip
        log["tip_force"][k] = 0.0  # simulate applies no tip load (the live app can: app/live/control/loop.py)
        log["load_at"][k] = 0.0
        log["error_model"][k] = np.linalg.norm(tip - target)
        log["error_physical"][k] = np.linalg.norm(plant.tip - target)
        log["stability"][k] = info.S
        log["stability_physical"][k] = plant.stability
        log["sigma_c"][k] = info.sigma_c
        log["phi_rotation"][k] = info.phi_rotation
        log["phi_translation"][k] = info.phi_translation
        log["norm_qdot_r"][k] = info.norm_qdot_r
        log["norm_qdot_s"][k] = info.norm_qdot_s
        log["w_s"][k] = info.w_s
        log["w_s_capped"][k] = 1.0 if info.w_s_capped else 0.0
        log["stability_aware"][k] = 1.0 if stability_aware else 0.0
        log["alpha_c"][k] = g[G_AC] if sign != 0.0 else 0.0
        log["priority"][k] = 1.0 if priority == "tracking" else 0.0
        log["compliance_hold"][k] = info.compliance_hold
        log["threshold"][k] = gains.threshold
        log["snap"][k] = 1.0 if ev is not None else 0.0
        log["snapping"][k] = 1.0 if plant.snapping else 0.0
        log["clamped"][k] = 1.0 if flags & CLAMPED else 0.0
        log["guard"][k] = flags
        log["reachable"][k] = 1.0 if monitor.reachable else 0.0
        log["out_of_reach"][k] = monitor.out_of_reach
        q = qn
        log["step_time"][k] = _time.perf_counter() - t0
        done = k + 1
        if progress is not None and (k % 50 == 0 or k == steps_total - 1):
            progress(done / steps_total)
    wall = _time.perf_counter() - wall0
    if done < steps_total:
        log = {name: a[:done] for name, a in log.items()}
    if done:  # σ_C where the controller did not need it (compliance off), and the physical robot's, on every row
        _fill_sigma_c(P, log["q_model"], log["sigma_c"], max_step)
        same = np.all(log["q_physical"] == log["q_model"], axis=1)
        log["sigma_c_physical"][same] = log["sigma_c"][same]
        _fill_sigma_c(P, log["q_physical"], log["sigma_c_physical"], max_step)
    summary = _summarise(log, plant.events, done, wall, gains, failure)
    summary["landing_retries"] = plant.landing_retries
    summary["held_by"] = monitor.held_by  # what holds the robot short of a target it may reach another way
    config = {
        "tubes": ts.name,
        "stability_aware": stability_aware,
        "compliance": compliance if isinstance(compliance, str) else "schedule",
        "gains": asdict(gains),
        "r_min_mm": [v * 1e3 for v in limits.r_min],
        "r_max_mm": [v * 1e3 for v in limits.r_max],
        "dt_s": dt,
        "duration_s": duration,
        "rk4_max_step_m": max_step,
        "landing_rule": LANDING_RULE,
        "joint_limit_weight": "eq 13 literally" if paper_limits else "eq 13 toward a limit only (Chan & Dubey)",
        "priority": priority,
    }
    return SimResult(log, list(plant.events), summary, config)


@njit(cache=True)
def _fill_sigma_c(P, qs, sig, h_max):
    for k in range(qs.shape[0]):
        if np.isnan(sig[k]):
            sig[k] = kernel(P, qs[k], h_max, 0.0, np.int64(WANT_COMPLIANCE), np.empty(0, np.int64), 1e-6).sigma_c


def approach_index(err: np.ndarray, tol: float = 2e-3) -> int:
    """First step at which the model tip is within ``tol`` [m] of the target (the end of the approach)."""
    idx = np.flatnonzero(err < tol)
    return int(idx[0]) if idx.size else len(err)


def _count(flags: np.ndarray, bit: int) -> int:
    return int(np.sum((np.nan_to_num(flags).astype(np.int64) & bit) != 0))


def _summarise(log, events, steps, wall, gains, failure) -> dict:
    em, ep, S = log["error_model"], log["error_physical"], log["stability"]
    a = approach_index(em)
    track_m = em[a:] if a < len(em) else em[:0]
    track_p = ep[a:] if a < len(ep) else ep[:0]
    mean = lambda x: float(np.mean(x)) * 1e3 if len(x) else float("nan")
    mx = lambda x: float(np.max(x)) * 1e3 if len(x) else float("nan")
    sig = log["sigma_c"]
    fin = sig[np.isfinite(sig)]
    return {
        "snaps": len(events),
        "snap_times_s": [e.time for e in events],
        "snap_tip_jumps_mm": [e.tip_jump * 1e3 for e in events],
        "min_stability": float(np.min(S)) if steps else float("nan"),
        "min_physical_stability": float(np.min(log["stability_physical"])) if steps else float("nan"),
        "approach_time_s": a * gains.dt,
        "mean_model_error_mm": mean(track_m),
        "max_model_error_mm": mx(track_m),
        "mean_physical_error_mm": mean(track_p),
        "max_physical_error_mm": mx(track_p),
        "final_model_error_mm": float(em[-1]) * 1e3 if steps else float("nan"),
        "final_physical_error_mm": float(ep[-1]) * 1e3 if steps else float("nan"),
        "initial_sigma_c_mm_per_n": float(fin[0]) * 1e3 if fin.size else float("nan"),
        "final_sigma_c_mm_per_n": float(fin[-1]) * 1e3 if fin.size else float("nan"),
        "w_s_capped_steps": int(np.nansum(log["w_s_capped"])),
        "clamped_steps": int(np.nansum(log["clamped"])),
        "guard_shortened_steps": _count(log["guard"], SHORTENED),
        "guard_held_steps": _count(log["guard"], HELD),
        "overshoot_cut_steps": _count(log["guard"], OVERSHOOT),
        "rate_limited_steps": _count(log["guard"], RATE_LIMITED),
        "reachable": bool(log["reachable"][-1]) if steps else None,
        "out_of_reach_mm": float(log["out_of_reach"][-1]) * 1e3 if steps else None,
        "steps": int(steps),
        "median_step_ms": float(np.median(log["step_time"])) * 1e3 if steps else float("nan"),
        "wall_time_s": wall,
        "failed": failure,
    }
