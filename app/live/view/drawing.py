"""The 3D view's colours and sizes, and the pure geometry it draws (no viser): the S cue's colour, the rotation
stripes, the compliance ellipsoid, the load arrow.  The Foxglove messages use the same (app/live/foxglove/)."""

from __future__ import annotations

import functools

import numpy as np

TUBE_COLOURS = [(235, 120, 60), (70, 150, 235), (120, 200, 110), (200, 120, 220), (230, 200, 80), (90, 200, 200)]
PLATE_HALF = 0.02  # m: the base plate is 40 mm square
FRAME_DISTANCE = 1.5  # camera distance in robot extents (the robot fills about half of the view)
FRAME_MIN = 0.04  # m: the smallest extent framed
GIZMO_SCALE = 0.3  # of the framed extent
# the gizmo's orientations: (the signs of its x, y, z arrows in the base frame, its wxyz): none, or a half turn
GIZMO_TURNS = (
    ((1.0, 1.0, 1.0), (1.0, 0.0, 0.0, 0.0)),
    ((-1.0, -1.0, 1.0), (0.0, 0.0, 0.0, 1.0)),  # about z
    ((-1.0, 1.0, -1.0), (0.0, 0.0, 1.0, 0.0)),  # about y
    ((1.0, -1.0, -1.0), (0.0, 1.0, 0.0, 0.0)),  # about x
)
GIZMO_TURN_MARGIN = 0.3  # a turn is taken only when it points the arrows this much better away from the tubes
REACH_EPISODE_S = 1.0  # an out-of-reach episode ends when the target has been reachable this long (or moved)
REACH_NEW_TARGET_M = 1e-3  # … or the target has moved this far since the notice
CUE_OK, CUE_NEAR, CUE_DANGER = (60, 170, 75), (245, 165, 0), (220, 30, 30)
CUE_MARGIN = 1.0  # S within this of S* (or of 0) is "near"
MARK_COLOUR = (25, 25, 30)
MARKS_EVERY = 3  # frames between updates of the stripes (10 Hz: new line geometry is costly to a software renderer)
# A change of the drawn robot below these is not sent: each scene update makes every open view render for a
# quarter second (viser's settle window), and a robot at rest still creeps in its null space (~3 um/s at home).
DRAW_TOL = 1e-5  # m (a hundredth of a millimetre: well under a pixel at any framing of the robot)
TURN_TOL = 1e-4  # rad, of the rotation stripes (0.1 um at a tube's surface)
MARK_LENGTH = 12e-3  # m: the rotation stripe at each tube's distal end
TARGET_OK = (230, 30, 30)  # the target ball; amber when the robot cannot reach it
TARGET_OUT = (250, 180, 0)
ARROW_M_PER_N = 0.02  # the load arrow: 20 mm per newton (50 g ≈ 0.49 N ≈ 10 mm)
ARROW_COLOUR = (200, 40, 160)
ELLIPSOID_N = 0.5  # N: the compliance ellipsoid's default force (the viewer's field; the MCAP file's)
SCENE_COLOUR = (190, 175, 160)
CONTACT_COLOUR = (225, 60, 60)
CLOSEST_COLOUR = (250, 160, 0)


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


def gizmo_turn_scores(tangent, view) -> np.ndarray:
    """(len(GIZMO_TURNS),) how clear of the tubes each orientation's arrows are, seen along ``view`` (camera to
    look-at, any length): minus, summed over the three arrows, how much each points along the tubes behind the
    tip (−``tangent``) on the screen, weighted by how long it looks there.  0 is best."""
    v = np.asarray(view, dtype=np.float64)
    v = v / np.linalg.norm(v)

    def on_screen(a):
        return a - np.dot(a, v) * v

    behind = on_screen(-np.asarray(tangent, dtype=np.float64))
    nb = np.linalg.norm(behind)
    if nb < 1e-12:  # the tubes run straight at the camera: no arrow lies along them
        return np.zeros(len(GIZMO_TURNS))
    behind /= nb
    out = []
    for signs, _ in GIZMO_TURNS:
        overlap = 0.0
        for k in range(3):
            a = on_screen(signs[k] * np.eye(3)[k])
            overlap += max(0.0, float(np.dot(a, behind)))  # |a| cos(angle): long arrows along the tubes weigh most
        out.append(-overlap)
    return np.asarray(out)


class LastSent:
    """What was last sent of one drawn thing (a tuple of arrays, each with its tolerance): :meth:`changed` says
    whether the new arrays differ from it by a tolerance or more anywhere (or in shape, or in being None), and
    remembers them when they do."""

    def __init__(self, *tols: float):
        self.tols, self.sent = tols, None

    def changed(self, *arrays) -> bool:
        new = tuple(None if a is None else np.array(a, dtype=np.float64) for a in arrays)
        if self.sent is not None and all(map(_near, new, self.sent, self.tols)):
            return False
        self.sent = new
        return True


def _near(a, b, tol: float) -> bool:
    if a is None or b is None:
        return a is b
    return a.shape == b.shape and float(np.max(np.abs(a - b), initial=0.0)) < tol
