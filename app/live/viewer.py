"""The viser GUI of a Session around its 3D scene (scene.py): tabs, controls, readouts, plots, maps.

GUI handles are built in ``_build_gui`` and wired in ``_wire_gui``; callbacks and the gizmo only call the Session's validated setters (which enqueue commands); a render thread
reads Snapshots at ``RENDER_HZ`` and updates meshes, readouts, plots and heatmaps.  Lengths are shown in mm and
angles in degrees; everything passed to the Session is SI.
"""

from __future__ import annotations

import base64
import collections
import html
import threading
import time
import traceback

import numpy as np
import viser

from ctr_core import presets, tubefile
from ctr_core.controller import GAIN_LABELS, GAIN_RANGES
from ctr_core.maps import wrap

from ..obstacles import SceneError, SceneMesh
from .access import Access
from .client_guard import ClientGuard
from .client_page import serving_extras
from .commands import GRAVITY_AXES, MAX_LOAD_AT
from .heatmaps import FIG_PX, Heatmaps, axis_angles
from .plots import WINDOWS, PlotHistory, length_unit
from .pool import Busy
from .replay import SPEEDS as REPLAY_SPEEDS
from .scene import ARROW_M_PER_N, CUE_DANGER, CUE_MARGIN, CUE_NEAR, ELLIPSOID_N, TUBE_COLOURS, RobotScene, cue_colour
from .session import GAIN_NAMES, Session
from .workspace_view import WorkspaceView

KEY_STEP_MM = 1.0  # one arrow-key press moves the target this much (Shift ×5, Alt ×0.2)
RENDER_HZ = 30.0
PLOT_EVERY = 6  # frames between plot updates (5 Hz; each one goes to every open tab)
HEATMAP_HZ = 4.0
COMPLIANCE_LABELS = {"off": "off", "max": "maximise", "min": "minimise"}
PRIORITY_LABELS = {"tracking": "tracking first", "weighted": "weighted (eq 6)"}
RATES = {"200 Hz": 0.005, "500 Hz": 0.002, "1 kHz": 0.001}  # the Control rate dropdown: label → dt [s]


def rate_label(dt: float) -> str:
    """The Control rate dropdown's label of the period ``dt`` [s]."""
    for label, v in RATES.items():
        if abs(v - dt) < 1e-12:
            return label
    return f"{1 / dt:g} Hz"


TRAJECTORIES = ("torus (eq. 21)", "regulation (hold a point)")


class Viewer:
    """The GUI (and, in .scene, the 3D scene) for one Session on a viser server bound to ``host:port`` (port 0 → a free port)."""

    def __init__(
        self,
        session: Session,
        host: str = "127.0.0.1",
        port: int = 8080,
        *,
        light: bool = True,
        access: Access | None = None,
        api_port: int | None = None,
        server: viser.ViserServer | None = None,
        guard: ClientGuard | None = None,
    ):
        """``server`` and ``guard``: a viser server already serving (App shows its compile panel there) and the
        ClientGuard already installed on it; by default both are made here."""
        self.session = session
        self.replay = getattr(session, "replay", False)  # a ReplaySession (replay.py): a timeline, no live plots
        self.api_port = api_port
        self.server = server if server is not None else make_server(host, port, api_port)
        self.port = self.server.get_port()
        self.access = access if access is not None else Access(host, [self.port])
        self.heatmaps = Heatmaps(pool=getattr(session, "pool", None), kernels=getattr(session, "kernels", None))
        self._render_errors: set[str] = set()
        self.render_races = 0  # frames cut short by viser's thread race (see _render_loop)
        self.events = collections.deque(maxlen=200)  # (time, what) of GUI/gizmo inputs, for tests and the bench
        self._syncing = False
        self._synced: dict = {}
        self._stop = threading.Event()
        self.history = PlotHistory()  # the whole session, on simulation time (plots.py)
        self._trail = collections.deque(maxlen=int(2 * HEATMAP_HZ * 4))
        self._maps_drawn = None  # what the map images show now (map, trail): redrawn only when it changes
        self._map_n = None  # the tube count the Maps tab is laid out for
        self.frames_rendered = 0
        self.scene = RobotScene(self.server, session, self._notify, self.events, light)
        self.gizmo = self.scene.gizmo
        self._build_gui()
        self.guard = guard if guard is not None else ClientGuard(self.server, self.access, set()).install()
        self.guard.gizmos |= {self.gizmo.name, self.scene.load_handle.name}
        self.guard.uploads |= {self.up_scene._impl.uuid}
        self.guard.on_refused = self._refused
        if self.replay:  # the plots hold the whole recording from the start; a marker follows the replay time
            from .replay import history_rows

            for row in history_rows(session):
                self.history.add(*row)
            for ev in session.snaps:
                self.history.add_snap(ev.time, ev.time, ev.stability_after, float("nan"), float("nan"))
        self._thread = threading.Thread(target=self._render_loop, name="ctr-render", daemon=True)

    # ------------------------------------------------------------------ GUI
    def _build_gui(self) -> None:
        g = self.server.gui
        s = self.session
        snap = s.snapshot()
        g.configure_theme(control_width="large")
        g.add_markdown(
            "**ctr-teleop** — drag the gizmo's arrows or planes to move the tip target (red dot); keys: ←/→ x, "
            "↑/↓ y, PgUp/PgDn z, 1 mm a press (Shift ×5, Alt ×0.2). Fields apply on Enter."
        )
        self.btn_view = g.add_button("Reset view", icon=viser.Icon.CAMERA_ROTATE, hint="frame the robot again")
        self.legend = g.add_html(self._legend_html(snap))
        self.md_kernels = g.add_markdown(self._kernels_text(), visible=s.kernels.status != "ready")
        self.md_problems = g.add_markdown("", visible=False)  # what /api/health calls "degraded", and why
        if self.replay:
            with g.add_folder("Replay"):
                self.md_replay = g.add_markdown(
                    f"replaying `{html.escape(s.name)}`: {len(s.rlog)} steps, {s.duration:.2f} s (commands are "
                    "refused: a replay changes nothing)"
                )
                self.sl_time = g.add_slider(
                    "Time (s)", min=s.t0, max=s.t0 + max(s.duration, 1e-3), step=0.005, initial_value=s.t0
                )
                self.btn_play_replay = g.add_button("Play the replay", icon=viser.Icon.PLAYER_PLAY)
                self.dd_speed = g.add_dropdown("Speed", tuple(f"{v:g}×" for v in REPLAY_SPEEDS), initial_value="1×")
        tabs = g.add_tab_group()
        with tabs.add_tab("Control", viser.Icon.ADJUSTMENTS):
            self.readout = g.add_html("…")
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
                    "Threshold S*",
                    snap.threshold,
                    min=lo,
                    max=hi,
                    step=0.05,
                    hint="commits on Enter or leaving the field",
                )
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
                    "Reset",
                    icon=viser.Icon.REFRESH,
                    hint="put the robot at home and hold it there until the next command",
                )
                self.btn_resync = g.add_button(
                    "Re-sync model to robot",
                    icon=viser.Icon.REFRESH_DOT,
                    hint="after a snap: the model takes the physical robot's state "
                    "(as tip sensing would), so tracking resumes",
                )
                self.cb_resync = g.add_checkbox("Re-sync after each snap", snap.auto_resync)
            with g.add_folder("View"):
                self.cb_ellipsoid = g.add_checkbox(
                    "Compliance ellipsoid",
                    False,
                    hint="the tip's deflection C_f·f for every force f of the magnitude below, drawn to scale",
                )
                self.num_force = g.add_number("Ellipsoid force (N)", ELLIPSOID_N, min=0.01, max=10.0, step=0.05)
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
        with tabs.add_tab("Plots", viser.Icon.CHART_LINE):
            self.dd_window = g.add_dropdown(
                "Window", tuple(WINDOWS), initial_value="whole session" if self.replay else "last 60 s"
            )
            self.cb_freeze = g.add_checkbox(
                "Freeze", False, hint="stop updating the plots, to zoom (drag across a plot; double-click: back)"
            )
            x = np.zeros(1)
            sc = {"x": viser.uplot.Scale(time=False, auto=True)}
            ax = (viser.uplot.Axis(label="simulation time t (s)"), viser.uplot.Axis())

            def snaps(fill):
                return snap_series(fill)

            cursor = (snap_series("black", "replay time"),) if self.replay else ()
            xs = (x,) if self.replay else ()

            self.plot_s = g.add_uplot(
                (x, x, x, x, *xs),
                (
                    viser.uplot.Series(label="t (s)"),
                    viser.uplot.Series(label="S (physical)", stroke="green", width=2),
                    viser.uplot.Series(label="S*", stroke="gray", width=1, dash=(6, 4)),
                    snaps("magenta"),
                    *cursor,
                ),
                title="Stability S (dashed: S*; dots: snaps)",
                aspect=2.0,
                scales=sc,
                axes=ax,
                padding=PLOT_PADDING,
            )
            self.plot_e = g.add_uplot(
                (x, x, x, x, *xs),
                self._error_series("mm"),
                title="Tip error (mm)",
                aspect=2.0,
                scales=sc,
                axes=ax,
                padding=PLOT_PADDING,
            )
            self._error_unit = "mm"
            self.plot_c = g.add_uplot(
                (x, x, x, *xs),
                (
                    viser.uplot.Series(label="t (s)"),
                    viser.uplot.Series(label="σ_C (mm/N)", stroke="purple", width=2),
                    snaps("magenta"),
                    *cursor,
                ),
                title="Compliance σ_C (mm/N, log scale)",  # no room for more: the tab is 365 px wide
                aspect=2.0,
                scales={**sc, "y": viser.uplot.Scale(distr=3, log=10)},
                axes=(ax[0], viser.uplot.Axis(ticks={"size": 4, "stroke": "#c8c8c8"})),  # short minor ticks
                padding=PLOT_PADDING,
            )
            self.md_plots = g.add_markdown("")
        with tabs.add_tab("Maps", viser.Icon.GRID_DOTS):
            g.add_markdown(
                "S and σ_C over the relative tip angles θ_2 (up) and θ_3 (right) at the current r (Fig. 5). "
                "Red line: the stability boundary (S = 0); white dashed: S = S*; red dot: the robot; white: its trail."
            )
            blank = np.full((FIG_PX[1], FIG_PX[0], 3), 255, np.uint8)
            self.dd_pair = g.add_dropdown(
                "Map pair", ("θ_2 × θ_3",), hint="the two relative angles on the axes; the others held at the robot's"
            )
            z = np.zeros(1, np.float32)
            deg_axis = (viser.uplot.Axis(label="θ_2 (deg)"), viser.uplot.Axis())
            marker = viser.uplot.Series(
                label="robot", stroke="red", width=0, auto=False, points={"show": True, "size": 9, "fill": "red"}
            )
            self.plot_curve_s = g.add_uplot(
                (z, z, z),
                (viser.uplot.Series(label="θ_2 (deg)"), viser.uplot.Series(label="S", stroke="green", width=2), marker),
                title="S over θ_2 (two tubes)",
                aspect=2.0,
                axes=deg_axis,
                visible=False,
            )
            self.plot_curve_c = g.add_uplot(
                (z, z, z),
                (
                    viser.uplot.Series(label="θ_2 (deg)"),
                    viser.uplot.Series(label="σ_C (mm/N)", stroke="purple", width=2),
                    marker,
                ),
                title="σ_C over θ_2 (mm/N, log; stable part)",
                aspect=2.0,
                axes=deg_axis,
                scales={"y": viser.uplot.Scale(distr=3, log=10)},
                visible=False,
            )
            self.img_s = g.add_image(blank, label="S (truncated to 0…1)", format="jpeg")
            self.img_c = g.add_image(blank, label="σ_C (log scale, stable region)", format="jpeg")
            self.md_maps = g.add_markdown("computing…")
            self.workspace = None if getattr(self.session, "replay", False) else WorkspaceView(g, s, self._notify)
        with tabs.add_tab("Tubes", viser.Icon.TOOLS):
            g.add_markdown(
                "The robot as a tube file (TOML, innermost tube first, units in the keys; `--tubes` and "
                "`PUT /api/robot` take the same). **Check** validates it and tells whether the set can snap in its "
                "joint range; **Apply** restarts the robot at home with it, in a new session log."
            )
            self.txt_tubes = g.add_text("Tube file", self._tube_text(snap.preset), multiline=True)
            self.btn_check = g.add_button("Check", icon=viser.Icon.CHECKLIST)
            self.btn_apply = g.add_button("Apply (restart at home, new log)", icon=viser.Icon.PLAYER_PLAY)
            self.md_tubes = g.add_markdown("")
            self.html_tubes = g.add_html(self._tube_download(self.txt_tubes.value))
        with tabs.add_tab("Export", viser.Icon.DOWNLOAD):
            self.md_log = g.add_markdown("")
            self.html_export = g.add_html(self._export_html())
        self._wire_gui()

    def _wire_gui(self) -> None:
        s = self.session

        def guarded(fn):
            def cb(event: viser.GuiEvent) -> None:
                if self._syncing and event.client is None:  # our own sync from the render thread, not a user
                    return
                self.events.append(
                    (time.perf_counter(), getattr(event.target, "label", "?"), getattr(event.target, "value", None))
                )
                try:
                    fn(event)
                except (ValueError, TimeoutError) as exc:
                    self._notify(event.client, "Refused", str(exc), "red")

            return cb

        rev = {v: k for k, v in COMPLIANCE_LABELS.items()}
        self.cb_aware.on_update(guarded(lambda e: s.set_mode(stability_aware=bool(self.cb_aware.value), wait=False)))
        self.dd_comp.on_update(guarded(lambda e: s.set_mode(compliance=rev[self.dd_comp.value], wait=False)))
        rev_p = {v: k for k, v in PRIORITY_LABELS.items()}
        self.dd_priority.on_update(guarded(lambda e: s.set_mode(priority=rev_p[self.dd_priority.value], wait=False)))
        self.num_thr.on_update(guarded(lambda e: s.set_mode(threshold=float(self.num_thr.value), wait=False)))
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

        self.btn_view.on_click(lambda e: self.scene.frame(e.client))

        def check(e):
            self.md_tubes.content = "checking …"
            text = self.txt_tubes.value
            self.html_tubes.content = self._tube_download(text)
            try:
                tubes, limits = tubefile.parse(text, "toml", "the tube file")
            except ValueError as exc:
                self.md_tubes.content = f"**Refused:** {html.escape(str(exc))}"
                raise
            if tubes.n < 2:
                self.md_tubes.content = f"**Valid**, {tubes.n} tube: one tube cannot snap."
                return
            try:
                verdict = s.check_tubes(tubes, limits).summary()
            except Busy as exc:
                self.md_tubes.content = f"**Busy:** {html.escape(str(exc))}; try again in {exc.retry_after} s"
                return
            self.md_tubes.content = f"**Valid**, {tubes.n} tubes. " + verdict

        def apply(e):
            text = self.txt_tubes.value
            self.html_tubes.content = self._tube_download(text)
            try:
                name = s.apply_robot(text, wait=False)
            except ValueError as exc:
                self.md_tubes.content = f"**Refused:** {html.escape(str(exc))}"
                raise
            self.md_tubes.content = f"applied: **{html.escape(name)}**, at home, in a new session log"

        self.btn_check.on_click(guarded(check))
        self.btn_apply.on_click(guarded(apply))
        self.txt_tubes.on_update(
            lambda e: setattr(self.html_tubes, "content", self._tube_download(self.txt_tubes.value))
        )
        if self.replay:

            async def seek(event: viser.GuiEvent) -> None:
                # On the event loop, right after viser stored the client's value: a threaded callback could read the
                # slider after the render thread had put the replay time back on it, and lose what was typed.
                value = float(event.target.value)
                self.events.append((time.perf_counter(), "Time (s)", value))
                s.seek(value)  # finite and in range: client_guard.ClientGuard refuses any other slider value

            self.sl_time.on_update(seek)
            self.btn_play_replay.on_click(guarded(lambda e: s.set_playing(not s.playing)))
            self.dd_speed.on_update(guarded(lambda e: s.set_speed(float(self.dd_speed.value.rstrip("×")))))

        def ellipsoid(e):
            self.scene.ellipsoid_force = float(self.num_force.value) if self.cb_ellipsoid.value else 0.0

        self.cb_ellipsoid.on_update(guarded(ellipsoid))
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
            self._notify(e.client, "Scene placed", f"{scene.name}: {len(scene.mesh.faces)} faces", "green")

        self.up_scene.on_upload(guarded(upload))
        self.btn_scene_off.on_click(guarded(lambda e: s.set_scene(None)))
        self.num_force.on_update(guarded(ellipsoid))

    # ------------------------------------------------------------------ static parts
    @staticmethod
    def _legend_html(snap) -> str:
        """The tube colours with each tube's parameters (the paper's Table 3/4 numbering, innermost first)."""
        tubes = presets.get(snap.preset).tubes
        rows = []
        for i, t in enumerate(tubes):
            c = hex_colour(TUBE_COLOURS[i % len(TUBE_COLOURS)])
            where = "inner" if i == 0 else ("outer" if i == len(tubes) - 1 else "middle")
            rows.append(
                f'<span style="display:inline-block;width:0.9em;height:0.9em;background:{c};border-radius:2px;'
                f'vertical-align:middle"></span> tube {i + 1} ({where}): OD {t.outer_diameter * 1e3:.2f} mm, '
                f"L {t.length * 1e3:.0f} mm, κ {t.curvature:.1f} /m"
            )
        return (
            f'<div style="font-size:0.8em;line-height:1.5">{html.escape(snap.preset)} robot · '
            "dark stripe: the side each tube's precurvature bends it toward (its rotation)<br>"
            + "<br>".join(rows)
            + "</div>"
        )

    @staticmethod
    def _tube_text(preset: str) -> str:
        return tubefile.dumps(presets.get(preset), presets.limits(preset))

    @staticmethod
    def _tube_download(text: str) -> str:
        """A link that downloads the text in the editor as a .toml file (no server round trip)."""
        data = base64.b64encode(text.encode("utf-8")).decode()
        return (
            f'<a download="tubes.toml" href="data:application/toml;base64,{data}" style="color:#228be6">'
            "Download this tube file (tubes.toml)</a>"
        )

    def _export_html(self) -> str:
        if self.api_port is None:
            return "<div>Exports are served by the API (ctr-teleop serve).</div>"
        links = [
            ("log.parquet", "Parquet (compact, columnar: pyarrow, installed here; pandas or polars if you have them)"),
            ("log.csv", "CSV (metadata lines, header, a row per step)"),
            ("log.json", "JSON (columnar)"),
            ("log.mcap", "MCAP (Foxglove, ROS 2 tools)"),
            ("events.json", "events (commands applied or refused, snaps, re-syncs, presets)"),
        ]
        items = "".join(
            f'<li><a href="#" data-ctr-api="api/{path}" style="color:#228be6">Download {path}</a> — {what}</li>'
            for path, what in links
        )
        return f'<ul style="padding-left:1.2em;line-height:1.8">{items}</ul>'

    def _error_series(self, unit: str):
        return (
            viser.uplot.Series(label="t (s)"),
            viser.uplot.Series(label=f"model ({unit})", stroke="blue", width=2),
            viser.uplot.Series(label=f"physical ({unit})", stroke="red", width=2),
            snap_series("magenta"),
        ) + ((snap_series("black", "replay time"),) if self.replay else ())

    def _refused(self, client_id, label: str, why: str, value) -> None:
        """A value the guard refused: tell the client who typed it, and record it in the events log."""
        shown = value if isinstance(value, int | float | str | bool) else repr(value)
        self.session.refused(f"viewer field {label!r}", why, value=shown)
        client = self.server.get_clients().get(client_id)
        if client is not None:
            self._notify(client, "Refused", f"{label} = {shown}: {why}; the value in force is kept", "red")

    def _notify(self, client, title, body, color) -> None:
        targets = [client] if client is not None else list(self.server.get_clients().values())
        for c in targets:
            c.add_notification(title, body, auto_close_seconds=6.0, color=color)

    # ------------------------------------------------------------------ rendering
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        self.heatmaps.stop()
        self.server.stop()

    def _render_loop(self) -> None:
        period = 1.0 / RENDER_HZ
        next_t = time.perf_counter()
        last_maps = 0.0
        while not self._stop.is_set():
            snap = self.session.snapshot()
            try:
                self.render(snap)
                now = time.perf_counter()
                if now - last_maps >= 1.0 / HEATMAP_HZ:
                    self._render_maps(snap)
                    if self.workspace is not None:
                        self.workspace.update(snap)
                    last_maps = now
            except Exception as exc:  # never let a drawing problem stop the view; its traceback once
                if isinstance(exc, RuntimeError) and "deque mutated" in str(exc):
                    # viser sets an asyncio.Event from this thread (_async_message_buffer.push), a race with its
                    # event loop now and then: the message is buffered and goes out with the next frame's
                    self.render_races += 1
                else:
                    said = repr(exc) in self._render_errors
                    self._render_errors.add(repr(exc))
                    print(f"ctr-teleop: render error: {exc!r}" + ("" if said else "\n" + traceback.format_exc()))
            next_t += period
            self._stop.wait(max(0.0, next_t - time.perf_counter()))
            if time.perf_counter() - next_t > 1.0:
                next_t = time.perf_counter()

    def render(self, snap) -> None:
        """Draw one Snapshot: the scene, then the GUI's readouts and plots."""
        if self.scene.draw(snap):
            self._trail.clear()
            self.legend.content = self._legend_html(snap)
            self.txt_tubes.value = self._tube_text(snap.preset)  # a new robot: the editor shows it
        self._sync_gui(snap)
        if self.replay:
            self._sync_replay()
        else:
            self._add_history(snap)
        if self.frames_rendered % PLOT_EVERY == 0 and not self.cb_freeze.value:
            self._draw_plots()
        self._render_readouts(snap)

    def _add_history(self, snap) -> None:
        self.history.add(
            snap.time_s,
            snap.stability_physical,
            snap.threshold,
            snap.error_model,
            snap.error_physical,
            snap.sigma_c,
        )
        for ev in snap.snaps:
            self.history.add_snap(
                (snap.preset, ev.time), ev.time, ev.stability_after, snap.error_physical, snap.sigma_c
            )

    def _sync_replay(self) -> None:
        """The timeline follows the replay time; the play button says what a click does."""
        s = self.session
        self._syncing = True
        try:
            t = round(s.time_now(), 3)
            # only when the replay time moved: a slider the user has just moved is theirs until its seek lands
            if t != self._synced.get("replay_t") and abs(self.sl_time.value - t) > 1e-3:
                self.sl_time.value = t
            self._synced["replay_t"] = t
            label = "Pause the replay" if s.playing else "Play the replay"
            if self.btn_play_replay.label != label:
                self.btn_play_replay.label = label
        finally:
            self._syncing = False

    def _render_readouts(self, snap) -> None:
        if self.frames_rendered % 3 == 0:
            if self.md_kernels.visible:
                self.md_kernels.content = self._kernels_text()
                self.md_kernels.visible = self.session.kernels.status != "ready"
            self.readout.content = self._readout(snap)
            problems = "  \n".join(f"⚠ **{p}**" for p in snap.problems)
            if problems != self.md_problems.content or self.md_problems.visible != bool(problems):
                self.md_problems.content = problems
                self.md_problems.visible = bool(problems)
            self.md_log.content = (
                f"Session log: `{snap.log_path}` · {snap.log_rows} steps · {self.session.log.events_recorded} "
                "events; one log for the whole session (presets included), written as it runs."
            )
        self.frames_rendered += 1

    def _draw_plots(self) -> None:
        v = self.history.view(WINDOWS[self.dd_window.value])
        t = v["t"]
        if len(t) == 0:
            return
        unit, k = length_unit(float(np.nanmax(np.abs(np.r_[v["e_model"], v["e_physical"]]))))
        if unit != self._error_unit:
            self._error_unit = unit
            self.plot_e.series = self._error_series(unit)
            self.plot_e.title = f"Tip error ({unit})"
        f4 = np.float32  # display precision, half the bytes to every tab

        def cursor(values, ok):  # replay: a marker on the curve at the replay time (NaN elsewhere)
            if not self.replay:
                return ()
            out = np.full(len(values), np.nan)
            idx = np.flatnonzero(ok)
            if len(idx):
                j = idx[int(np.argmin(np.abs(t[idx] - self.session.time_now())))]
                out[j] = values[j]
            return (out,)

        ok = np.isfinite(v["S"]) & np.isfinite(v["e_model"]) & np.isfinite(v["e_physical"])
        self.plot_s.data = tuple(a[ok].astype(f4) for a in (t, v["S"], v["S*"], v["snap_S"], *cursor(v["S"], ok)))
        e_p = v["e_physical"] * k
        self.plot_e.data = tuple(
            a[ok].astype(f4) for a in (t, v["e_model"] * k, e_p, v["snap_e"] * k, *cursor(e_p, ok))
        )
        ok = np.isfinite(v["sigma_c"]) & (v["sigma_c"] > 0)  # a log scale: inf at a snap is left out
        sig = v["sigma_c"] * 1e3
        self.plot_c.data = tuple(a[ok].astype(f4) for a in (t, sig, v["snap_sigma"] * 1e3, *cursor(sig, ok)))
        span = f"{t[0]:.1f}–{t[-1]:.1f} s" if len(t) else "—"
        self.md_plots.content = (
            f"simulation time {span} · {self.history.n} samples kept (the whole session) · "
            f"{len(self.history.snaps)} snap(s)"
        )

    def _kernels_text(self) -> str:
        status = self.session.kernels.status
        return "" if status == "ready" else status

    def _sync_gui(self, snap) -> None:
        """Show state changed elsewhere (API, other tabs) without re-triggering the callbacks.

        A handle is set only when the snapshot's value *changed* since the last sync: comparing handle and snapshot
        instead would undo a click whose command the control thread has not applied yet.
        """
        values = {
            "aware": snap.stability_aware,
            "resync": snap.auto_resync,
            "comp": COMPLIANCE_LABELS[snap.compliance],
            "priority": PRIORITY_LABELS[snap.priority],
            "thr": snap.threshold,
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
            "preset": self.dd_preset,
            "rate": self.dd_rate,
            **{f"gain:{k}": h for k, h in self.num_gains.items()},
        }
        self._syncing = True
        try:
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
        finally:
            self._syncing = False

    def _readout(self, snap) -> str:
        """The state line by line (HTML): the S line coloured by the same cue as the tip (scene.cue_colour)."""
        st = self.session.loop_stats()["step_time_ms"]
        esc = html.escape
        mode = ("stability-aware" if snap.stability_aware else "stability-unaware") + (
            f", compliance {COMPLIANCE_LABELS[snap.compliance]}" if snap.compliance != "off" else ""
        )
        traj = snap.trajectory or ("held at home (Reset)" if snap.held else "free teleoperation")
        thr = snap.threshold

        def s_part(label: str, S: float) -> str:
            """One robot's S, in the colour of its own cue, with its words (the model and the physical robot
            differ after an unaware snap: each says which it is)."""
            colour = cue_colour(S, thr)
            if colour == CUE_DANGER:
                cue = " <b>below S* or at 0: instability</b>" if S < thr or S <= 0 else ""
            elif colour == CUE_NEAR:
                cue = " <b>near " + ("0: may snap" if S < CUE_MARGIN else "S*") + "</b>"
            else:
                cue = ""
            return f'<span style="color:{hex_colour(colour)}">● {label} S = {S:.3f}{cue}</span>'

        lines = [
            f"t = {snap.time_s:.2f} s · {esc(traj)} · {mode}{' · <b>paused</b>' if snap.paused else ''}",
            f"{s_part('model', snap.stability)} · {s_part('physical', snap.stability_physical)} (S* = {thr:g})",
            f"σ_C = {snap.sigma_c * 1e3:.1f} mm/N",
            f"error: model {snap.error_model * 1e3:.3f} mm · physical {snap.error_physical * 1e3:.3f} mm",
            "tip: " + ", ".join(f"{v * 1e3:.3f}" for v in snap.tip_physical) + " mm",
            f"snaps: {len(snap.snaps)} · loop {snap.loop_rate_hz:.0f} Hz · step "
            f"{st.get('p50', float('nan')):.2f} ms (p99 {st.get('p99', float('nan')):.2f})",
        ]
        if snap.last_error:
            lines.append(f"<b>{esc(snap.last_error)}</b>")
        if not snap.reachable and snap.held_by:
            lines.append(
                f"<b>held {snap.out_of_reach * 1e3:.2f} mm short of the target</b> by {esc(snap.held_by)}: it may be "
                "reachable another way (Home drives back)"
            )
        elif not snap.reachable:
            lines.append(f"<b>target out of reach</b>: settled {snap.out_of_reach * 1e3:.2f} mm from it")
        if snap.snapping:
            lines.append("<b>snapping</b> (the robot is in transit)")
        c = self.session.clearance.latest
        if self.session.clearance.scene is not None and c is not None:
            name = esc(self.session.clearance.scene.name)
            if c.contact:
                lines.append(f'<b style="color:#dc1e1e">contact with {name}</b>: {-c.clearance_m * 1e3:.2f} mm deep')
            else:
                lines.append(f"clearance to {name}: {c.clearance_m * 1e3:.2f} mm")
        if snap.tip_force is not None:
            f = snap.tip_force
            where = "tip load" if snap.load_at == 0 else f"load {snap.load_at * 1e3:g} mm from the tip"
            what = f"{where} {np.linalg.norm(f):.3f} N ({', '.join(f'{v:.3f}' for v in f)})"
            if not snap.load_ok:
                lines.append(
                    f"{what}: <b>no equilibrium near the robot under this load</b> (it would snap); drawn unloaded"
                )
            elif snap.load_deflection is not None:
                lines.append(
                    f"{what}: tip deflection {np.linalg.norm(snap.load_deflection) * 1e3:.2f} mm · linear C_f·f "
                    f"{np.linalg.norm(snap.load_linear) * 1e3:.2f} mm (ghost: the unloaded model)"
                )
        return '<div style="font-size:0.85em;line-height:1.5">' + "<br>".join(lines) + "</div>"

    @staticmethod
    def _pairs(n: int) -> list[str]:
        return [f"θ_{j} × θ_{k}" for j in range(2, n + 1) for k in range(j + 1, n + 1)]

    def _map_layout(self, n: int) -> None:
        """Show what a robot of n tubes has: the θ_2 curve (2 tubes), the map (3), the map of a chosen pair (more)."""
        self._map_n = n
        self._trail.clear()
        self.dd_pair.options = tuple(self._pairs(n)) if n > 3 else ("θ_2 × θ_3",)
        self.dd_pair.value = self.dd_pair.options[0]
        self.dd_pair.visible = n > 3
        for h in (self.plot_curve_s, self.plot_curve_c):
            h.visible = n == 2
        for h in (self.img_s, self.img_c):
            h.visible = n >= 3

    def _render_maps(self, snap) -> None:
        n = snap.n
        if n != self._map_n:
            self._map_layout(n)
        if n == 2:
            pair = (2,)
        else:
            j, k = (int(t.split("_")[1]) for t in self.dd_pair.value.split(" × ")) if n > 3 else (2, 3)
            pair = (j, k)
        q = snap.q_physical
        self.heatmaps.request(presets.get(snap.preset), q[n:], snap.threshold, pair, wrap(q[1:n] - q[0]))
        th = axis_angles(q, pair)
        if self._trail and len(self._trail[-1]) != len(th) or getattr(self, "_trail_pair", None) != pair:
            self._trail.clear()
            self._trail_pair = pair
        self._trail.append(th)
        m = self.heatmaps.map
        if m is None or m.pair != pair or len(m.r) != n:
            return  # the map of this robot and pair is on its way
        where = np.round(np.degrees(th), 0).tolist()
        key = (self.heatmaps.version, len(self._trail), tuple(np.round(np.degrees(th), 1)))
        if key == self._maps_drawn:  # nothing new to draw: no image to encode and send
            return
        self._maps_drawn = key
        if len(pair) == 1:
            deg = np.degrees(m.theta2).astype(np.float32)
            mark = np.full(len(deg), np.nan, np.float32)
            mark[int(np.argmin(np.abs(m.theta2 - th[0])))] = 1.0
            S = m.stability[:, 0]
            sig = np.where(m.stable[:, 0], m.sigma_c[:, 0] * 1e3, np.nan)
            self.plot_curve_s.data = (deg, S.astype(np.float32), mark * np.float32(np.nanmax(S)))
            ok = np.isfinite(sig)
            self.plot_curve_c.data = (deg[ok], sig[ok].astype(np.float32), (mark * np.float32(np.nanmax(sig)))[ok])
        else:
            imgs = self.heatmaps.images(q, list(self._trail))
            if imgs is None:
                return
            self.img_s.image, self.img_c.image = imgs
        held = [f"θ_{k} = {np.degrees(wrap(q[k - 1] - q[0])):.0f}°" for k in range(2, n + 1) if k not in pair]
        self.md_maps.content = (
            f"map at r = {np.round(m.r * 1e3, 1).tolist()} mm · {m.stable.mean() * 100:.0f} % stable · robot at "
            f"{', '.join(f'θ_{k}' for k in pair)} = {where}°" + (f" · held: {', '.join(held)}" if held else "")
        )


PLOT_PADDING = (12, 24, 0, 0)  # px: top, right, bottom, left (the top tick's label is not cut by the title)


def make_server(host: str, port: int, api_port: int | None) -> viser.ViserServer:
    """The viser server of the 3D view, serving our page (static/viewer-extras.js) on ``host:port``."""
    with serving_extras({"api_port": api_port, "step_mm": KEY_STEP_MM}):
        return viser.ViserServer(host=host, port=port, label="ctr-teleop", verbose=False)


def snap_series(fill: str, label: str = "snap"):
    """Markers only (NaN between them); left out of the autoscale, which NaN would break."""
    return viser.uplot.Series(
        label=label, stroke=fill, width=0, auto=False, points={"show": True, "size": 9, "fill": fill, "space": 0}
    )


def hex_colour(rgb) -> str:
    return "#" + "".join(f"{int(c):02x}" for c in rgb)
