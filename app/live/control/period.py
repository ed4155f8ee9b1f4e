"""One control period's work on the Robot (the ControlLoop, loop.py, times it, drains commands before it and
logs and publishes what it returns): target → WDLS (eq 6) → plant → guarded Euler step
(ctr_core.simulate.control_period), the physical robot's solve, the tip load's exact equilibrium
(ctr_core/kinematics/loaded.py), the σ_C tuning's bound events, and the log row (ctr_core/logschema.py).
"""

from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np

from app.live.control.commands import Robot, land_budget
from app.live.control.snapshot import DISPLAY_EVERY, EMPTY
from ctr_core.controller.guard import CLAMPED, HELD, NONFINITE_RATE
from ctr_core.controller.priority import HOLD_NAMES
from ctr_core.joints import beta_from_r
from ctr_core.kinematics import WANT_COMPLIANCE, kernel
from ctr_core.kinematics.loaded import LOAD_MAX_ITER, LOAD_TOL, loaded_equilibrium
from ctr_core.simulate import COMPLIANCE_MODES, control_period
from ctr_core.tubes import LEN

PHYSICAL_DT = 0.005  # [s] the physical robot's σ_C is solved at least this often (every period at 200 Hz)
LOAD_ITERATIONS = 30  # Newton iterations a period may spend following the loaded equilibrium from the last one
LOAD_FIRST_ITERATIONS = 300  # … finding it afresh (the load ramped up from zero): one late period, now and then
HOLD_SETTLE_S = 0.25  # a σ_C-tuning bound (compliance_hold) must last this long before it is an event
LOAD_RETRY_STEPS = 200  # a lost loaded equilibrium (the robot would snap under the load) is sought again every 1 s
LAND_SHARE = 0.4  # of each period the landing search may take while the loop runs in real time (2 ms at 5 ms)
LAND_FLOOR = 0.25  # … but never fewer solves than this share of its nominal ones (commands.land_budget)
_NO_GUESS = np.empty(0)
_ZERO3 = np.zeros(3)


class Period:
    """Owned by a ControlLoop (``loop``: its log, its failure report, its clearance, its SnapshotBuilder)."""

    def __init__(self, loop):
        self.loop = loop
        self.builder = loop._builder
        self.max_step = loop.max_step
        self._gains_of, self._gains_array = None, None
        self._phys = None  # the physical robot's last Solution (its σ_C and C_f)
        self._way_out = (None, "")  # the way out of a trap last seen (ctr_core/controller/escape.py), its state
        self._fine, self._held_by = 1, ""  # the Monitor's sub-steps per period last seen, and its last hold
        self._solve_s = None  # [s] wall time per solve of the last landing search step (_pace_landing)

    def _way_out_events(self, R: Robot, t: float) -> None:
        """An event each time a held robot's law is integrated finer, and each time a way out of a trap starts,
        finds its path, and ends (how, and why)."""
        m = R.monitor
        if m.fine != self._fine:
            if m.fine > 1:
                self.loop.log.event("way_out_fine", t, substeps=m.fine, held_by=self._held_by)
            self._fine = m.fine
        self._held_by = m.held_by
        w = m.way_out
        seen, state = self._way_out
        if w is seen and (w is None or w.state == state):
            return
        if seen is not None and w is not seen:  # the last one ended (done, failed, or dropped)
            self.loop.log.event(
                "way_out_end", t, how=m.way_out_ended or "dropped: a new target, mode or S*", evals=seen.evals
            )
        if w is not None and w.state == "planning":
            self.loop.log.event("way_out_planning", t, held_by=m.held_by, floor=w.floor, goal_q=w.goal.tolist())
        elif w is not None and w.state == "following":
            self.loop.log.event(
                "way_out_path", t, waypoints=len(w.path), duration_s=w.duration, floor=w.floor, evals=w.evals
            )
        self._way_out = (w, w.state if w is not None else "")

    def new_robot(self) -> None:
        self._phys = None

    def _load(self, R: Robot, t: float) -> dict | None:
        """The physical robot under its tip load (None: no load): the exact equilibrium at the plant's joints
        (ctr_core/kinematics/loaded.py), from last period's as the guess.  A load that has no equilibrium near
        the robot (it would snap under it) is an event, and is sought again every LOAD_RETRY_STEPS."""
        if not R.load.any():
            R.load_x = None
            return None
        lost = R.load_lost_at >= 0
        if lost and (R.step - R.load_lost_at) % LOAD_RETRY_STEPS:
            return {"ok": False}
        n = R.tubes.n
        q = R.plant.q

        def equilibrium(guess, budget):
            return loaded_equilibrium(
                R.tubes.params, q[:n].copy(), q[n:].copy(), R.load, _ZERO3, R.load_at, self.max_step, guess, LOAD_TOL,
                LOAD_MAX_ITER, budget,
            )  # fmt: skip

        out = equilibrium(R.load_x, LOAD_ITERATIONS) if R.load_x is not None else None
        if out is None or not out[0]:  # no last equilibrium to follow, or it was lost: ramp the load up afresh
            out = equilibrium(_NO_GUESS, LOAD_FIRST_ITERATIONS)
        conv, it, x, _a0, tip0, _Rt, p_tip, node_s, node_p, node_R = out
        if not conv:
            R.load_x = None
            if not lost:
                R.load_lost_at = R.step
                self.loop.log.event(
                    "load_lost", t, force_n=R.load.tolist(), at_mm_from_tip=R.load_at * 1e3, q_physical=q.tolist()
                )
            return {"ok": False}
        if lost:
            self.loop.log.event("load_regained", t, force_n=R.load.tolist())
        R.load_lost_at = -1
        R.load_x = x
        return {"ok": True, "tip": p_tip, "unloaded_tip": tip0, "psi": x[:n].copy(), "nodes": (node_p, node_s),
                "frames": node_R, "iterations": int(it)}  # fmt: skip

    def _hold(self, R: Robot, t: float, hold: int, sigma_c: float) -> None:
        """One event when σ_C tuning (priority "tracking") stops at a bound, saying which (priority.HOLD_NAMES),
        and one when it tunes again; a new code counts once it has lasted HOLD_SETTLE_S (no flicker)."""
        if hold == R.compliance_hold:
            R.hold_since = -1.0
            return
        if R.hold_since < 0.0:
            R.hold_since = t
        if t - R.hold_since < HOLD_SETTLE_S:
            return
        R.hold_since = -1.0
        R.compliance_hold = hold
        self.loop.log.event(
            "compliance_hold",
            t,
            hold=hold,
            what=HOLD_NAMES[hold],
            compliance=R.compliance,
            sigma_c_mm_per_n=sigma_c * 1e3 if math.isfinite(sigma_c) else None,
        )

    def _law(self, R: Robot, t: float):
        """The target in force (a trajectory's point, or the operator's), then the closed-loop period: WDLS (eq 6)
        → plant → guarded Euler step.  (target, its trajectory's name, α_C's sign, q next, info, snap, flags)."""
        g = R.gains
        if R.trajectory is not None:
            tt = t - R.trajectory_t0
            target = np.asarray(R.trajectory(tt), dtype=np.float64)
            if tt >= R.trajectory.duration:  # playback ends; hold its last point as the operator target
                R.target, R.trajectory, R.trajectory_name = target, None, None
        else:
            target = R.target
        trajectory_name = R.trajectory_name or ""
        sign = COMPLIANCE_MODES[R.compliance]
        R.monitor.plan_way_out = R.way_out  # the mode is the Robot's; the Monitor is made afresh now and then
        if self._gains_of is not g:  # Gains are immutable: their array is made once per change
            self._gains_of, self._gains_array = g, g.to_array()
        qn, info, ev, flags = control_period(
            R.tubes.params,
            R.plant,
            R.q,
            target,
            self._gains_array,
            R.limits.to_array(),
            R.stability_aware,
            sign,
            abs(g.aC),
            t,
            self.max_step,
            R.monitor,
            R.auto_resync,
            R.cache,
            False,
            R.priority == "tracking",
        )
        self._hold(R, t, int(info.compliance_hold) if sign != 0.0 else 0, float(info.sigma_c))
        self._way_out_events(R, t)
        if R.held:  # after Reset: stay exactly at home until the operator gives the next command
            qn = R.q.copy()
            flags |= HELD
        if flags & NONFINITE_RATE:
            self.loop._fail(f"t = {t:.3f} s: the control law gave a non-finite rate; the robot held still")
        return target, trajectory_name, sign, qn, info, ev, flags

    def step(self, R: Robot) -> dict:
        """One control period (see :meth:`_law`), the physical robot and its load.  Commits only if all succeed;
        returns the log row's values (ctr_core/logschema.py)."""
        n = R.tubes.n
        P = R.tubes.params
        g = R.gains
        t = R.time
        target, trajectory_name, sign, qn, info, ev, flags = self._law(R, t)
        self._pace_landing(R)
        R.guard = int(flags)
        display = R.step % DISPLAY_EVERY == 0 or ev is not None
        every = 1 if g.dt >= PHYSICAL_DT else round(PHYSICAL_DT / g.dt)
        if display or self._phys is None or R.step % every == 0:
            self._phys = self.builder.physical(R, display)
        phys = self._phys  # above 200 Hz, the physical robot's σ_C (a full solve) is refreshed every 5 ms
        load = self._load(R, t)
        self.builder.loaded(R, load, phys, display)
        tip_phys = load["tip"] if load is not None and load["ok"] else R.plant.tip
        sigma_model = info.sigma_c
        if not np.isfinite(sigma_model):  # compliance off: the controller did not need it
            sigma_model = (
                phys.sigma_c
                if R.plant.coincident
                else kernel(P, R.q, self.max_step, 0.0, WANT_COMPLIANCE, EMPTY, 1e-6).sigma_c
            )
        beta = beta_from_r(P[:, LEN].copy(), R.q[n:])
        err_m = float(np.linalg.norm(info.tip - target))
        err_p = float(np.linalg.norm(tip_phys - target))
        values = dict(
            time=t,
            wall_time=0.0,
            target=target,
            q_model=R.q,
            q_physical=R.plant.q,
            alpha=info.alpha,
            beta=beta,
            tip_model=info.tip,
            tip_physical=tip_phys,
            tip_force=R.load,
            load_at=R.load_at,
            error_model=err_m,
            error_physical=err_p,
            stability=info.S,
            stability_physical=R.plant.stability,
            sigma_c=sigma_model,
            sigma_c_physical=phys.sigma_c,
            phi_rotation=info.phi_rotation,
            phi_translation=info.phi_translation,
            norm_qdot_r=info.norm_qdot_r,
            norm_qdot_s=info.norm_qdot_s,
            w_s=info.w_s,
            w_s_capped=info.w_s_capped,
            stability_aware=R.stability_aware,
            alpha_c=sign * abs(g.aC) if sign != 0.0 else 0.0,
            priority=R.priority == "tracking",
            compliance_hold=R.compliance_hold,
            threshold=g.threshold,
            trajectory=trajectory_name,
            preset=R.preset,
            clamped=bool(flags & CLAMPED),
            snap=ev is not None,
            snapping=R.plant.snapping,
            guard=int(flags),
            reachable=R.monitor.reachable,
            out_of_reach=R.monitor.out_of_reach,
            clearance=self.loop.clearance.value_m if self.loop.clearance is not None else float("nan"),
            step_time=0.0,
        )
        self._remember(R, info, phys, beta, err_m, err_p)
        if ev is not None:
            self.loop.log.event("snap", t, **ev.to_dict())
            if R.auto_resync and not R.plant.snapping:
                self.loop.log.event("resync", t, command="auto re-sync after the snap")
        R.q = qn
        R.time = t + g.dt
        R.step += 1
        return values

    def _pace_landing(self, R: Robot) -> None:
        """In real time, the landing search's solves per period follow this machine's speed: about LAND_SHARE of
        the period, at most its nominal solves (LAND_BUDGET's 100 at 5 ms took about 2 ms where they were chosen,
        7–12 ms on this project's slow host, which made every period of a snap in transit late), at least
        LAND_FLOOR of them; the speed is that of the last search step, kept for the next robot or rate.  Only the
        snap's transit lasts longer; its landing is still searched at the command of the moment the branch ended
        (plant.Plant).
        Run step by step (tests, scripts: the loop is not running) the search keeps its nominal solves, so a
        session stays deterministic there."""
        p = R.plant
        searched, p.last_search = p.last_search, None
        if not self.loop.running:
            return
        if searched is not None and searched[0] > 0 and searched[1] > 0.0:
            self._solve_s = searched[1] / searched[0]  # this machine's seconds per solve of the search
        if self._solve_s is not None:  # also for a new robot or rate (Reset, preset, dt): before its first snap
            nominal = land_budget(R.gains.dt)
            fit = LAND_SHARE * R.gains.dt / self._solve_s
            p.budget = int(min(nominal, max(math.ceil(LAND_FLOOR * nominal), fit)))

    def _remember(self, R: Robot, info, phys, beta, err_m: float, err_p: float) -> None:
        """What the next Snapshot shows of this period (the builder keeps it until then)."""
        self.builder.last = dict(
            tip_model=info.tip.copy(),
            error_model=err_m,
            error_physical=err_p,
            stability=float(info.S),
            sigma_c=float(phys.sigma_c),
            phi_rotation=float(info.phi_rotation),
            phi_translation=float(info.phi_translation),
            alpha=info.alpha.copy(),
            beta=beta,
            q_model=R.q.copy(),
        )


def state_of(R: Robot) -> dict:
    """Everything a control period reads, at full precision (the log stores float32): q of model and plant,
    the target in force, gains, modes, the plant's branch state."""
    return {
        "q_model": R.q.tolist(),
        "q_physical": R.plant.q.tolist(),
        "target_m": R.target_now().tolist(),
        "gains": asdict(R.gains),
        "stability_aware": R.stability_aware,
        "compliance": R.compliance,
        "priority": R.priority,
        "auto_resync": R.auto_resync,
        "snapping": R.plant.snapping,
        "coincident": R.plant.coincident,
        "preset": R.preset,
    }
