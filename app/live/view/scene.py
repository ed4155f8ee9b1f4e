"""The 3D scene of the live view: the tubes (physical robot solid, model ghost), the target gizmo (the haptic
surrogate), the tip's S cue and rotation stripes, the compliance ellipsoid, the grid and ruler; what is drawn
over them (reach cue, load arrow, scene mesh, snaps, path) is in cues.py.  The GUI around it is viewer.py.

Drawn from Snapshots only; the gizmo's callback calls the Session's validated setter (which enqueues a command).
"""

from __future__ import annotations

import collections
import time

import numpy as np
import viser

from app.live.view.cues import LoadArrow, Notices, SceneMeshView, SnapMarks
from app.live.view.drawing import (
    CUE_OK,
    DRAW_TOL,
    FRAME_DISTANCE,
    FRAME_MIN,
    GIZMO_SCALE,
    GIZMO_TURN_MARGIN,
    GIZMO_TURNS,
    MARKS_EVERY,
    PLATE_HALF,
    TARGET_OK,
    TUBE_COLOURS,
    TURN_TOL,
    LastSent,
    cue_colour,
    ellipsoid_vertices,
    gizmo_turn_scores,
    rotation_marks,
    unit_sphere,
)
from app.live.view.follow import CameraFollow
from app.live.view.meshes import RINGS, SIDES, tube_faces, tube_vertices
from ctr_core import presets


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
        self._faces = tube_faces()
        self._preset_drawn = None
        self._sent_tubes = LastSent(DRAW_TOL, DRAW_TOL, DRAW_TOL, DRAW_TOL)  # backbone, model's, tube ends, radii
        self._target_trail = collections.deque(maxlen=120)
        self._build(light)

    def _build(self, light: bool) -> None:
        sc = self.server.scene
        sc.set_up_direction("+z")
        if light:  # no environment map: it stalls software WebGL for ~10 s
            sc.configure_environment_map(None)
            sc.configure_default_lights(enabled=True, cast_shadow=False)
            sc.add_light_ambient("/light/ambient", intensity=0.6)
        pos, look = self.framing(self.session.snapshot())
        self.server.initial_camera.position = pos
        self.server.initial_camera.look_at = look
        self._grid = None
        self._draw_grid(self.session.snapshot())
        sc.add_box(
            "/plate",
            color=(150, 150, 160),
            dimensions=(2 * PLATE_HALF, 2 * PLATE_HALF, 0.002),
            position=(0, 0, -0.001),
            cast_shadow=False,
            receive_shadow=False,
        )
        sc.add_frame("/base", axes_length=0.01, axes_radius=0.0004)
        snap = self.session.snapshot()
        self.gizmo = sc.add_transform_controls(
            "/target",
            scale=self.gizmo_scale(snap),
            line_width=2.0,
            disable_rotations=True,
            depth_test=False,
            opacity=0.8,
            position=tuple(snap.target),
        )
        self._target_ball = sc.add_icosphere(
            "/target/ball", radius=0.0007, color=TARGET_OK, cast_shadow=False, receive_shadow=False
        )
        # the tip, coloured by how close S is to S* and to 0 (cue_colour); drawn a little larger than the tubes
        self._tip = sc.add_icosphere("/tip", radius=0.0011, color=CUE_OK, cast_shadow=False, receive_shadow=False)
        self._tip_colour = CUE_OK
        self._marks = None  # rotation marks, one stripe per tube
        self._sent_marks = LastSent(TURN_TOL, DRAW_TOL)  # the tube rotations [rad] and backbone [m] they show
        self._cue_frames = 0
        self._ellipsoid = None
        self.ellipsoid_force = 0.0  # N; 0: not drawn (the Control tab's toggle sets it)
        self._gizmo_turn = 0  # which of GIZMO_TURNS the gizmo shows

        # async: viser awaits it in its event loop, in the order of the client's messages, right after it has set
        # the gizmo's pose from the message (a plain function runs later in viser's thread pool, where a drag's
        # end could run before its last update, or read a pose the render thread had put back meanwhile)
        @self.gizmo.on_update
        async def _(event: viser.TransformControlsEvent) -> None:
            phase = getattr(event, "phase", "update")
            p = np.asarray(event.target.position, dtype=np.float64)  # before `dragging` lets the view move it
            if phase == "start" or not self.dragging:
                self._drag_noticed = False  # a new drag: it may give one notice
            self.dragging = phase != "end"
            self.events.append((time.perf_counter(), f"gizmo-{phase}", p.copy()))
            try:
                self.session.set_target(p, wait=False)
            except ValueError as exc:
                if not self._drag_noticed:  # one drag, at most one notice
                    self._drag_noticed = True
                    self._notify(event.client, "Target refused", str(exc), "red")

        self.load = LoadArrow(sc, self.session, self._notify, self.events, self.gizmo_scale(snap))
        self.load_handle = self.load.load_handle
        self.scene_mesh = SceneMeshView(self.server, self.session)
        self.notices = Notices(sc, self._target_ball, self._notify)
        self._tube_handles: list = []
        self._ghost_handles: list = []
        self.snaps = SnapMarks(self.server, self.session, self._notify)
        # until the viewer hands it its guard's per-view drags: any drag of the gizmo or the load arrow
        self.follow = CameraFollow(self.server, lambda client_id: self.dragging or self.load.load_dragging)
        self._target_line = sc.add_point_cloud(
            "/target_trail",
            points=np.zeros((1, 3), np.float32),
            colors=(230, 60, 60),
            point_size=0.0006,
            point_shape="circle",
            precision="float32",
        )

    @staticmethod
    def framing(snap):
        """(camera position, look-at) [m] that frame the robot as it stands (with its target), from the front
        right and a little above, so that it fills about half of the view's height."""
        pts = np.vstack([snap.backbone_physical, snap.target[None, :], np.zeros((1, 3))])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre = (lo + hi) / 2
        extent = max(float(np.max(hi - lo)), FRAME_MIN)
        view = np.array([1.0, -1.3, 0.55])
        view /= np.linalg.norm(view)
        return tuple(centre + FRAME_DISTANCE * extent * view), tuple(centre)

    @classmethod
    def gizmo_scale(cls, snap) -> float:
        pts = np.vstack([snap.backbone_physical, np.zeros((1, 3))])
        return GIZMO_SCALE * max(float(np.max(pts.max(axis=0) - pts.min(axis=0))), FRAME_MIN)

    def frame(self, client=None) -> None:
        """Put the camera of ``client`` (None: every open view, and new ones) back on the framing."""
        pos, look = self.framing(self.session.snapshot())
        if client is None:
            self.server.initial_camera.position, self.server.initial_camera.look_at = pos, look
        for c in [client] if client is not None else self.server.get_clients().values():
            with c.atomic():
                c.camera.up_direction = (0.0, 0.0, 1.0)
                c.camera.position, c.camera.look_at = pos, look

    def _draw_grid(self, snap) -> None:
        """A millimetre grid in the plate's plane (1 mm cells and 10 mm lines; 5 and 50 mm for a long robot) and a
        ruler along z, sized to the preset's reach."""
        reach = float(sum(presets.limits(snap.preset).r_max))
        half = 10e-3 * np.ceil(max(0.35 * reach, 30e-3) / 10e-3)  # a grid beyond the robot's reach costs pixels
        sc = self.server.scene
        if self._grid is not None:
            for h in self._grid:
                h.remove()
        self._grid = [
            sc.add_grid(
                "/grid",
                width=2 * half,
                height=2 * half,
                cell_size=1e-3 if half <= 60e-3 else 5e-3,
                section_size=10e-3 if half <= 60e-3 else 50e-3,
                cell_color=(225, 225, 230),
                section_color=(170, 170, 180),
                position=(0.0, 0.0, -0.0021),
                shadow_opacity=0.0,
            )
        ]
        # a ruler up the plate's corner, ticks every 10 mm (labelled every 20 mm) to the robot's reach
        zmax = 10e-3 * np.ceil(max(reach, 30e-3) / 10e-3)
        c = np.array([PLATE_HALF, -PLATE_HALF, 0.0])
        ticks = np.arange(0.0, zmax + 1e-9, 10e-3)
        segs = [[c, c + [0, 0, zmax]]] + [[c + [0, 0, z], c + [-2e-3, 0, z]] for z in ticks]
        self._grid.append(
            sc.add_line_segments(
                "/ruler/line", points=np.array(segs), colors=(110, 110, 120), thickness=1.5, thickness_units="screen"
            )
        )
        for z in ticks[2::2]:
            self._grid.append(
                sc.add_label(
                    f"/ruler/z{z * 1e3:.0f}", f"{z * 1e3:.0f} mm", position=tuple(c + [0, 0, z]), anchor="center-left"
                )
            )
        for x in (-PLATE_HALF, 0.0, PLATE_HALF):
            self._grid.append(
                sc.add_label(
                    f"/ruler/x{x * 1e3:+.0f}",
                    f"x {x * 1e3:.0f} mm",
                    position=(x, -PLATE_HALF, 0.0),
                    anchor="top-center",
                )
            )

    def rebuild_tubes(self, snap) -> None:
        if self._preset_drawn is not None:  # a new preset: frame it in every open view
            self._draw_grid(snap)
            self.frame()
            self.gizmo.scale = self.gizmo_scale(snap)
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
        moved = self._sent_tubes.changed(snap.backbone_physical, snap.backbone_model, snap.tube_ends, radii)
        ghost = snap.backbone_model is not None
        with self.server.atomic():
            if moved or rebuilt:
                for i, h in enumerate(self._tube_handles):
                    h.vertices = tube_vertices(
                        snap.backbone_physical, snap.backbone_physical_s, snap.tube_ends[i], radii[i]
                    )
                for i, h in enumerate(self._ghost_handles if ghost else ()):
                    h.vertices = tube_vertices(snap.backbone_model, snap.backbone_model_s, snap.tube_ends[i], radii[i])
            for h in self._ghost_handles:
                if h.visible != ghost:
                    h.visible = ghost
            if not self.dragging and np.linalg.norm(np.asarray(self.gizmo.position) - snap.target) > 1e-6:
                self.gizmo.position = tuple(snap.target)
            if not self.dragging:
                self._orient_gizmo(snap)
            self.notices.reach(snap)
            self.notices.tuning(snap)
            self._draw_cues(snap, radii)
            self.load.draw(snap)
            self.scene_mesh.draw()
            self._target_trail.append(snap.target.astype(np.float32))
            self._target_line.points = np.array(self._target_trail, dtype=np.float32)
            self.snaps.draw(snap)
        return rebuilt

    def _orient_gizmo(self, snap) -> None:
        """Turn the gizmo (by a half turn about x, y or z, or none) so that, seen from the framing camera, its
        arrows point away from the tubes at the tip rather than along them (at home the x/y arrows of an unturned
        gizmo lie over the inner tube).  Dragging along an arrow still moves the target along that arrow; the turn
        changes only between drags, and only when it is clearly better (GIZMO_TURN_MARGIN)."""
        b = snap.backbone_physical
        if len(b) < 2:
            return
        cam = self.server.initial_camera
        view = np.asarray(cam.look_at, dtype=np.float64) - np.asarray(cam.position, dtype=np.float64)
        scores = gizmo_turn_scores(b[-1] - b[-2], view)
        best = int(np.argmax(scores))
        if best != self._gizmo_turn and scores[best] > scores[self._gizmo_turn] + GIZMO_TURN_MARGIN:
            self._gizmo_turn = best
            self.gizmo.wxyz = GIZMO_TURNS[best][1]

    def _draw_cues(self, snap, radii) -> None:
        """The tip's S cue, a stripe on each tube showing its rotation, the compliance ellipsoid if asked for."""
        self._tip.position = tuple(snap.tip_physical)
        colour = cue_colour(snap.stability_physical, snap.threshold)
        if colour != self._tip_colour:
            self._tip.color = self._tip_colour = colour
        self._cue_frames += 1
        psi = np.asarray(snap.psi_drawn if snap.psi_drawn is not None else snap.q_physical[: snap.n], np.float64)
        due = self._marks is None or self._cue_frames % MARKS_EVERY == 0
        if snap.frames_physical is not None and due and self._sent_marks.changed(psi, snap.backbone_physical):
            segs, cols = rotation_marks(
                snap.backbone_physical, snap.backbone_physical_s, snap.frames_physical, psi, snap.tube_ends, radii
            )
            if self._marks is None:
                self._marks = self.server.scene.add_line_segments(
                    "/robot/marks", points=segs, colors=cols, thickness=5.0, thickness_units="screen"
                )
            else:
                self._marks.points = segs
        show = self.ellipsoid_force > 0 and snap.compliance_f is not None
        if show:
            verts = ellipsoid_vertices(snap.tip_physical, snap.compliance_f, self.ellipsoid_force)
            if self._ellipsoid is None:
                self._ellipsoid = self.server.scene.add_mesh_simple(
                    "/compliance",
                    vertices=verts,
                    faces=unit_sphere()[1],
                    color=(150, 80, 200),
                    opacity=0.25,
                    cast_shadow=False,
                    receive_shadow=False,
                )
            else:
                self._ellipsoid.vertices = verts
        if self._ellipsoid is not None and self._ellipsoid.visible != show:
            self._ellipsoid.visible = show
