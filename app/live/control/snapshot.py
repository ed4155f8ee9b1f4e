"""Snapshots: what the robot is doing now, immutable, replaced by the control thread after every period.

The :class:`SnapshotBuilder` lives in the control thread: it keeps the last step's numbers and the backbones drawn
(every ``DISPLAY_EVERY`` steps), and builds a fresh :class:`Snapshot` from them for the view, the API and tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ctr_core.controller import Gains
from ctr_core.kinematics import WANT_BACKBONE, WANT_COMPLIANCE, kernel
from ctr_core.tubes import LEN

DISPLAY_EVERY = 5  # backbones for drawing every 5th step: 40 Hz at dt = 5 ms
EMPTY = np.empty(0, np.int64)


@dataclass(frozen=True)
class Snapshot:
    """What the robot is doing now (SI units; read-only, replaced every step)."""

    time_s: float
    step: int
    preset: str
    n: int
    q_model: np.ndarray
    q_physical: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    target: np.ndarray
    tip_model: np.ndarray
    tip_physical: np.ndarray
    error_model: float
    error_physical: float
    stability: float
    stability_physical: float
    sigma_c: float  # physical robot [m/N]
    phi_rotation: float
    phi_translation: float
    stability_aware: bool
    compliance: str
    priority: str  # "tracking" (σ_C tuned in the tracking null space) or "weighted" (eq 6)
    compliance_hold: int  # ctr_core/controller/priority.py HOLD_*: what stops σ_C tuning (0: tuning or off)
    threshold: float
    gains: Gains
    paused: bool
    trajectory: str | None
    coincident: bool
    snaps: tuple
    backbone_physical: np.ndarray  # (k, 3) plate → tip
    backbone_physical_s: np.ndarray  # (k,) arc length [m]
    backbone_model: np.ndarray | None  # None while the model and the robot coincide
    backbone_model_s: np.ndarray | None
    tube_ends: np.ndarray  # (N,) arc length of each tube's distal end, d_i = β_i + L_i [m]
    outer_diameters: np.ndarray
    loop_rate_hz: float
    step_time_ms: float
    last_error: str | None
    failures: int
    problems: tuple  # what is wrong now (ControlLoop.problems): empty when all is well
    log_path: str
    log_rows: int
    reachable: bool = True
    out_of_reach: float = 0.0  # [m] the model's remaining error when the target is out of reach, else 0
    held_by: str = ""  # what holds the robot short of a target it may reach another way (controller/reach.py)
    way_out: str = ""  # what the way out of such a trap is doing (controller/escape.py; "": none)
    way_out_on: bool = True  # such a robot plans a way out (the mode)
    snapping: bool = False  # a snap in transit (the plant's landing search is running)
    guard: int = 0  # the step guard's flags of the last step (ctr_core/controller/guard.py)
    auto_resync: bool = False
    held: bool = False  # after Reset: held at home until the next target, trajectory or Home
    frames_physical: np.ndarray | None = None  # (k, 3, 3) Bishop frames along backbone_physical (base frame)
    compliance_f: np.ndarray | None = None  # (3, 3) C_f of the physical robot: tip displacement per tip force [m/N]
    tip_force: np.ndarray | None = None  # (3,) [N] the load on the physical robot (None: no load)
    load_at: float = 0.0  # [m] of arc length back from the tip at which the load acts
    load_point: np.ndarray | None = None  # (3,) [m] where the load acts on the physical robot (drawn)
    load_ok: bool = True  # False: no equilibrium under the load near the robot (it would snap); drawn unloaded
    load_deflection: np.ndarray | None = None  # (3,) [m] loaded tip − unloaded tip of the physical robot
    load_linear: np.ndarray | None = None  # (3,) [m] the linear prediction C_f·f of the unloaded physical robot
    psi_drawn: np.ndarray | None = None  # (N,) tip angles of the robot drawn (the loaded ones under a load)


class SnapshotBuilder:
    """The last step's numbers and backbones (control thread only) → :class:`Snapshot`."""

    def __init__(self, max_step: float):
        self.max_step = max_step
        self.last: dict = {}
        self.bb_physical = None
        self.bb_model = None
        self.frames_physical = None
        self.compliance_f = None
        self.diameters = None
        self.load = None  # the load's numbers for the snapshot (None: no load)
        self.psi_drawn = None
        self._unloaded = None  # the physical robot's unloaded backbone: the ghost while a load bends it

    def describe(self, R) -> None:
        """A robot before its first step (start, reset, preset, re-sync): solve it where it stands."""
        sol = kernel(R.tubes.params, R.q, self.max_step, 0.0, WANT_COMPLIANCE | WANT_BACKBONE, EMPTY, 1e-6)
        target = R.target_now()
        self.bb_physical = (sol.node_p.copy(), sol.node_s.copy())
        self.frames_physical = sol.node_R.copy()
        self.compliance_f = sol.C[:3, :3].copy()
        self.bb_model = None
        self.load = None
        self.psi_drawn = None
        self.diameters = np.array([t.outer_diameter for t in R.tubes.tubes])
        self.last = dict(
            tip_model=sol.tip_position.copy(),
            error_model=float(np.linalg.norm(sol.tip_position - target)),
            error_physical=float(np.linalg.norm(R.plant.tip - target)),
            stability=float(sol.S),
            sigma_c=float(sol.sigma_c),
            phi_rotation=0.0,
            phi_translation=0.0,
            alpha=sol.alpha.copy(),
            beta=sol.beta.copy(),
            q_model=R.q.copy(),
        )

    def retarget(self, R) -> None:
        """After commands: the errors against the target now in force (a new target, a trajectory started), so a
        snapshot never pairs a new target with the errors of the old one."""
        if not self.last:
            return
        target = R.target_now()
        self.last["error_model"] = float(np.linalg.norm(self.last["tip_model"] - target))
        tip = self.load["tip"] if self.load is not None and self.load["ok"] else R.plant.tip
        self.last["error_physical"] = float(np.linalg.norm(tip - target))

    def physical(self, R, display: bool):
        """Solve the physical robot (σ_C, and its backbone when ``display``); the model's backbone too if the two
        differ.  Returns the physical robot's Solution."""
        P = R.tubes.params
        sol = kernel(P, R.plant.q, self.max_step, 0.0, WANT_COMPLIANCE | (WANT_BACKBONE if display else 0), EMPTY, 1e-6)
        if display:
            self.bb_physical = (sol.node_p.copy(), sol.node_s.copy())
            self.frames_physical = sol.node_R.copy()
            self.compliance_f = sol.C[:3, :3].copy()
            self.psi_drawn = None
            if R.plant.coincident:
                self.bb_model = None
            else:
                m = kernel(P, R.q, self.max_step, 0.0, WANT_BACKBONE, EMPTY, 1e-6)
                self.bb_model = (m.node_p.copy(), m.node_s.copy())
        return sol

    def loaded(self, R, load: dict | None, sol, display: bool) -> None:
        """The physical robot under its tip load (period.Period._load's result; None: no load): drawn bent, with the
        unloaded model as the ghost; ``sol`` is the unloaded physical robot's Solution (its C_f)."""
        if load is None:
            self.load = None
            return
        f = R.load.copy()
        self.load = {"ok": load["ok"], "force": f, "linear": sol.C[:3, :3] @ f}
        if not load["ok"]:
            return
        self.load.update(
            tip=load["tip"].copy(),
            deflection=load["tip"] - load["unloaded_tip"],
            point=point_back(load["nodes"][0], load["nodes"][1], R.load_at),
        )
        if display:
            if self.bb_model is None:  # the model coincides with the unloaded physical robot: that is the ghost
                self.bb_model = self.bb_physical
            self.bb_physical = (load["nodes"][0].copy(), load["nodes"][1].copy())
            self.frames_physical = load["frames"].copy()
            self.psi_drawn = load["psi"].copy()

    def build(self, R, stats: dict, log) -> Snapshot:
        last, bb_p, bb_m = self.last, self.bb_physical, self.bb_model
        lens = R.tubes.params[:, LEN]
        force = R.load.copy() if R.load.any() else None  # the load in force (a command applied shows at once)
        load = self.load if force is not None and self.load is not None else None
        if load is not None and not np.array_equal(load["force"], force):
            load = None  # its equilibrium comes with the next step
        loaded = load is not None and load["ok"]
        return Snapshot(
            time_s=R.time,
            step=R.step,
            preset=R.preset,
            n=R.tubes.n,
            q_model=last["q_model"],
            q_physical=R.plant.q.copy(),
            alpha=last["alpha"],
            beta=last["beta"],
            target=R.target_now(),
            tip_model=last["tip_model"],
            tip_physical=load["tip"] if loaded else R.plant.tip.copy(),
            error_model=last["error_model"],
            error_physical=last["error_physical"],
            stability=last["stability"],
            stability_physical=R.plant.stability,
            sigma_c=last["sigma_c"],
            phi_rotation=last["phi_rotation"],
            phi_translation=last["phi_translation"],
            stability_aware=R.stability_aware,
            compliance=R.compliance,
            priority=R.priority,
            compliance_hold=R.compliance_hold,
            threshold=R.gains.threshold,
            gains=R.gains,
            paused=R.paused,
            trajectory=R.trajectory_name,
            coincident=R.plant.coincident,
            snaps=tuple(R.plant.events),
            backbone_physical=bb_p[0],
            backbone_physical_s=bb_p[1],
            backbone_model=None if bb_m is None else bb_m[0],
            backbone_model_s=None if bb_m is None else bb_m[1],
            tube_ends=last["beta"] + lens,
            outer_diameters=self.diameters,
            loop_rate_hz=stats["rate_hz"],
            step_time_ms=stats["step_time_ms"],
            last_error=stats["last_error"],
            failures=stats["failures"],
            problems=tuple(stats["problems"]),
            log_path=str(log.path),
            log_rows=log.rows,
            reachable=R.monitor.reachable,
            out_of_reach=R.monitor.out_of_reach,
            held_by=R.monitor.held_by,
            way_out=R.monitor.way_out_note,
            way_out_on=R.way_out,
            snapping=R.plant.snapping,
            guard=R.guard,
            auto_resync=R.auto_resync,
            held=R.held,
            frames_physical=self.frames_physical,
            compliance_f=self.compliance_f,
            tip_force=force,
            load_at=R.load_at,
            load_point=None
            if force is None
            else (load["point"] if loaded else point_back(bb_p[0], bb_p[1], R.load_at)),
            load_ok=True if load is None else load["ok"],
            load_deflection=load["deflection"] if loaded else None,
            load_linear=None if load is None else load["linear"],
            psi_drawn=self.psi_drawn if self.psi_drawn is not None else R.plant.q[: R.tubes.n].copy(),
        )


def point_back(nodes, s, a: float) -> np.ndarray:
    """The point (3,) [m] of a backbone (nodes (k, 3) [m] at arc lengths s (k,) [m], plate → tip) a [m] of arc
    length back from its tip (the plate's end if a is longer than the backbone)."""
    at = max(float(s[-1]) - a, float(s[0]))
    return np.array([np.interp(at, s, nodes[:, c]) for c in range(3)])
