"""What the 3D scene draws over the robot (scene.py): the reach cue and the notices of out-of-reach targets and
σ_C-tuning bounds, the tip load's arrow and its handle, a scene mesh with its closest points, the snap markers
and the played path.  Each draws from a Snapshot, inside the scene's atomic update."""

from __future__ import annotations

import time

import numpy as np
import viser

from app.live.view.drawing import (
    ARROW_COLOUR,
    ARROW_M_PER_N,
    CLOSEST_COLOUR,
    CONTACT_COLOUR,
    REACH_EPISODE_S,
    REACH_NEW_TARGET_M,
    SCENE_COLOUR,
    TARGET_OK,
    TARGET_OUT,
    load_arrow,
)
from ctr_core.controller.priority import HOLD_LIMIT, HOLD_NAMES, HOLD_OPTIMUM, HOLD_STABILITY
from ctr_core.controller.reach import LED_BACK, NO_WAY_OUT


class Notices:
    """The target ball amber and a marker where the robot got while the target is out of reach, one notice per
    episode (or held short, when a trap holds it, not the reach); one notice per σ_C-tuning bound."""

    def __init__(self, sc, target_ball, notify):
        self._target_ball = target_ball
        self._notify = notify
        self._reach_noticed = False
        self._hold_noticed = 0  # the σ_C-tuning bound last announced (priority.HOLD_*)
        self._reach_back_at = None  # when the target became reachable again in an out-of-reach episode
        self._reach_target = None  # the target of the last out-of-reach notice
        self._target_ball_colour = TARGET_OK
        self._reach_marker = sc.add_icosphere(
            "/reach", radius=0.0012, color=(250, 180, 0), cast_shadow=False, receive_shadow=False, visible=False
        )

    def reach(self, snap) -> None:
        """Target amber and a marker at the closest reach while the target is out of reach; one notice each time."""
        colour = TARGET_OK if snap.reachable else TARGET_OUT
        if colour != self._target_ball_colour:
            self._target_ball.color = colour
            self._target_ball_colour = colour
        if not snap.reachable:
            self._reach_marker.position = tuple(snap.tip_model)
            self._reach_back_at = None
            moved = (
                self._reach_target is not None and np.linalg.norm(snap.target - self._reach_target) > REACH_NEW_TARGET_M
            )
            if not self._reach_noticed or moved:
                self._reach_noticed = True
                self._reach_target = np.array(snap.target, dtype=np.float64)
                if snap.held_by:  # a trap, not the robot's reach (ctr_core/controller/reach.py)
                    self._notify(
                        None,
                        "Held short of the target",
                        f"{snap.out_of_reach * 1e3:.1f} mm short, held by {snap.held_by}; "
                        + (
                            "the robot retries with finer steps, then plans a stable way out through home and "
                            "drives to the target again"
                            if snap.way_out_on and LED_BACK not in snap.held_by and NO_WAY_OUT not in snap.held_by
                            else "the target may be reachable another way"
                        ),
                        "yellow",
                    )
                else:
                    self._notify(
                        None,
                        "Out of reach",
                        f"the robot cannot get closer than "
                        f"{snap.out_of_reach * 1e3:.1f} mm to this target; amber marker: where it got",
                        "yellow",
                    )
        elif self._reach_noticed:  # the episode ends once the target has stayed reachable for REACH_EPISODE_S
            now = time.monotonic()
            if self._reach_back_at is None:
                self._reach_back_at = now
            elif now - self._reach_back_at >= REACH_EPISODE_S:
                self._reach_noticed = False
        if self._reach_marker.visible == snap.reachable:
            self._reach_marker.visible = not snap.reachable

    def tuning(self, snap) -> None:
        """One notice when σ_C tuning (priority: tracking first) stops at a bound, saying which."""
        hold = snap.compliance_hold if snap.compliance != "off" and snap.priority == "tracking" else 0
        if hold and hold != self._hold_noticed:
            word = "maximising" if snap.compliance == "max" else "minimising"
            self._notify(
                None,
                f"σ_C {word}: {HOLD_NAMES[hold]}",
                "the tip stays on the target; "
                + {
                    HOLD_LIMIT: "a tube is at its travel limit",
                    HOLD_STABILITY: "going further would take S closer to S* than instability avoidance allows",
                    HOLD_OPTIMUM: "no redundant motion changes σ_C at this target (move the target to go further)",
                }[hold],
                "blue",
            )
        self._hold_noticed = hold


class LoadArrow:
    """The tip load: an arrow from the tip along the force, and a handle at its head to drag it (the Control tab's
    "Drag a force arrow" shows the handle)."""

    def __init__(self, sc, session, notify, events, scale: float):
        self.session, self._notify, self.events = session, notify, events
        self._arrow = sc.add_line_segments(
            "/load/arrow",
            points=np.zeros((3, 2, 3), np.float32),
            colors=ARROW_COLOUR,
            thickness=5.0,
            thickness_units="screen",
            visible=False,
        )
        self.load_handle = sc.add_transform_controls(
            "/load/handle",
            scale=0.5 * scale,
            line_width=2.0,
            disable_rotations=True,
            depth_test=False,
            opacity=0.8,
            visible=False,
        )
        self.load_dragging = False
        self._load_anchor = None  # the tip where the drag started: the force is (handle − anchor) / ARROW_M_PER_N

        @self.load_handle.on_update
        async def _(event: viser.TransformControlsEvent) -> None:  # async: in order (scene.py's gizmo says why)
            phase = getattr(event, "phase", "update")
            p = np.asarray(event.target.position, dtype=np.float64)  # before `load_dragging` lets the view move it
            snap = self.session.snapshot()
            if phase == "start" or self._load_anchor is None:
                at = snap.tip_physical if snap.load_point is None else snap.load_point
                self._load_anchor = np.asarray(at, dtype=np.float64).copy()
            self.load_dragging = phase != "end"
            f = (p - self._load_anchor) / ARROW_M_PER_N
            self.events.append((time.perf_counter(), f"load-{phase}", f.copy()))
            try:
                self.session.set_load(force=f, at_from_tip=snap.load_at, wait=False)
            except ValueError as exc:
                if phase != "update":
                    self._notify(event.client, "Load refused", str(exc), "red")
            if not self.load_dragging:
                self._load_anchor = None

    def draw(self, snap) -> None:
        """The arrow of the tip load (from the loaded tip along the force, ARROW_M_PER_N to scale) and, when not
        being dragged, the handle at its head."""
        f = snap.tip_force
        show = f is not None
        at = snap.tip_physical if snap.load_point is None else snap.load_point
        if show:
            self._arrow.points = load_arrow(at, f)
        if self._arrow.visible != show:
            self._arrow.visible = show
        if not self.load_dragging and self.load_handle.visible:
            head = np.asarray(at) + (np.zeros(3) if f is None else f * ARROW_M_PER_N)
            if np.linalg.norm(np.asarray(self.load_handle.position) - head) > 1e-6:
                self.load_handle.position = tuple(head)


class SceneMeshView:
    """The scene mesh (anatomy, obstacles) as the Session's clearance monitor holds it, and the closest points."""

    def __init__(self, server, session):
        self.server, self.session = server, session
        sc = server.scene
        self._scene_mesh = None  # the scene mesh (anatomy, obstacles) and its drawn version
        self._scene_version = 0
        self._scene_contact = False
        self._closest = sc.add_line_segments(
            "/scene_closest", points=np.zeros((1, 2, 3), np.float32), colors=CLOSEST_COLOUR, thickness=3.0,
            thickness_units="screen", visible=False,
        )  # fmt: skip

    def draw(self) -> None:
        """The scene mesh (redrawn when it changes), red while in contact, and the closest points' segment."""
        mon = self.session.clearance
        if mon.version != self._scene_version:
            self._scene_version = mon.version
            if self._scene_mesh is not None:
                self._scene_mesh.remove()
                self._scene_mesh = None
            if mon.scene is not None:
                self._scene_mesh = self.server.scene.add_mesh_simple(
                    "/scene", vertices=mon.scene.vertices, faces=mon.scene.faces, color=SCENE_COLOUR, opacity=0.55,
                    cast_shadow=False, receive_shadow=False,
                )  # fmt: skip
                self._scene_contact = False
        c = mon.latest if mon.scene is not None else None
        show = c is not None
        if show:
            self._closest.points = np.array([[c.robot_point, c.mesh_point]], dtype=np.float32)
            if self._scene_mesh is not None and c.contact != self._scene_contact:
                self._scene_contact = c.contact
                self._scene_mesh.color = CONTACT_COLOUR if c.contact else SCENE_COLOUR
        if self._closest.visible != show:
            self._closest.visible = show


class SnapMarks:
    """Each snap's tip before (orange) and after (magenta) with the jump between, a notice for each; the torus's
    path while it plays."""

    def __init__(self, server, session, notify):
        self.server, self.session, self._notify = server, session, notify
        self._n_snaps_drawn = 0
        self._snap_handles: list = []
        self._snaps_preset = None
        sc = server.scene
        self._path = sc.add_spline_catmull_rom(
            "/path",
            points=np.zeros((2, 3)),
            color=(200, 60, 60),
            thickness=1.5,
            thickness_units="screen",
            visible=False,
        )

    def draw(self, snap) -> None:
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
                sc.add_icosphere(
                    f"/snaps/{k}/before",
                    radius=0.0012,
                    color=(255, 170, 0),
                    position=tuple(ev.tip_before),
                    cast_shadow=False,
                    receive_shadow=False,
                ),
                sc.add_icosphere(
                    f"/snaps/{k}/after",
                    radius=0.0012,
                    color=(230, 0, 200),
                    position=tuple(ev.tip_after),
                    cast_shadow=False,
                    receive_shadow=False,
                ),
                sc.add_line_segments(
                    f"/snaps/{k}/jump",
                    points=np.array([[ev.tip_before, ev.tip_after]]),
                    colors=(255, 120, 0),
                    thickness=2.0,
                    thickness_units="screen",
                ),
            ]
            self._notify(
                None,
                "Snap!",
                f"t = {ev.time:.2f} s: the robot snapped; its tip jumped {ev.tip_jump * 1e3:.1f} mm (orange → magenta)",
                "orange",
            )
        self._n_snaps_drawn = len(snap.snaps)
        traj = snap.trajectory
        if traj == "torus" and not self._path.visible:
            tr = self.session.current_trajectory()
            if tr is not None:
                pts = np.array([tr(t) for t in np.linspace(0, tr.duration, 400)])
                self._path.remove()
                self._path = self.server.scene.add_spline_catmull_rom(
                    "/path", points=pts, color=(200, 60, 60), thickness=1.5, thickness_units="screen"
                )
        elif traj != "torus" and self._path.visible:
            self._path.visible = False
