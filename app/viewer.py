"""The viser 3D view and GUI of a Session.

GUI callbacks and the gizmo only call the Session's validated setters (which enqueue commands); a render thread
reads Snapshots at ``RENDER_HZ`` and updates meshes, readouts, plots and heatmaps.  Lengths are shown in mm and
angles in degrees; everything passed to the Session is SI.
"""

from __future__ import annotations

import collections
import threading
import time

import numpy as np
import viser

from ctr_core import presets
from ctr_core.maps import wrap

from .heatmaps import RESOLUTION, UPSCALE, Heatmaps
from .meshes import RINGS, SIDES, tube_faces, tube_vertices
from .session import GAIN_NAMES, Session

RENDER_HZ = 30.0
PLOT_SECONDS = 10.0
HEATMAP_HZ = 4.0
TUBE_COLOURS = [(235, 120, 60), (70, 150, 235), (120, 200, 110), (200, 120, 220), (230, 200, 80)]
GAIN_LABELS = {"a0": "α_0 tracking", "aD": "α_D damping", "bT": "b_T transl. damping", "bR": "b_R rot. damping",
               "aJ": "α_J joint limits", "aS": "α_S stability", "aC": "|α_C| compliance", "kC": "k_C compliance"}
COMPLIANCE_LABELS = {"off": "off", "max": "maximise", "min": "minimise"}
TRAJECTORIES = ("torus (eq. 21)", "regulation (hold a point)")
TARGET_OK = (230, 30, 30)  # the target ball; amber when the robot cannot reach it
TARGET_OUT = (250, 180, 0)


class Viewer:
    """Scene + GUI for one Session on a viser server bound to ``host:port`` (port 0 → a free port)."""

    def __init__(self, session: Session, host: str = "127.0.0.1", port: int = 8080, *, light: bool = True):
        self.session = session
        self.server = viser.ViserServer(host=host, port=port, label="ctr-teleop", verbose=False)
        self.port = self.server.get_port()
        self.heatmaps = Heatmaps()
        self.events = collections.deque(maxlen=200)  # (time, what) of GUI/gizmo inputs, for tests and the bench
        self._dragging = False
        self._drag_noticed = False
        self._reach_noticed = False
        self._syncing = False
        self._synced: dict = {}
        self._stop = threading.Event()
        self._faces = tube_faces()
        self._n_snaps_drawn = 0
        self._snap_handles: list = []
        self._snaps_preset = None
        self._preset_drawn = None
        self._hist = collections.deque(maxlen=int(PLOT_SECONDS * RENDER_HZ))
        self._trail = collections.deque(maxlen=int(2 * HEATMAP_HZ * 4))
        self._target_trail = collections.deque(maxlen=120)
        self.frames_rendered = 0
        self._build_scene(light)
        self._build_gui()
        self._thread = threading.Thread(target=self._render_loop, name="ctr-render", daemon=True)

    # ------------------------------------------------------------------ scene
    def _build_scene(self, light: bool) -> None:
        sc = self.server.scene
        sc.set_up_direction("+z")
        if light:  # no environment map: it stalls software WebGL for ~10 s (viser-notes §2b)
            sc.configure_environment_map(None)
            sc.configure_default_lights(enabled=True, cast_shadow=False)
            sc.add_light_ambient("/light/ambient", intensity=0.6)
        pos, look = self._camera_for(self.session.snapshot().preset)
        self.server.initial_camera.position = pos
        self.server.initial_camera.look_at = look
        sc.add_box("/plate", color=(150, 150, 160), dimensions=(0.04, 0.04, 0.002), position=(0, 0, -0.001),
                   cast_shadow=False, receive_shadow=False)
        sc.add_frame("/base", axes_length=0.01, axes_radius=0.0004)
        snap = self.session.snapshot()
        self.gizmo = sc.add_transform_controls("/target", scale=0.025, disable_rotations=True, depth_test=False,
                                               position=tuple(snap.target))
        self._target_ball = sc.add_icosphere("/target/ball", radius=0.0015, color=TARGET_OK, cast_shadow=False,
                                             receive_shadow=False)

        @self.gizmo.on_update
        def _(event: viser.TransformControlsEvent) -> None:
            phase = getattr(event, "phase", "update")
            if phase == "start" or not self._dragging:
                self._drag_noticed = False  # a new drag: it may give one notice
            self._dragging = phase != "end"
            p = np.asarray(event.target.position, dtype=np.float64)
            self.events.append((time.perf_counter(), f"gizmo-{phase}", p.copy()))
            try:
                self.session.set_target(p, wait=False)
            except ValueError as exc:
                if not self._drag_noticed:  # one drag, at most one notice
                    self._drag_noticed = True
                    self._notify(event.client, "Target refused", str(exc), "red")
        self._target_ball_colour = TARGET_OK
        self._reach_marker = sc.add_icosphere("/reach", radius=0.0012, color=(250, 180, 0), cast_shadow=False,
                                              receive_shadow=False, visible=False)
        self._tube_handles: list = []
        self._ghost_handles: list = []
        self._path = sc.add_spline_catmull_rom("/path", points=np.zeros((2, 3)), color=(200, 60, 60),
                                               thickness=1.5, thickness_units="screen", visible=False)
        self._target_line = sc.add_point_cloud("/target_trail", points=np.zeros((1, 3), np.float32),
                                               colors=(230, 60, 60), point_size=0.0006, point_shape="circle",
                                               precision="float32")

    @staticmethod
    def _camera_for(preset: str):
        """A view that frames the preset's workspace (its total exposed-length travel)."""
        reach = float(sum(presets.limits(preset).r_max))
        return (0.7 * reach, -0.7 * reach, 0.7 * reach), (0.0, 0.0, 0.3 * reach)

    def _rebuild_tubes(self, snap) -> None:
        if self._preset_drawn is not None:  # a new preset: frame it in every open view
            pos, look = self._camera_for(snap.preset)
            self.server.initial_camera.position, self.server.initial_camera.look_at = pos, look
            for client in self.server.get_clients().values():
                client.camera.position, client.camera.look_at = pos, look
        for h in self._tube_handles + self._ghost_handles:
            h.remove()
        sc = self.server.scene
        empty = np.zeros((RINGS * SIDES, 3), np.float32)
        self._tube_handles = [sc.add_mesh_simple(f"/robot/tube{i + 1}", vertices=empty, faces=self._faces,
                                                 color=TUBE_COLOURS[i % len(TUBE_COLOURS)], cast_shadow=False,
                                                 receive_shadow=False) for i in range(snap.n)]
        self._ghost_handles = [sc.add_mesh_simple(f"/model/tube{i + 1}", vertices=empty, faces=self._faces,
                                                  color=TUBE_COLOURS[i % len(TUBE_COLOURS)], opacity=0.3,
                                                  cast_shadow=False, receive_shadow=False, visible=False)
                               for i in range(snap.n)]
        self._preset_drawn = snap.preset

    # ------------------------------------------------------------------ GUI
    def _build_gui(self) -> None:
        g = self.server.gui
        s = self.session
        snap = s.snapshot()
        g.configure_theme(control_width="large")
        g.add_markdown("**ctr-teleop** — drag the gizmo's arrows to move the tip target (red ball)")
        tabs = g.add_tab_group()
        with tabs.add_tab("Control", viser.Icon.ADJUSTMENTS):
            self.readout = g.add_markdown("…")
            with g.add_folder("Modes"):
                self.cb_aware = g.add_checkbox("Stability-aware", snap.stability_aware,
                                               hint="instability avoidance objective (eqs 15–16)")
                self.dd_comp = g.add_dropdown("Compliance mode", tuple(COMPLIANCE_LABELS.values()),
                                              initial_value=COMPLIANCE_LABELS[snap.compliance],
                                              hint="stiffness tuning (eqs 19–20): maximise or minimise σ_C")
                self.num_thr = g.add_number("Threshold S*", snap.threshold, min=-1.0, max=10.0, step=0.05)
            with g.add_folder("Robot"):
                self.dd_preset = g.add_dropdown("Preset", presets.names(), initial_value=snap.preset)
                self.btn_pause = g.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
                self.btn_home = g.add_button("Home", icon=viser.Icon.HOME, hint="drive the tip back to home")
                self.btn_reset = g.add_button("Reset", icon=viser.Icon.REFRESH,
                                              hint="put the robot at home and hold it there until the next command")
                self.btn_resync = g.add_button("Re-sync model to robot", icon=viser.Icon.REFRESH_DOT,
                                               hint="after a snap: the model takes the physical robot's state "
                                                    "(as tip sensing would), so tracking resumes")
                self.cb_resync = g.add_checkbox("Re-sync after each snap", snap.auto_resync)
            with g.add_folder("Trajectory"):
                self.dd_traj = g.add_dropdown("Trajectory", TRAJECTORIES, initial_value=TRAJECTORIES[0])
                self.vec_point = g.add_vector3("Regulation point (mm)", (1.0, 1.0, 55.0), step=0.5)
                self.num_dur = g.add_number("Duration (s)", 10.0, min=0.5, max=600.0, step=0.5)
                self.btn_play = g.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
                self.btn_stop = g.add_button("Stop (free teleoperation)", icon=viser.Icon.PLAYER_STOP)
            with g.add_folder("Gains (Table 1, SI)", expand_by_default=False):
                self.num_gains = {k: g.add_number(GAIN_LABELS[k], getattr(snap.gains, k), min=0.0, step=None)
                                  for k in GAIN_NAMES}
        with tabs.add_tab("Plots", viser.Icon.CHART_LINE):
            x = np.zeros(1)
            sc = {"x": viser.uplot.Scale(time=False, auto=True)}
            self.plot_s = g.add_uplot((x, x, x), (viser.uplot.Series(label="t (s)"),
                                                  viser.uplot.Series(label="S", stroke="green", width=2),
                                                  viser.uplot.Series(label="S*", stroke="gray", width=1)),
                                      title="Stability S", aspect=2.0, scales=sc)
            self.plot_e = g.add_uplot((x, x, x), (viser.uplot.Series(label="t (s)"),
                                                  viser.uplot.Series(label="model (mm)", stroke="blue", width=2),
                                                  viser.uplot.Series(label="physical (mm)", stroke="red", width=2)),
                                      title="Tip error (mm)", aspect=2.0, scales=sc)
            self.plot_c = g.add_uplot((x, x), (viser.uplot.Series(label="t (s)"),
                                               viser.uplot.Series(label="σ_C (mm/N)", stroke="purple", width=2)),
                                      title="Compliance σ_C (mm/N, log scale: it diverges at a snap)", aspect=2.0,
                                      scales={**sc, "y": viser.uplot.Scale(distr=3, log=10)})
        with tabs.add_tab("Maps", viser.Icon.GRID_DOTS):
            g.add_markdown("Relative tip angles θ_2 (up) and θ_3 (right), −180°…180°, at the current r. "
                           "Red: stability boundary; red dot: the robot; white: its trail.")
            blank = np.zeros((RESOLUTION * UPSCALE, RESOLUTION * UPSCALE, 3), np.uint8)
            self.img_s = g.add_image(blank, label="S (truncated to 0…1)", format="jpeg")
            self.img_c = g.add_image(blank, label="σ_C (log scale, stable region)", format="jpeg")
            self.md_maps = g.add_markdown("computing…")
        with tabs.add_tab("Export", viser.Icon.DOWNLOAD):
            self.md_log = g.add_markdown("")
            self.btn_csv = g.add_button("Download log.csv", icon=viser.Icon.DOWNLOAD)
            self.btn_json = g.add_button("Download log.json", icon=viser.Icon.DOWNLOAD)
        self._wire_gui()

    def _wire_gui(self) -> None:
        s = self.session

        def guarded(fn):
            def cb(event: viser.GuiEvent) -> None:
                if self._syncing and event.client is None:  # our own sync from the render thread, not a user
                    return
                self.events.append((time.perf_counter(), getattr(event.target, "label", "?"),
                                    getattr(event.target, "value", None)))
                try:
                    fn(event)
                except (ValueError, TimeoutError) as exc:
                    self._notify(event.client, "Refused", str(exc), "red")
            return cb

        rev = {v: k for k, v in COMPLIANCE_LABELS.items()}
        self.cb_aware.on_update(guarded(lambda e: s.set_mode(stability_aware=bool(self.cb_aware.value),
                                                             wait=False)))
        self.dd_comp.on_update(guarded(lambda e: s.set_mode(compliance=rev[self.dd_comp.value], wait=False)))
        self.num_thr.on_update(guarded(lambda e: s.set_mode(threshold=float(self.num_thr.value), wait=False)))
        self.dd_preset.on_update(guarded(lambda e: s.set_preset(self.dd_preset.value, wait=False)))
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

        def download(fmt):
            def fn(e):
                data = s.log.csv_bytes() if fmt == "csv" else s.log.json_bytes()
                e.client.send_file_download(f"ctr-teleop-{s.log.path.stem}.{fmt}", data, save_immediately=True)
            return fn
        self.btn_csv.on_click(guarded(download("csv")))
        self.btn_json.on_click(guarded(download("json")))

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
                    last_maps = now
            except Exception as exc:  # never let a drawing problem stop the view
                print(f"ctr-teleop: render error: {exc!r}")
            next_t += period
            self._stop.wait(max(0.0, next_t - time.perf_counter()))
            if time.perf_counter() - next_t > 1.0:
                next_t = time.perf_counter()

    def render(self, snap) -> None:
        """Draw one Snapshot: meshes (physical solid, model ghost when they differ), gizmo, snaps, GUI."""
        if snap.preset != self._preset_drawn:
            self._rebuild_tubes(snap)
            self._hist.clear()
            self._trail.clear()
        radii = snap.outer_diameters / 2
        with self.server.atomic():
            for i, h in enumerate(self._tube_handles):
                h.vertices = tube_vertices(snap.backbone_physical, snap.backbone_physical_s, snap.tube_ends[i],
                                           radii[i])
            ghost = snap.backbone_model is not None
            for i, h in enumerate(self._ghost_handles):
                if ghost:
                    h.vertices = tube_vertices(snap.backbone_model, snap.backbone_model_s, snap.tube_ends[i],
                                               radii[i])
                if h.visible != ghost:
                    h.visible = ghost
            if not self._dragging and np.linalg.norm(np.asarray(self.gizmo.position) - snap.target) > 1e-6:
                self.gizmo.position = tuple(snap.target)
            self._draw_reach(snap)
            self._target_trail.append(snap.target.astype(np.float32))
            self._target_line.points = np.array(self._target_trail, dtype=np.float32)
            self._draw_snaps(snap)
        self._sync_gui(snap)
        self._hist.append((snap.time_s, snap.stability, snap.threshold, snap.error_model * 1e3,
                           snap.error_physical * 1e3, snap.sigma_c * 1e3))
        if self.frames_rendered % 3 == 0:
            h = np.array(self._hist)
            self.plot_s.data = (h[:, 0], h[:, 1], h[:, 2])
            self.plot_e.data = (h[:, 0], h[:, 3], h[:, 4])
            self.plot_c.data = (h[:, 0], h[:, 5])
        if self.frames_rendered % 3 == 0:
            self.readout.content = self._readout(snap)
            self.md_log.content = (f"Session log: `{snap.log_path}` · {snap.log_rows} rows (one per control step), "
                                   "written to disk as the session runs.")
        self.frames_rendered += 1

    def _draw_reach(self, snap) -> None:
        """Target amber and a marker at the closest reach while the target is out of reach; one notice each time."""
        colour = TARGET_OK if snap.reachable else TARGET_OUT
        if colour != self._target_ball_colour:
            self._target_ball.color = colour
            self._target_ball_colour = colour
        if not snap.reachable:
            self._reach_marker.position = tuple(snap.tip_model)
            if not self._reach_noticed:
                self._reach_noticed = True
                self._notify(None, "Out of reach", f"the robot cannot get closer than "
                             f"{snap.out_of_reach * 1e3:.1f} mm to this target; amber marker: where it got", "yellow")
        else:
            self._reach_noticed = False
        if self._reach_marker.visible == snap.reachable:
            self._reach_marker.visible = not snap.reachable

    def _draw_snaps(self, snap) -> None:
        if len(snap.snaps) < self._n_snaps_drawn or snap.preset != self._snaps_preset:  # reset cleared them
            for h in self._snap_handles:
                h.remove()
            self._snap_handles = []
            self._n_snaps_drawn = 0
            self._snaps_preset = snap.preset
        for k in range(self._n_snaps_drawn, len(snap.snaps)):
            ev = snap.snaps[k]
            sc = self.server.scene
            self._snap_handles += [
                sc.add_icosphere(f"/snaps/{k}/before", radius=0.0012, color=(255, 170, 0),
                                 position=tuple(ev.tip_before), cast_shadow=False, receive_shadow=False),
                sc.add_icosphere(f"/snaps/{k}/after", radius=0.0012, color=(230, 0, 200),
                                 position=tuple(ev.tip_after), cast_shadow=False, receive_shadow=False),
                sc.add_line_segments(f"/snaps/{k}/jump", points=np.array([[ev.tip_before, ev.tip_after]]),
                                     colors=(255, 120, 0), thickness=2.0, thickness_units="screen")]
            self._notify(None, "Snap!", f"t = {ev.time:.2f} s: the robot snapped; its tip jumped "
                         f"{ev.tip_jump * 1e3:.1f} mm (orange → magenta)", "orange")
        self._n_snaps_drawn = len(snap.snaps)
        traj = snap.trajectory
        if traj == "torus" and not self._path.visible:
            tr = self.session.current_trajectory()
            if tr is not None:
                pts = np.array([tr(t) for t in np.linspace(0, tr.duration, 400)])
                self._path.remove()
                self._path = self.server.scene.add_spline_catmull_rom(
                    "/path", points=pts, color=(200, 60, 60), thickness=1.5, thickness_units="screen")
        elif traj != "torus" and self._path.visible:
            self._path.visible = False

    def _sync_gui(self, snap) -> None:
        """Show state changed elsewhere (API, other tabs) without re-triggering the callbacks.

        A handle is set only when the snapshot's value *changed* since the last sync: comparing handle and snapshot
        instead would undo a click whose command the control thread has not applied yet.
        """
        values = {"aware": snap.stability_aware, "resync": snap.auto_resync,
                  "comp": COMPLIANCE_LABELS[snap.compliance], "thr": snap.threshold,
                  "preset": snap.preset, **{f"gain:{k}": getattr(snap.gains, k) for k in GAIN_NAMES},
                  "pause": "Resume" if snap.paused else "Pause"}
        handles = {"aware": self.cb_aware, "resync": self.cb_resync, "comp": self.dd_comp, "thr": self.num_thr, "preset": self.dd_preset,
                   **{f"gain:{k}": h for k, h in self.num_gains.items()}}
        self._syncing = True
        try:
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
        st = self.session.loop_stats()["step_time_ms"]
        err = f" — **{snap.last_error}**" if snap.last_error else ""
        mode = ("stability-aware" if snap.stability_aware else "stability-unaware") + \
            (f", compliance {COMPLIANCE_LABELS[snap.compliance]}" if snap.compliance != "off" else "")
        traj = snap.trajectory or ("held at home (Reset)" if snap.held else "free teleoperation")
        if not snap.reachable:
            err += f"  \n**target out of reach**: settled {snap.out_of_reach * 1e3:.2f} mm from it"
        if snap.snapping:
            err += "  \n**snapping** (the robot is in transit)"
        return (f"t = {snap.time_s:.2f} s · {traj} · {mode}{' · **paused**' if snap.paused else ''}  \n"
                f"S = {snap.stability:.3f} (S* = {snap.threshold:g}) · physical S = {snap.stability_physical:.3f}  \n"
                f"σ_C = {snap.sigma_c * 1e3:.1f} mm/N  \n"
                f"error: model {snap.error_model * 1e3:.3f} mm · physical {snap.error_physical * 1e3:.3f} mm  \n"
                f"snaps: {len(snap.snaps)} · loop {snap.loop_rate_hz:.0f} Hz · step "
                f"{st.get('p50', float('nan')):.2f} ms (p99 {st.get('p99', float('nan')):.2f}){err}")

    def _render_maps(self, snap) -> None:
        if snap.n != 3:
            self.md_maps.content = "maps need three tubes"
            return
        tubes = presets.get(snap.preset)
        self.heatmaps.request(tubes, snap.q_physical[3:])
        self._trail.append(wrap(snap.q_physical[1:3] - snap.q_physical[0]))
        imgs = self.heatmaps.images(snap.q_physical, list(self._trail))
        if imgs is None:
            return
        self.img_s.image, self.img_c.image = imgs
        m = self.heatmaps.map
        self.md_maps.content = (f"map at r = {np.round(m.r * 1e3, 1).tolist()} mm · {m.stable.mean() * 100:.0f} % "
                                f"stable · robot at θ = "
                                f"{np.round(np.degrees(wrap(snap.q_physical[1:3] - snap.q_physical[0])), 0).tolist()}°")

