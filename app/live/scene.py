"""The 3D scene of the live view: the tubes (physical robot solid, model ghost), the target gizmo (the haptic
surrogate), the reach cue, the played path and the snap markers.  The GUI around it is viewer.py.

Drawn from Snapshots only; the gizmo's callback calls the Session's validated setter (which enqueues a command).
"""

from __future__ import annotations

import collections
import time

import numpy as np
import viser

from ctr_core import presets

from .meshes import RINGS, SIDES, tube_faces, tube_vertices

TUBE_COLOURS = [(235, 120, 60), (70, 150, 235), (120, 200, 110), (200, 120, 220), (230, 200, 80)]
TARGET_OK = (230, 30, 30)  # the target ball; amber when the robot cannot reach it
TARGET_OUT = (250, 180, 0)


class RobotScene:
    """The scene objects of one Session on a viser server; ``notify(client, title, body, colour)`` shows a
    notification, ``events`` records the operator's inputs (time, what, value)."""

    def __init__(self, server: viser.ViserServer, session, notify, events: collections.deque, light: bool = True):
        self.server = server
        self.session = session
        self._notify = notify
        self.events = events
        self.dragging = False
        self._drag_noticed = False
        self._reach_noticed = False
        self._faces = tube_faces()
        self._n_snaps_drawn = 0
        self._snap_handles: list = []
        self._snaps_preset = None
        self._preset_drawn = None
        self._target_trail = collections.deque(maxlen=120)
        self._build(light)

    def _build(self, light: bool) -> None:
        sc = self.server.scene
        sc.set_up_direction("+z")
        if light:  # no environment map: it stalls software WebGL for ~10 s
            sc.configure_environment_map(None)
            sc.configure_default_lights(enabled=True, cast_shadow=False)
            sc.add_light_ambient("/light/ambient", intensity=0.6)
        pos, look = self.camera_for(self.session.snapshot().preset)
        self.server.initial_camera.position = pos
        self.server.initial_camera.look_at = look
        sc.add_box(
            "/plate",
            color=(150, 150, 160),
            dimensions=(0.04, 0.04, 0.002),
            position=(0, 0, -0.001),
            cast_shadow=False,
            receive_shadow=False,
        )
        sc.add_frame("/base", axes_length=0.01, axes_radius=0.0004)
        snap = self.session.snapshot()
        self.gizmo = sc.add_transform_controls(
            "/target", scale=0.025, disable_rotations=True, depth_test=False, position=tuple(snap.target)
        )
        self._target_ball = sc.add_icosphere(
            "/target/ball", radius=0.0015, color=TARGET_OK, cast_shadow=False, receive_shadow=False
        )

        @self.gizmo.on_update
        def _(event: viser.TransformControlsEvent) -> None:
            phase = getattr(event, "phase", "update")
            if phase == "start" or not self.dragging:
                self._drag_noticed = False  # a new drag: it may give one notice
            self.dragging = phase != "end"
            p = np.asarray(event.target.position, dtype=np.float64)
            self.events.append((time.perf_counter(), f"gizmo-{phase}", p.copy()))
            try:
                self.session.set_target(p, wait=False)
            except ValueError as exc:
                if not self._drag_noticed:  # one drag, at most one notice
                    self._drag_noticed = True
                    self._notify(event.client, "Target refused", str(exc), "red")

        self._target_ball_colour = TARGET_OK
        self._reach_marker = sc.add_icosphere(
            "/reach", radius=0.0012, color=(250, 180, 0), cast_shadow=False, receive_shadow=False, visible=False
        )
        self._tube_handles: list = []
        self._ghost_handles: list = []
        self._path = sc.add_spline_catmull_rom(
            "/path",
            points=np.zeros((2, 3)),
            color=(200, 60, 60),
            thickness=1.5,
            thickness_units="screen",
            visible=False,
        )
        self._target_line = sc.add_point_cloud(
            "/target_trail",
            points=np.zeros((1, 3), np.float32),
            colors=(230, 60, 60),
            point_size=0.0006,
            point_shape="circle",
            precision="float32",
        )

    @staticmethod
    def camera_for(preset: str):
        """A view that frames the preset's workspace (its total exposed-length travel)."""
        reach = float(sum(presets.limits(preset).r_max))
        return (0.7 * reach, -0.7 * reach, 0.7 * reach), (0.0, 0.0, 0.3 * reach)

    def rebuild_tubes(self, snap) -> None:
        if self._preset_drawn is not None:  # a new preset: frame it in every open view
            pos, look = self.camera_for(snap.preset)
            self.server.initial_camera.position, self.server.initial_camera.look_at = pos, look
            for client in self.server.get_clients().values():
                client.camera.position, client.camera.look_at = pos, look
        for h in self._tube_handles + self._ghost_handles:
            h.remove()
        sc = self.server.scene
        empty = np.zeros((RINGS * SIDES, 3), np.float32)
        self._tube_handles = [
            sc.add_mesh_simple(
                f"/robot/tube{i + 1}",
                vertices=empty,
                faces=self._faces,
                color=TUBE_COLOURS[i % len(TUBE_COLOURS)],
                cast_shadow=False,
                receive_shadow=False,
            )
            for i in range(snap.n)
        ]
        self._ghost_handles = [
            sc.add_mesh_simple(
                f"/model/tube{i + 1}",
                vertices=empty,
                faces=self._faces,
                color=TUBE_COLOURS[i % len(TUBE_COLOURS)],
                opacity=0.3,
                cast_shadow=False,
                receive_shadow=False,
                visible=False,
            )
            for i in range(snap.n)
        ]
        self._preset_drawn = snap.preset

    def draw(self, snap) -> bool:
        """Draw one Snapshot (in one atomic update); returns True when the robot was rebuilt (a new preset)."""
        rebuilt = snap.preset != self._preset_drawn
        if rebuilt:
            self.rebuild_tubes(snap)
        radii = snap.outer_diameters / 2
        with self.server.atomic():
            for i, h in enumerate(self._tube_handles):
                h.vertices = tube_vertices(
                    snap.backbone_physical, snap.backbone_physical_s, snap.tube_ends[i], radii[i]
                )
            ghost = snap.backbone_model is not None
            for i, h in enumerate(self._ghost_handles):
                if ghost:
                    h.vertices = tube_vertices(snap.backbone_model, snap.backbone_model_s, snap.tube_ends[i], radii[i])
                if h.visible != ghost:
                    h.visible = ghost
            if not self.dragging and np.linalg.norm(np.asarray(self.gizmo.position) - snap.target) > 1e-6:
                self.gizmo.position = tuple(snap.target)
            self._draw_reach(snap)
            self._target_trail.append(snap.target.astype(np.float32))
            self._target_line.points = np.array(self._target_trail, dtype=np.float32)
            self._draw_snaps(snap)
        return rebuilt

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
                self._notify(
                    None,
                    "Out of reach",
                    f"the robot cannot get closer than "
                    f"{snap.out_of_reach * 1e3:.1f} mm to this target; amber marker: where it got",
                    "yellow",
                )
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
