"""The Maps tab's workspace: the current robot's (R, z) classes (ctr_core/workspace.py) with the tip on them, and
"Go there", which drives the tip to a chosen cell through the stability-aware controller.

The classes are computed in the background, in the server's work pool (app/live/control/pool.py), on a coarse grid
(:data:`LIVE`), when the operator asks (**Compute the workspace**: a few seconds of a core, which the start of a
session should not spend unasked, and which would hold up the Fig. 5 maps behind it), and again for a new robot or
S* once asked; the image (cells drawn with numpy, R right, z up) is redrawn when the tip changes cell.  "Go there"
takes the connected cell nearest to the asked (R, z), and sets the target to its witness's tip turned about z to
the robot's present azimuth (the workspace is the same at every azimuth), with instability avoidance on.

**Show it in the 3D view** stands the same classes in the scene, in the vertical half-plane through the tip (the
unreachable cells transparent): a click on a cell there is a "Go there" to that cell (the click's ray meets the
plane at (R, z)).
"""

from __future__ import annotations

import math
import threading

import numpy as np

LIVE = {"angles": 24, "lengths": 6, "cell_mm": 3.0}
MAX_TUBES = 3  # four tubes on the live grid would be 18 million configurations, minutes of the work pool
PX = 6  # pixels per cell
PLANE = "/workspace"  # the half-plane's scene node: the only one that takes clicks (app/live/view/client_guard.py)
COLOURS = {  # RGB: not reachable, only unstably, stable not connected, connected
    0: (255, 255, 255),
    1: (224, 96, 96),
    2: (240, 176, 64),
    3: (74, 127, 208),
}


def compute(tubes, limits, threshold: float) -> dict:
    """The live workspace (module-level: it runs in a pool worker): the classes and each cell's witness tip (R, z)
    [m]."""
    from ctr_core import workspace as W

    grid = W.grid_for(tubes, limits, LIVE["angles"], LIVE["lengths"])
    out = W.solve_block(tubes, grid.r_combos(), grid.thetas, threshold)
    ws = W.classify(
        grid, *(out[k] for k in ("S", "sigma_c", "R", "z", "ok")), threshold, LIVE["cell_mm"] * 1e-3, tubes=tubes
    )
    cls = np.where(ws.connected, 3, np.where(ws.stable, 2, np.where(ws.reachable, 1, 0))).astype(np.uint8)
    return {"classes": cls, "cell": ws.cell, "z0": ws.z0, "tips": ws.witness_Rz, "threshold": threshold,
            "connected_mm2": ws.area("connected") * 1e6}  # fmt: skip


def image(classes: np.ndarray, cell: float, z0: float, tip=None) -> np.ndarray:
    """(H, W, 3) uint8: the cells (R right, z up), the tip's cell marked by a black square with a white rim."""
    rgb = np.zeros(classes.shape + (3,), np.uint8)
    for k, c in COLOURS.items():
        rgb[classes == k] = c
    img = np.repeat(np.repeat(rgb.transpose(1, 0, 2)[::-1], PX, axis=0), PX, axis=1)
    if tip is not None:
        R, z = math.hypot(tip[0], tip[1]), tip[2]
        i, j = int(R / cell), int((z - z0) / cell)
        if 0 <= i < classes.shape[0] and 0 <= j < classes.shape[1]:
            y = (classes.shape[1] - 1 - j) * PX
            x = i * PX
            img[max(y - 3, 0) : y + PX + 3, max(x - 3, 0) : x + PX + 3] = 255
            img[max(y - 1, 0) : y + PX + 1, max(x - 1, 0) : x + PX + 1] = 0
    return img


class WorkspaceView:
    """The workspace part of the Maps tab: an image, R and z fields, a Go there button, a line of text."""

    def __init__(self, gui, session, notify, scene=None):
        """``scene``: the viser scene the half-plane is shown in (None: no such option, a replay)."""
        self.session = session
        self._notify = notify
        self.scene = scene
        self.plane = None  # the half-plane's image in the 3D view, while shown
        self._plane_key = None  # what it shows: (tip cell, data, azimuth in whole degrees)
        self.plane_phi = 0.0  # [rad] the azimuth it is drawn at (a click's ray meets this plane)
        self._lock = threading.Lock()
        self.data: dict | None = None
        self._key = None  # (preset, S*) of the data or of the computation on its way
        self._future = None
        self._drawn = None
        gui.add_markdown(
            "**Workspace** in the (R, z) half-plane (`ctr-teleop workspace`, on a coarse grid): blue, reached "
            "from home through S ≥ S*; amber, stable but not joined to home; red, only in unstable "
            "configurations. Black square: the tip."
        )
        blank = np.full((PX * 10, PX * 10, 3), 255, np.uint8)
        self.img = gui.add_image(blank, label="workspace (R right, z up)", format="png")
        self.btn_compute = gui.add_button("Compute the workspace", hint="a few seconds in the background")
        self.num_R = gui.add_number("Go to R (mm)", 20.0, min=0.0, max=500.0, step=1.0)
        self.num_z = gui.add_number("Go to z (mm)", 60.0, min=-500.0, max=1000.0, step=1.0)
        self.btn_go = gui.add_button("Go there (stability-aware)", hint="the connected cell nearest to (R, z)")
        self.cb_scene = gui.add_checkbox(
            "Show it in the 3D view",
            False,
            hint="in the vertical half-plane through the tip; click a blue cell there to go there",
            visible=scene is not None,
        )
        self.md = gui.add_markdown("")
        self.asked = False  # computed only once the operator asks (then kept up to date)
        self.btn_compute.on_click(lambda e: self.ask())
        self.btn_go.on_click(lambda e: self._go(e.client))

    def ask(self) -> None:
        """What the Compute button does: compute now, and again for a new robot or S*."""
        self.asked = True
        self._key = None
        self.md.content = "computing the workspace…"

    def update(self, snap) -> None:
        """From the render thread: start a computation for a new robot or S*, draw when something changed."""
        from ctr_core import presets

        if not self.asked:
            return
        key = (snap.preset, round(float(snap.threshold), 6))
        if snap.n > MAX_TUBES:
            if self._key != key:
                self._key, self.data, self._drawn = key, None, None
                self.md.content = f"The workspace view covers robots of two and three tubes; this one has {snap.n}."
            return
        with self._lock:
            if key != self._key and (self._future is None or self._future.done()):
                self._key = key
                pool = getattr(self.session, "pool", None)
                args = (presets.get(snap.preset), presets.limits(snap.preset), float(snap.threshold))
                if pool is None:
                    self.data = compute(*args)
                else:
                    try:
                        self._future = pool.submit("the workspace", compute, *args)
                    except Exception:  # a busy pool: try again with the next frame
                        self._key = None
                        return
            if self._future is not None and self._future.done():
                fut, self._future = self._future, None
                try:
                    self.data = fut.result()
                except Exception as exc:
                    self.md.content = f"the workspace could not be computed: {exc}"
                    return
        d = self.data
        if d is None:
            return
        tip = snap.tip_physical
        cell = (int(math.hypot(tip[0], tip[1]) / d["cell"]), int((tip[2] - d["z0"]) / d["cell"]), id(d))
        self._draw_plane(d, tip, cell)
        if cell == self._drawn:
            return
        self._drawn = cell
        self.img.image = image(d["classes"], d["cell"], d["z0"], tip)
        R, z = math.hypot(tip[0], tip[1]) * 1e3, tip[2] * 1e3
        self.md.content = (
            f"tip at R = {R:.1f} mm, z = {z:.1f} mm · connected {d['connected_mm2']:.0f} mm² at S* = "
            f"{d['threshold']:g} · cells of {d['cell'] * 1e3:g} mm"
        )

    def _draw_plane(self, d: dict, tip, cell) -> None:
        """The classes in the vertical half-plane through the tip, in the 3D view (while the box is ticked)."""
        if self.scene is None or not self.cb_scene.value:
            if self.plane is not None:
                self.plane.remove()
                self.plane, self._plane_key = None, None
            return
        phi = _azimuth(tip)
        key = (cell, round(math.degrees(phi)))
        if key == self._plane_key:
            return
        self._plane_key, self.plane_phi = key, phi
        rgba = plane_image(d["classes"], d["cell"], d["z0"], tip)
        nR, nz = d["classes"].shape
        w, h = nR * d["cell"], nz * d["cell"]
        pose = dict(wxyz=plane_wxyz(phi), position=(w / 2 * math.cos(phi), w / 2 * math.sin(phi), d["z0"] + h / 2))
        if self.plane is None:
            self.plane = self.scene.add_image(PLANE, rgba, render_width=w, render_height=h, format="png", **pose)
            self.plane.on_click(self._clicked)
        else:
            self.plane.image = rgba
            self.plane.wxyz, self.plane.position = pose["wxyz"], pose["position"]

    def _clicked(self, event) -> None:
        """A click on the half-plane: "Go there" to the cell under it."""
        hit = plane_hit(np.asarray(event.ray_origin), np.asarray(event.ray_direction), self.plane_phi)
        if hit is None:
            return
        self.num_R.value, self.num_z.value = round(hit[0] * 1e3, 1), round(hit[1] * 1e3, 1)
        self._go(event.client)

    def target_for(self, R_mm: float, z_mm: float, azimuth: float) -> np.ndarray:
        """The target [m] for "Go there": the witness tip of the connected cell nearest to (R, z) [mm], turned
        about z to ``azimuth`` [rad].  ValueError when no workspace is computed yet or none is connected."""
        d = self.data
        if d is None:
            raise ValueError("the workspace is still being computed")
        ij = np.argwhere(d["classes"] == 3)
        if not len(ij):
            raise ValueError("no cell is connected to home at this S*")
        c = d["cell"]
        centres = np.c_[(ij[:, 0] + 0.5) * c, d["z0"] + (ij[:, 1] + 0.5) * c]
        k = int(np.argmin(np.hypot(centres[:, 0] - R_mm * 1e-3, centres[:, 1] - z_mm * 1e-3)))
        r, z = d["tips"][ij[k, 0], ij[k, 1]]
        return np.array([r * math.cos(azimuth), r * math.sin(azimuth), z])

    def _go(self, client) -> None:
        snap = self.session.snapshot()
        try:
            target = self.target_for(float(self.num_R.value), float(self.num_z.value), _azimuth(snap.tip_physical))
            self.session.set_mode(stability_aware=True, wait=False)
            self.session.set_target(target, wait=False)
        except ValueError as exc:
            self._notify(client, "Go there", str(exc), "red")


def plane_image(classes: np.ndarray, cell: float, z0: float, tip=None) -> np.ndarray:
    """(H, W, 4) uint8: :func:`image` with the unreachable cells transparent and the rest see-through, for the
    3D view."""
    rgb = image(classes, cell, z0, tip)
    alpha = np.where(np.all(rgb == COLOURS[0], axis=2), 0, 150).astype(np.uint8)
    alpha[np.all(rgb == 0, axis=2)] = 255  # the tip's mark
    return np.dstack([rgb, alpha])


def _plane_axes(phi: float) -> np.ndarray:
    """(3, 3): columns are the image's x (R outward), its y (image rows: z downward) and its normal, in the base
    frame (viser draws an image's rows along its frame's +y)."""
    x = np.array([math.cos(phi), math.sin(phi), 0.0])
    y = np.array([0.0, 0.0, -1.0])
    return np.column_stack([x, y, np.cross(x, y)])


def plane_wxyz(phi: float) -> tuple:
    """The half-plane's orientation at azimuth ``phi`` [rad] as a quaternion (w, x, y, z)."""
    m = _plane_axes(phi)
    w = math.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    if w > 1e-6:
        return (w, (m[2, 1] - m[1, 2]) / (4 * w), (m[0, 2] - m[2, 0]) / (4 * w), (m[1, 0] - m[0, 1]) / (4 * w))
    i = int(np.argmax(np.diag(m)))  # a half turn: the axis from the largest diagonal entry
    j, k = (i + 1) % 3, (i + 2) % 3
    v = [0.0, 0.0, 0.0]
    v[i] = math.sqrt(max(0.0, 1.0 + m[i, i] - m[j, j] - m[k, k])) / 2
    v[j] = (m[j, i] + m[i, j]) / (4 * v[i])
    v[k] = (m[k, i] + m[i, k]) / (4 * v[i])
    return (0.0, *v)


def plane_hit(origin: np.ndarray, direction: np.ndarray, phi: float):
    """(R, z) [m] where a click's ray meets the half-plane at azimuth ``phi``; None if it runs parallel or meets
    the plane behind the camera or on the other half (R < 0)."""
    n = _plane_axes(phi)[:, 2]
    denom = float(np.dot(direction, n))
    if abs(denom) < 1e-12:
        return None
    t = -float(np.dot(origin, n)) / denom
    if t <= 0:
        return None
    p = origin + t * direction
    R = float(np.dot(p, _plane_axes(phi)[:, 0]))
    return (R, float(p[2])) if R >= 0 else None


def _azimuth(p) -> float:
    return math.atan2(p[1], p[0]) if math.hypot(p[0], p[1]) > 1e-6 else 0.0
