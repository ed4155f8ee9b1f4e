"""The viser GUI of a Session around its 3D scene (scene.py): a header, then one tab each (tabs/): Control,
Plots, Maps, Tubes, Export; in a replay, a Replay folder above them.

Callbacks and the gizmo only call the Session's validated setters (which enqueue commands); a render thread reads
Snapshots at ``RENDER_HZ`` and updates the scene, the readouts, the plots and the maps.  Lengths are shown in mm
and angles in degrees; everything passed to the Session is SI.
"""

from __future__ import annotations

import collections
import html
import threading
import time
import traceback

import viser

from app.live.api.access import Access
from app.live.control.session import Session
from app.live.view import viser_events
from app.live.view.client_guard import ClientGuard
from app.live.view.client_page import check_page_hosts, serving_extras
from app.live.view.drawing import TUBE_COLOURS
from app.live.view.heatmaps import Heatmaps
from app.live.view.scene import RobotScene
from app.live.view.tabs.common import Callbacks, hex_colour
from app.live.view.tabs.control import ControlTab
from app.live.view.tabs.export import ExportTab
from app.live.view.tabs.maps import HEATMAP_HZ, MapsTab
from app.live.view.tabs.plots import PlotsTab
from app.live.view.tabs.replay import ReplayPanel
from app.live.view.tabs.tubes import TubesTab
from app.live.view.workspace import PLANE
from ctr_core import presets

KEY_STEP_MM = 1.0  # one arrow-key press moves the target this much (Shift ×5, Alt ×0.2)
RENDER_HZ = 30.0
PLOT_EVERY = 6  # frames between plot updates (5 Hz; each one goes to every open tab)
READOUT_EVERY = 3  # frames between readout updates (10 Hz)
FOLLOW_EVERY = 6  # frames between the camera follow's looks at each view (5 Hz)


class Viewer:
    """The GUI (and, in .scene, the 3D scene) for one Session on a viser server bound to ``host:port`` (port 0 → a
    free port).  Its tabs: ``control``, ``plots``, ``maps``, ``tubes``, ``export`` (and ``replay_panel``)."""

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
        self.replay = getattr(session, "replay", False)  # a ReplaySession (replay/): a timeline, no live plots
        self.api_port = api_port
        self.server = server if server is not None else make_server(host, port, api_port, access)
        self.port = self.server.get_port()
        self.access = access if access is not None else Access(host, [self.port])
        self.heatmaps = Heatmaps(pool=getattr(session, "pool", None), kernels=getattr(session, "kernels", None))
        self._render_errors: set[str] = set()
        self.events = collections.deque(maxlen=200)  # (time, what) of GUI/gizmo inputs, for tests and the bench
        self.callbacks = Callbacks(self.events, self._notify)
        self._stop = threading.Event()
        self.frames_rendered = 0
        self.scene = RobotScene(self.server, session, self._notify, self.events, light)
        self.gizmo = self.scene.gizmo
        self._build_gui()
        self.guard = guard if guard is not None else ClientGuard(self.server, self.access, set()).install()
        self.guard.gizmos |= {self.gizmo.name, self.scene.load_handle.name}
        self.guard.clickables |= {PLANE}
        if not self.replay:
            self.guard.uploads |= {self.control.up_scene._impl.uuid}
        self.guard.on_refused = self._refused
        self.scene.follow.dragging = self.guard.dragging
        if self.replay:  # the plots hold the whole recording from the start; a marker follows the replay time
            from app.live.replay.session import history_rows

            for row in history_rows(session):
                self.plots.history.add(*row)
            for ev in session.snaps:
                self.plots.history.add_snap(ev.time, ev.time, ev.stability_after, float("nan"), float("nan"))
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
        self.btn_view.on_click(lambda e: self.scene.frame(e.client))
        self.legend = g.add_html(legend_html(snap))
        self.md_kernels = g.add_markdown(self._kernels_text(), visible=s.kernels.status != "ready")
        self.md_problems = g.add_markdown("", visible=False)  # what /api/health calls "degraded", and why
        self.replay_panel = ReplayPanel(g, s, self.callbacks) if self.replay else None
        tabs = g.add_tab_group()
        with tabs.add_tab("Control", viser.Icon.ADJUSTMENTS):
            self.control = ControlTab(g, s, snap, self.scene, self.callbacks, self._notify, self.replay)
        with tabs.add_tab("Plots", viser.Icon.CHART_LINE):
            self.plots = PlotsTab(g, s, self.replay)
        with tabs.add_tab("Maps", viser.Icon.GRID_DOTS):
            self.maps = MapsTab(g, s, self.heatmaps, self._notify, self.replay, self.server.scene)
        with tabs.add_tab("Tubes", viser.Icon.TOOLS):
            self.tubes = TubesTab(g, s, snap, self.callbacks)
        with tabs.add_tab("Export", viser.Icon.DOWNLOAD):
            self.export = ExportTab(g, s, self.api_port)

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

    def _kernels_text(self) -> str:
        status = self.session.kernels.status
        return "" if status == "ready" else status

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
                    self.maps.draw(snap)
                    if self.maps.workspace is not None:
                        self.maps.workspace.update(snap)
                    last_maps = now
            except Exception as exc:  # never let a drawing problem stop the view; its traceback once
                said = repr(exc) in self._render_errors
                self._render_errors.add(repr(exc))
                print(f"ctr-teleop: render error: {exc!r}" + ("" if said else "\n" + traceback.format_exc()))
            next_t += period
            self._stop.wait(max(0.0, next_t - time.perf_counter()))
            if time.perf_counter() - next_t > 1.0:
                next_t = time.perf_counter()

    def render(self, snap) -> None:
        """Draw one Snapshot: the scene, then the GUI's readouts and plots."""
        if self.scene.draw(snap):  # a new robot
            self.maps.new_robot()
            self.legend.content = legend_html(snap)
            self.tubes.new_robot(snap)
        self.control.sync(snap)
        if self.replay:
            self.replay_panel.sync()
        else:
            self.plots.add(snap)
        if self.frames_rendered % PLOT_EVERY == 0:
            self.plots.draw()
        if self.frames_rendered % READOUT_EVERY == 0:
            self._render_readouts(snap)
        if self.frames_rendered % FOLLOW_EVERY == 0:
            self.scene.follow.update(snap.tip_physical, snap.target)
        self.frames_rendered += 1

    def _render_readouts(self, snap) -> None:
        if self.md_kernels.visible:
            self.md_kernels.content = self._kernels_text()
            self.md_kernels.visible = self.session.kernels.status != "ready"
        self.control.draw_readout(snap)
        problems = "  \n".join(f"⚠ **{p}**" for p in snap.problems)
        if problems != self.md_problems.content or self.md_problems.visible != bool(problems):
            self.md_problems.content = problems
            self.md_problems.visible = bool(problems)
        self.export.draw(snap)


def legend_html(snap) -> str:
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


def make_server(host: str, port: int, api_port: int | None, access: Access | None = None) -> viser.ViserServer:
    """The viser server of the 3D view, serving our page (static/viewer-extras.js) on ``host:port``; with
    ``access``, only to the Host names it serves."""
    if access is not None and port:
        check_page_hosts(port, access)
    viser_events.install()  # its message buffers woken only in their event loop (app/live/view/viser_events.py)
    with serving_extras({"api_port": api_port, "step_mm": KEY_STEP_MM}):
        return viser.ViserServer(host=host, port=port, label="ctr-teleop", verbose=False)
