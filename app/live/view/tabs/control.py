"""The Control tab: the modes (stability-aware, compliance, priority, S*), the robot (preset, rate, pause, home,
reset, re-sync), the view, the tip load, a scene mesh, trajectories and the Table 1 gains; and the state readout."""

from __future__ import annotations

import html
import math

import numpy as np
import viser

from app.live.api.state import state_dict
from app.live.control.commands import GRAVITY_AXES, MAX_LOAD_AT
from app.live.control.session import GAIN_NAMES, Session
from app.live.view.drawing import ARROW_M_PER_N, CUE_DANGER, CUE_MARGIN, CUE_NEAR, ELLIPSOID_N, cue_colour
from app.live.view.scene import RobotScene
from app.live.view.tabs.common import Callbacks, hex_colour
from app.obstacles import SceneError, SceneMesh
from ctr_core import presets
from ctr_core.controller import GAIN_LABELS, GAIN_RANGES

COMPLIANCE_LABELS = {"off": "off", "max": "maximise", "min": "minimise"}
PRIORITY_LABELS = {"tracking": "tracking first", "weighted": "weighted (eq 6)"}
RATES = {"200 Hz": 0.005, "500 Hz": 0.002, "1 kHz": 0.001}  # the Control rate dropdown: label → dt [s]
TRAJECTORIES = ("torus (eq. 21)", "regulation (hold a point)")


def rate_label(dt: float) -> str:
    """The Control rate dropdown's label of the period ``dt`` [s]."""
    for label, v in RATES.items():
        if abs(v - dt) < 1e-12:
            return label
    return f"{1 / dt:g} Hz"


class ControlTab:
    """Its handles are built under the open tab; every callback calls a validated Session setter."""

    def __init__(self, g, session: Session, snap, scene: RobotScene, callbacks: Callbacks, notify, replay=False):
        """``replay``: a recording is shown (a ReplaySession): the readout and the view's options only, since every
        command would be refused."""
        self.session, self.scene, self.callbacks, self.notify = session, scene, callbacks, notify
        self.replay = replay
        self._synced: dict = {}
        self.readout = g.add_html("…")
        if not replay:
            self._modes(g, snap)
            self._robot(g, snap)
        with g.add_folder("View"):
            self.cb_ellipsoid = g.add_checkbox(
                "Compliance ellipsoid",
                False,
                hint="the tip's deflection C_f·f for every force f of the magnitude below, drawn to scale",
            )
            self.num_force = g.add_number("Ellipsoid force (N)", ELLIPSOID_N, min=0.01, max=10.0, step=0.05)
            self.cb_follow = g.add_checkbox(
                "Follow the robot",
                scene.follow.on,
                hint="when the tip or its target nears the edge of the view, move the camera (not turn it) to bring "
                "them back to the middle; never during a drag",
            )
        self._wire_view()
        if replay:
            return
        self._load(g)
        self._scene(g)
        with g.add_folder("Trajectory"):
            self.dd_traj = g.add_dropdown("Trajectory", TRAJECTORIES, initial_value=TRAJECTORIES[0])
            self.vec_point = g.add_vector3("Regulation point (mm)", (1.0, 1.0, 55.0), step=0.5)
            self.num_dur = g.add_number("Duration (s)", 10.0, min=0.5, max=600.0, step=0.5)
            self.btn_play = g.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self.btn_stop = g.add_button("Stop (free teleoperation)", icon=viser.Icon.PLAYER_STOP)
        with g.add_folder("Gains (Table 1, SI)", expand_by_default=False):
            self.num_gains = {
                k: g.add_number(GAIN_LABELS[k], getattr(snap.gains, k), min=0.0, step=None) for k in GAIN_NAMES
            }
        self._wire_modes()
        self._wire_rest()

    # ------------------------------------------------------------------ building
    def _modes(self, g, snap) -> None:
        with g.add_folder("Modes"):
            self.cb_aware = g.add_checkbox(
                "Stability-aware", snap.stability_aware, hint="instability avoidance objective (eqs 15–16)"
            )
            self.dd_comp = g.add_dropdown(
                "Compliance mode",
                tuple(COMPLIANCE_LABELS.values()),
                initial_value=COMPLIANCE_LABELS[snap.compliance],
                hint="stiffness tuning (eqs 19–20): maximise or minimise σ_C",
            )
            self.dd_priority = g.add_dropdown(
                "Tuning priority",
                tuple(PRIORITY_LABELS.values()),
                initial_value=PRIORITY_LABELS[snap.priority],
                hint="tracking first: σ_C tuned only in the redundant directions, the tip stays on the target; "
                "weighted: the paper's eq 6, compliance weighed against tracking (it can pull the tip off)",
            )
            lo, hi = GAIN_RANGES["threshold"]
            self.num_thr = g.add_number(
                "Threshold S*", snap.threshold, min=lo, max=hi, step=0.05, hint="commits on Enter or leaving the field"
            )
            self.cb_way_out = g.add_checkbox(
                "Way out of traps",
                snap.way_out_on,
                hint="held short of the target by the stability barrier, plan a stable joint path through home and "
                "drive to the target again (the tip leaves the target meanwhile)",
            )

    def _robot(self, g, snap) -> None:
        with g.add_folder("Robot"):
            self.dd_preset = g.add_dropdown("Preset", presets.names(), initial_value=snap.preset)
            self.dd_rate = g.add_dropdown(
                "Control rate",
                tuple(RATES),
                initial_value=rate_label(snap.gains.dt),
                hint="the control period: 200 Hz as in the paper, 1 kHz for a haptic device",
            )
            self.btn_pause = g.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self.btn_home = g.add_button("Home", icon=viser.Icon.HOME, hint="drive the tip back to home")
            self.btn_reset = g.add_button(
                "Reset", icon=viser.Icon.REFRESH, hint="put the robot at home and hold it there until the next command"
            )
            self.btn_resync = g.add_button(
                "Re-sync model to robot",
                icon=viser.Icon.REFRESH_DOT,
                hint="after a snap: the model takes the physical robot's state "
                "(as tip sensing would), so tracking resumes",
            )
            self.cb_resync = g.add_checkbox("Re-sync after each snap", snap.auto_resync)

    def _load(self, g) -> None:
        with g.add_folder("Tip load", expand_by_default=False):
            self.num_mass = g.add_number("Mass (g)", 50.0, min=0.0, max=500.0, step=1.0)
            self.num_load_at = g.add_number(
                "From the tip (mm)",
                0.0,
                min=0.0,
                max=MAX_LOAD_AT * 1e3,
                step=0.5,
                hint="where the load hangs: arc length back from the tip along the inner tube (the paper's "
                "§4.2 mass hung about 4 mm from the tip)",
            )
            self.dd_gravity = g.add_dropdown(
                "Gravity along", tuple(GRAVITY_AXES), initial_value="-y", hint="a base-frame axis"
            )
            self.btn_hang = g.add_button(
                "Hang the mass",
                icon=viser.Icon.WEIGHT,
                hint="the physical robot takes its exact loaded shape, actuators held; the ghost is the "
                "unloaded model the controller uses (paper §4.2)",
            )
            self.cb_arrow = g.add_checkbox(
                "Drag a force arrow",
                False,
                hint=f"a handle at the arrow's head: the force is its offset from the tip, "
                f"{ARROW_M_PER_N * 1e3:.0f} mm per N",
            )
            self.btn_unload = g.add_button("Remove the load", icon=viser.Icon.X)

    def _scene(self, g) -> None:
        with g.add_folder("Scene (anatomy, obstacles)", expand_by_default=False):
            self.dd_scene_units = g.add_dropdown("Mesh units", ("mm", "m"), initial_value="mm")
            self.vec_scene_offset = g.add_vector3("Offset (mm)", (0.0, 0.0, 0.0), step=1.0)
            self.vec_scene_rotate = g.add_vector3("Rotation XYZ (deg)", (0.0, 0.0, 0.0), step=5.0)
            self.up_scene = g.add_upload_button(
                "Load a mesh (STL, OBJ, PLY)",
                icon=viser.Icon.UPLOAD,
                hint="placed with the units, offset and rotation above; the clearance to the tubes is computed "
                "as the robot moves",
            )
            self.btn_scene_off = g.add_button("Remove the scene", icon=viser.Icon.X)

    # ------------------------------------------------------------------ wiring
    def _wire_modes(self) -> None:
        s, guarded = self.session, self.callbacks
        rev = {v: k for k, v in COMPLIANCE_LABELS.items()}
        self.cb_aware.on_update(guarded(lambda e: s.set_mode(stability_aware=bool(self.cb_aware.value), wait=False)))
        self.dd_comp.on_update(guarded(lambda e: s.set_mode(compliance=rev[self.dd_comp.value], wait=False)))
        rev_p = {v: k for k, v in PRIORITY_LABELS.items()}
        self.dd_priority.on_update(guarded(lambda e: s.set_mode(priority=rev_p[self.dd_priority.value], wait=False)))
        self.num_thr.on_update(guarded(lambda e: s.set_mode(threshold=float(self.num_thr.value), wait=False)))
        self.cb_way_out.on_update(guarded(lambda e: s.set_mode(way_out=bool(self.cb_way_out.value), wait=False)))
        self.dd_preset.on_update(guarded(lambda e: s.set_preset(self.dd_preset.value, wait=False)))
        self.dd_rate.on_update(
            guarded(lambda e: self.dd_rate.value in RATES and s.set_gains(wait=False, dt=RATES[self.dd_rate.value]))
        )
        self.btn_pause.on_click(guarded(lambda e: s.pause(not s.snapshot().paused, wait=False)))
        self.btn_home.on_click(guarded(lambda e: s.home(wait=False)))
        self.btn_reset.on_click(guarded(lambda e: s.reset(wait=False)))
        self.btn_stop.on_click(guarded(lambda e: s.stop_trajectory(wait=False)))
        self.btn_resync.on_click(guarded(lambda e: s.resync(wait=False)))
        self.cb_resync.on_update(guarded(lambda e: s.set_mode(auto_resync=bool(self.cb_resync.value), wait=False)))

        def play(e):
            dur = float(self.num_dur.value)
            if self.dd_traj.value == TRAJECTORIES[0]:
                s.play("torus", duration=dur, wait=False)
            else:
                s.play("regulation", point=np.asarray(self.vec_point.value) * 1e-3, duration=dur, wait=False)

        self.btn_play.on_click(guarded(play))
        for k, h in self.num_gains.items():
            h.on_update(guarded(lambda e, k=k, h=h: s.set_gains(wait=False, **{k: float(h.value)})))

    def _wire_view(self) -> None:
        def ellipsoid(e):
            self.scene.ellipsoid_force = float(self.num_force.value) if self.cb_ellipsoid.value else 0.0

        self.cb_ellipsoid.on_update(self.callbacks(ellipsoid))
        self.num_force.on_update(self.callbacks(ellipsoid))

        def follow(e):
            self.scene.follow.on = bool(self.cb_follow.value)

        self.cb_follow.on_update(self.callbacks(follow))

    def _wire_rest(self) -> None:
        s, guarded = self.session, self.callbacks
        self.btn_hang.on_click(
            guarded(
                lambda e: s.set_load(
                    mass_g=float(self.num_mass.value),
                    gravity=self.dd_gravity.value,
                    at_from_tip=float(self.num_load_at.value) * 1e-3,
                    wait=False,
                )
            )
        )
        self.btn_unload.on_click(guarded(lambda e: s.set_load(force=(0.0, 0.0, 0.0), wait=False)))

        def arrow(e):
            self.scene.load_handle.visible = bool(self.cb_arrow.value)

        self.cb_arrow.on_update(guarded(arrow))

        def upload(e):
            f = self.up_scene.value
            try:
                scene = SceneMesh.load(
                    (f.content, f.name),
                    self.dd_scene_units.value,
                    tuple(self.vec_scene_offset.value),
                    tuple(self.vec_scene_rotate.value),
                )
            except SceneError as exc:
                s.refused("scene upload", str(exc), file=f.name)
                raise
            s.set_scene(scene)
            self.notify(e.client, "Scene placed", f"{scene.name}: {len(scene.mesh.faces)} faces", "green")

        self.up_scene.on_upload(guarded(upload))
        self.btn_scene_off.on_click(guarded(lambda e: s.set_scene(None)))

    # ------------------------------------------------------------------ drawing
    def sync(self, snap) -> None:
        """Show state changed elsewhere (API, other tabs) without re-triggering the callbacks.

        A handle is set only when the snapshot's value *changed* since the last sync: comparing handle and snapshot
        instead would undo a click whose command the control thread has not applied yet.
        """
        if self.replay:  # nothing to sync: a replay has no controls
            return
        values = {
            "aware": snap.stability_aware,
            "resync": snap.auto_resync,
            "comp": COMPLIANCE_LABELS[snap.compliance],
            "priority": PRIORITY_LABELS[snap.priority],
            "thr": snap.threshold,
            "way_out": snap.way_out_on,
            "preset": snap.preset,
            "rate": rate_label(snap.gains.dt),
            **{f"gain:{k}": getattr(snap.gains, k) for k in GAIN_NAMES},
            "pause": "Resume" if snap.paused else "Pause",
        }
        handles = {
            "aware": self.cb_aware,
            "resync": self.cb_resync,
            "comp": self.dd_comp,
            "priority": self.dd_priority,
            "thr": self.num_thr,
            "way_out": self.cb_way_out,
            "preset": self.dd_preset,
            "rate": self.dd_rate,
            **{f"gain:{k}": h for k, h in self.num_gains.items()},
        }
        with self.callbacks.syncing():
            if snap.preset not in self.dd_preset.options:  # a robot registered since (PUT /api/robot, --tubes)
                self.dd_preset.options = presets.names()
            if values["rate"] not in self.dd_rate.options:  # a period set through the API
                self.dd_rate.options = (*RATES, values["rate"])
            for key, value in values.items():
                if self._synced.get(key, value) == value and key in self._synced:
                    continue
                self._synced[key] = value
                if key == "pause":
                    self.btn_pause.label = value
                elif handles[key].value != value:
                    handles[key].value = value

    def draw_readout(self, snap) -> None:
        self.readout.content = readout_html(state_dict(self.session, snap), self.replay)


def _n(v, fmt: str = ".3f") -> str:
    """A number of the state (None where it is not finite: a snap's σ_C, a step not yet taken) as shown."""
    return "—" if v is None else format(v, fmt)


def _s_part(label: str, S, thr: float) -> str:
    """One robot's S, in the colour of its own cue, with its words (the model and the physical robot differ after
    an unaware snap: each says which it is)."""
    colour = cue_colour(float("nan") if S is None else S, thr)
    if colour == CUE_DANGER:
        cue = " <b>below S* or at 0: instability</b>" if S is None or S < thr or S <= 0 else ""
    elif colour == CUE_NEAR:
        cue = " <b>near " + ("0: may snap" if S < CUE_MARGIN else "S*") + "</b>"
    else:
        cue = ""
    return f'<span style="color:{hex_colour(colour)}">● {label} S = {_n(S)}{cue}</span>'


def readout_html(st: dict, replay: bool = False) -> str:
    """The state line by line (HTML), from the API's reading of it (app/live/api/state.py: ``state_dict``, mm and
    degrees): the S line coloured by the same cue as the tip (drawing.cue_colour)."""
    esc = html.escape
    mode = ("stability-aware" if st["stability_aware"] else "stability-unaware") + (
        f", compliance {COMPLIANCE_LABELS[st['compliance']]}" if st["compliance"] != "off" else ""
    )
    traj = st["trajectory"] or (
        "recorded teleoperation" if replay else "held at home (Reset)" if st["held"] else "free teleoperation"
    )
    thr = st["threshold"]
    step = st["loop"].get("step_time_ms", {})
    lines = [
        f"t = {st['time_s']:.2f} s · {esc(traj)} · {mode}{' · <b>paused</b>' if st['paused'] else ''}",
        f"{_s_part('model', st['stability'], thr)} · {_s_part('physical', st['physical_stability'], thr)} "
        f"(S* = {thr:g})",
        f"σ_C = {_n(st['sigma_c_mm_per_n'], '.1f')} mm/N",
        f"error: model {_n(st['model_error_mm'])} mm · physical {_n(st['error_mm'])} mm",
        "tip: " + ", ".join(f"{v:.3f}" for v in st["tip_mm"]) + " mm",
        f"snaps: {st['snaps']} · "
        + (
            f"recorded step {st['step']}"  # a replay: the step on show, no loop running
            if replay
            else f"loop {st['loop_rate_hz']:.0f} Hz · step {step.get('p50', float('nan')):.2f} ms "
            f"(p99 {step.get('p99', float('nan')):.2f})"
        ),
    ]
    if st["last_error"]:
        lines.append(f"<b>{esc(st['last_error'])}</b>")
    if not st["reachable"] and st["held_by"]:
        lines.append(
            f"<b>held {st['out_of_reach_mm']:.2f} mm short of the target</b> by {esc(st['held_by'])}"
            + ("" if st.get("way_out") else ": it may be reachable another way")
        )
    if st.get("way_out"):
        lines.append(f"<b>way out of the trap</b>: {esc(st['way_out'])}")
    elif not st["reachable"] and not st["held_by"]:
        lines.append(f"<b>target out of reach</b>: settled {st['out_of_reach_mm']:.2f} mm from it")
    if st["snapping"]:
        lines.append("<b>snapping</b> (the robot is in transit)")
    lines += _scene_and_load_lines(st)
    return '<div style="font-size:0.85em;line-height:1.5">' + "<br>".join(lines) + "</div>"


def _scene_and_load_lines(st: dict) -> list[str]:
    lines = []
    sc = st["scene"]
    if sc["scene"] is not None and sc["clearance_mm"] is not None:
        name = html.escape(sc["scene"])
        if sc["contact"]:
            lines.append(f'<b style="color:#dc1e1e">contact with {name}</b>: {-sc["clearance_mm"]:.2f} mm deep')
        else:
            lines.append(f"clearance to {name}: {sc['clearance_mm']:.2f} mm")
    load = st["load"]
    if load is not None:
        f = load["force_n"]
        at = load["at_mm_from_tip"]
        where = "tip load" if at == 0 else f"load {at:g} mm from the tip"
        what = f"{where} {math.hypot(*f):.3f} N ({', '.join(f'{v:.3f}' for v in f)})"
        if load["equilibrium"] is False:
            lines.append(
                f"{what}: <b>no equilibrium near the robot under this load</b> (it would snap); drawn unloaded"
            )
        elif "deflection_norm_mm" in load:
            lines.append(
                f"{what}: tip deflection {load['deflection_norm_mm']:.2f} mm · linear C_f·f "
                f"{load['linear_norm_mm']:.2f} mm (ghost: the unloaded model)"
            )
    return lines
