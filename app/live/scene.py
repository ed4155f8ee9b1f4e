"""The 3D scene of the live view: the tubes (physical robot solid, model ghost), the target gizmo (the haptic
surrogate), the reach cue, the played path and the snap markers.  The GUI around it is viewer.py.

Drawn from Snapshots only; the gizmo's callback calls the Session's validated setter (which enqueues a command).
"""

from __future__ import annotations

import collections
import functools
import time

import numpy as np
import viser

from ctr_core import presets
from ctr_core.controller.priority import HOLD_LIMIT, HOLD_NAMES, HOLD_OPTIMUM, HOLD_STABILITY

from .meshes import RINGS, SIDES, tube_faces, tube_vertices

TUBE_COLOURS = [(235, 120, 60), (70, 150, 235), (120, 200, 110), (200, 120, 220), (230, 200, 80), (90, 200, 200)]
PLATE_HALF = 0.02  # m: the base plate is 40 mm square
FRAME_DISTANCE = 1.5  # camera distance in robot extents (the robot fills about half of the view)
FRAME_MIN = 0.04  # m: the smallest extent framed
GIZMO_SCALE = 0.3  # of the framed extent
REACH_EPISODE_S = 1.0  # an out-of-reach episode ends when the target has been reachable this long (or moved)
REACH_NEW_TARGET_M = 1e-3  # … or the target has moved this far since the notice
CUE_OK, CUE_NEAR, CUE_DANGER = (60, 170, 75), (245, 165, 0), (220, 30, 30)
CUE_MARGIN = 1.0  # S within this of S* (or of 0) is "near"
MARK_COLOUR = (25, 25, 30)
MARKS_EVERY = 3  # frames between updates of the stripes (10 Hz: new line geometry is costly to a software renderer)
MARK_LENGTH = 12e-3  # m: the rotation stripe at each tube's distal end
TARGET_OK = (230, 30, 30)  # the target ball; amber when the robot cannot reach it
TARGET_OUT = (250, 180, 0)
ARROW_M_PER_N = 0.02  # the load arrow: 20 mm per newton (50 g ≈ 0.49 N ≈ 10 mm)
ARROW_COLOUR = (200, 40, 160)
ELLIPSOID_N = 0.5  # N: the compliance ellipsoid's default force (the viewer's field; the MCAP file's)
SCENE_COLOUR = (190, 175, 160)
CONTACT_COLOUR = (225, 60, 60)
CLOSEST_COLOUR = (250, 160, 0)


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
        self._hold_noticed = 0  # the σ_C-tuning bound last announced (priority.HOLD_*)
        self._reach_back_at = None  # when the target became reachable again in an out-of-reach episode
        self._reach_target = None  # the target of the last out-of-reach notice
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
        self._cue_frames = 0
        self._ellipsoid = None
        self.ellipsoid_force = 0.0  # N; 0: not drawn (viewer.py's toggle sets it)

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

        # the tip load: an arrow from the tip along the force, and a handle at its head to drag it (viewer.py's
        # "Drag a force arrow" shows the handle)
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
            scale=0.5 * self.gizmo_scale(snap),
            line_width=2.0,
            disable_rotations=True,
            depth_test=False,
            opacity=0.8,
            visible=False,
        )
        self.load_dragging = False
        self._load_anchor = None  # the tip where the drag started: the force is (handle − anchor) / ARROW_M_PER_N

        @self.load_handle.on_update
        def _(event: viser.TransformControlsEvent) -> None:
            phase = getattr(event, "phase", "update")
            snap = self.session.snapshot()
            if phase == "start" or self._load_anchor is None:
                at = snap.tip_physical if snap.load_point is None else snap.load_point
                self._load_anchor = np.asarray(at, dtype=np.float64).copy()
            self.load_dragging = phase != "end"
            p = np.asarray(event.target.position, dtype=np.float64)
            f = (p - self._load_anchor) / ARROW_M_PER_N
            self.events.append((time.perf_counter(), f"load-{phase}", f.copy()))
            try:
                self.session.set_load(force=f, at_from_tip=snap.load_at, wait=False)
            except ValueError as exc:
                if phase != "update":
                    self._notify(event.client, "Load refused", str(exc), "red")
            if not self.load_dragging:
                self._load_anchor = None

        self._scene_mesh = None  # the scene mesh (anatomy, obstacles) and its drawn version
        self._scene_version = 0
        self._scene_contact = False
        self._closest = sc.add_line_segments(
            "/scene_closest", points=np.zeros((1, 2, 3), np.float32), colors=CLOSEST_COLOUR, thickness=3.0,
            thickness_units="screen", visible=False,
        )  # fmt: skip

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
            self._draw_tuning(snap)
            self._draw_cues(snap, radii)
            self._draw_load(snap)
            self._draw_scene()
            self._target_trail.append(snap.target.astype(np.float32))
            self._target_line.points = np.array(self._target_trail, dtype=np.float32)
            self._draw_snaps(snap)
        return rebuilt

    def _draw_cues(self, snap, radii) -> None:
        """The tip's S cue, a stripe on each tube showing its rotation, the compliance ellipsoid if asked for."""
        self._tip.position = tuple(snap.tip_physical)
        colour = cue_colour(snap.stability_physical, snap.threshold)
        if colour != self._tip_colour:
            self._tip.color = self._tip_colour = colour
        self._cue_frames += 1
        if snap.frames_physical is not None and (self._marks is None or self._cue_frames % MARKS_EVERY == 0):
            segs, cols = rotation_marks(
                snap.backbone_physical,
                snap.backbone_physical_s,
                snap.frames_physical,
                snap.psi_drawn if snap.psi_drawn is not None else snap.q_physical[: snap.n],
                snap.tube_ends,
                radii,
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

    def _draw_scene(self) -> None:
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

    def _draw_load(self, snap) -> None:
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

    def _draw_reach(self, snap) -> None:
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
                        f"{snap.out_of_reach * 1e3:.1f} mm short, held by {snap.held_by}; the target may be "
                        "reachable another way: Home drives back",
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

    def _draw_tuning(self, snap) -> None:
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


def cue_colour(S: float, threshold: float) -> tuple:
    """Green while S is well above S* and 0; amber within CUE_MARGIN of either; red below S* or at S <= 0."""
    if not np.isfinite(S) or S <= 0.0 or S < threshold:
        return CUE_DANGER
    if S < threshold + CUE_MARGIN or S < CUE_MARGIN:
        return CUE_NEAR
    return CUE_OK


def rotation_marks(points, s, frames, psi, ends, radii):
    """A stripe on each tube's surface over its last MARK_LENGTH, on the side its precurvature bends it toward,
    R(s)·(sin ψ_i, −cos ψ_i, 0) with ψ_i the tube's tip angle (docs/model.md §2.1): it turns as the tube turns.
    The stripe runs through the backbone's nodes there (their Bishop frames R(s) are exact; between nodes the
    frame turns with the curvature).  Returns (segments (M, 2, 3) [m], colours (M, 2, 3))."""
    segs, cols = [], []
    for i, (d, r) in enumerate(zip(ends, radii)):
        k = np.flatnonzero((s >= d - MARK_LENGTH - 1e-12) & (s <= d + 1e-12))
        if len(k) < 2:  # nodes sparser than the stripe: the two around the tube's end
            j = int(np.clip(np.searchsorted(s, d), 1, len(s) - 1))
            k = np.array([j - 1, j])
        side = frames[k] @ np.array([np.sin(psi[i]), -np.cos(psi[i]), 0.0])
        line = points[k] + 1.15 * r * side
        segs += [[line[j], line[j + 1]] for j in range(len(line) - 1)]
        cols += [[MARK_COLOUR, MARK_COLOUR]] * (len(line) - 1)
    return np.asarray(segs, np.float32), np.asarray(cols, np.uint8)


@functools.cache
def unit_sphere() -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3), faces (F, 3) int32) of a unit icosphere (trimesh, built once)."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=2)
    return np.asarray(sphere.vertices), np.asarray(sphere.faces, np.int32)


def ellipsoid_vertices(tip, compliance_f, force: float):
    """The tip displacements C_f·f for every force f of magnitude ``force`` [N] (an ellipsoid around the tip,
    to scale: its semi-axes are force·σ_k of C_f), on the vertices of :func:`unit_sphere`."""
    return (np.asarray(tip)[None, :] + force * unit_sphere()[0] @ np.asarray(compliance_f).T).astype(np.float32)


def load_arrow(tip, force) -> np.ndarray:
    """(3, 2, 3) float32 line segments [m]: the shaft from ``tip`` to tip + ARROW_M_PER_N · force, and two barbs at
    its head."""
    tip = np.asarray(tip, dtype=np.float64)
    v = np.asarray(force, dtype=np.float64) * ARROW_M_PER_N
    head = tip + v
    length = float(np.linalg.norm(v))
    if length == 0.0:
        return np.repeat(tip[None, None, :], 2, axis=1).repeat(3, axis=0).astype(np.float32)
    d = v / length
    side = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    barb = 0.25 * length
    segs = [(tip, head), (head, head - barb * (d + 0.5 * side)), (head, head - barb * (d - 0.5 * side))]
    return np.array(segs, dtype=np.float32)
