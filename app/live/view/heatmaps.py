"""Fig. 5-style heatmaps for the GUI: S and σ_C over the relative tip angles (θ_2, θ_3) at the robot's current r.

A background thread recomputes the maps (ctr_core.maps, compiled, GIL released) whenever r moved by more than
``R_TOL`` since the last map; drawing the current point and its trail on the cached image is cheap and done by
the caller at its own rate.
"""

from __future__ import annotations

import functools
import threading
import time

import numpy as np

from ctr_core.maps import relative_angle_map, wrap

R_TOL = 0.5e-3  # [m]
RESOLUTION = 48
MIN_PERIOD_S = 0.5  # at most two new maps per second
REL_TOL = np.radians(5.0)  # a tube held off the map's axes that turned this much: a new map


class Heatmaps:
    """Owns the latest maps and their base images (uint8 RGB, θ_2 up, θ_3 right, both −180° … 180°)."""

    def __init__(self, resolution: int = RESOLUTION, pool=None, kernels=None):
        """``pool``: the server's WorkPool (app/live/control/pool.py): the maps are computed there, off the control loop's
        interpreter, once ``kernels`` (app/live/control/kernels.py) has compiled them; without a pool, in this thread."""
        self.resolution = resolution
        self._pool = pool
        self._kernels = kernels
        self._lock = threading.Lock()
        self._want = None  # (tubes, r)
        self._have_r = None
        self._have_preset = None
        self.base_s = self.base_c = None
        self.map = None
        self.version = 0  # counts the maps made (a new one: redraw)
        self.threshold = 0.0
        self._drawn_threshold = None
        self._asked = -1e9
        self.box = None
        self._sigma_lims = None
        self._have_pair = None
        self._have_rel = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ctr-heatmaps", daemon=True)
        self._thread.start()

    def request(self, tubes, r, threshold: float = 0.0, pair=None, relative=None) -> None:
        """Ask for maps at r (N,) [m] if r moved by more than R_TOL, the tubes held off the axes turned by more
        than REL_TOL, or the tube set, the pair or S* changed; at most one new map per MIN_PERIOD_S.  ``pair``:
        the tube numbers on the axes (maps.relative_angle_map); ``relative`` (N−1,) the robot's relative angles."""
        r = np.asarray(r, dtype=np.float64)
        pair = ((2,) if tubes.n == 2 else (2, 3)) if pair is None else tuple(pair)
        rel = np.zeros(tubes.n - 1) if relative is None else np.asarray(relative, dtype=np.float64)
        held = [k - 2 for k in range(2, tubes.n + 1) if k not in pair]
        same = (
            self._have_r is not None
            and self._have_preset == tubes.name
            and self._have_pair == pair
            and len(self._have_r) == len(r)
            and np.max(np.abs(r - self._have_r)) < R_TOL
            and (not held or np.max(np.abs(wrap(rel[held] - self._have_rel[held]))) < REL_TOL)
        )
        if same and threshold == self._drawn_threshold:
            return
        now = time.monotonic()
        if now - self._asked < MIN_PERIOD_S:
            return
        self._asked = now
        self.threshold = threshold
        with self._lock:
            self._want = (tubes, r.copy(), pair, np.where(np.isin(np.arange(len(rel)), held), rel, 0.0))
        self._wake.set()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(5.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait()
            self._wake.clear()
            with self._lock:
                want, self._want = self._want, None
            if want is None or self._stop.is_set():
                continue
            tubes, r, pair, rel = want
            lims = self._sigma_lims if self._have_preset == tubes.name else None
            args = (tubes, r, pair, rel, self.resolution, self.threshold, lims)
            try:
                if self._pool is None:
                    m, base_s, base_c, box, lims = compute_maps(*args)
                else:
                    while self._kernels is not None and not self._kernels.compiled("maps"):
                        if self._stop.wait(0.25):
                            return
                    m, base_s, base_c, box, lims = self._pool.run("a map", compute_maps, *args)
            except ValueError:
                continue
            except Exception:  # the pool is busy or stopping: ask again later
                with self._lock:
                    self._want = self._want or want
                self._stop.wait(MIN_PERIOD_S)
                self._wake.set()
                continue
            self._sigma_lims = lims
            with self._lock:
                self.map, self.base_s, self.base_c, self.box = m, base_s, base_c, box
                self._drawn_threshold = self.threshold
                self.version += 1
                self._have_r, self._have_preset, self._have_pair, self._have_rel = r, tubes.name, pair, rel

    def images(self, q_physical, trail) -> tuple[np.ndarray, np.ndarray] | None:
        """(S image, σ_C image) with the robot's relative tip angles on the map's axes and its trail (k, 2)
        drawn; None if there is no 2-D map."""
        with self._lock:
            if self.base_s is None or self.map is None:
                return None
            a, b = self.base_s.copy(), self.base_c.copy()
            box = self.box
        for img in (a, b):
            for th in trail:
                _dot(img, th, box, 1, (255, 255, 255))
            th = axis_angles(q_physical, self.map.pair)
            _dot(img, th, box, 3, (255, 40, 40))
        return a, b


FIG_PX = (420, 340)  # width, height of a map image


def compute_maps(tubes, r, pair, rel, resolution: int, threshold: float, sigma_lims):
    """The maps at r and their base images: (RelativeAngleMap, S image, σ_C image, axes box, σ_C colour range);
    the images are None for two tubes (a curve, drawn by the viewer).  ``sigma_lims`` None: from this map (one
    colour scale per tube set: colours compare across maps).  Runs in the work pool (app/live/control/pool.py)."""
    m = relative_angle_map(tubes, r, resolution=resolution, compliance=True, pair=pair, relative=rel)
    lims = sigma_range(m) if sigma_lims is None else sigma_lims
    if len(pair) == 2:
        base_s, base_c, box = _render(m, threshold, lims)
    else:
        base_s = base_c = box = None
    return m, base_s, base_c, box, lims


def axis_angles(q, pair) -> np.ndarray:
    """The robot's relative tip angles θ_k = ψ_kL − ψ_1L [rad] of the map's axis tubes ``pair`` (q (2N,))."""
    return wrap(np.array([q[k - 1] - q[0] for k in pair]))


def _pixel(theta, box):
    """(row, col) of relative angles (θ_2, θ_3) [rad] in a map image whose axes span ``box`` = (left, top, right,
    bottom) pixels, θ_3 to the right and θ_2 upwards."""
    left, top, right, bottom = box
    col = int(round(left + (theta[1] + np.pi) / (2 * np.pi) * (right - left)))
    row = int(round(bottom - (theta[0] + np.pi) / (2 * np.pi) * (bottom - top)))
    return min(max(row, top), bottom), min(max(col, left), right)


def _dot(img, theta, box, half, color) -> None:
    r, c = _pixel(theta, box)
    img[max(r - half, 0) : r + half + 1, max(c - half, 0) : c + half + 1] = color


DECOR_KEPT = 8  # map backgrounds kept: two kinds × a few colour ranges and pairs


@functools.lru_cache(maxsize=DECOR_KEPT)
def _decor(kind: str, lo: float, hi: float, pair=(2, 3)):
    """The static part of a map image (axes in degrees, labels, the colour bar) drawn once by matplotlib, and the
    axes' pixel box (left, top, right, bottom) that :func:`_render` fills with the map; the last ``DECOR_KEPT``
    are kept (each σ_C colour range and joint pair is another: unbounded, the pool worker grew with them)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.figure import Figure

    fig = Figure(figsize=(FIG_PX[0] / 100, FIG_PX[1] / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.16, 0.15, 0.6, 0.74))
    cax = fig.add_axes((0.8, 0.15, 0.04, 0.74))
    norm = Normalize(0, 1) if kind == "S" else LogNorm(lo, hi)
    cmap = "viridis" if kind == "S" else "magma"
    im = ax.imshow(np.zeros((2, 2)), origin="lower", extent=(-180, 180, -180, 180), cmap=cmap, norm=norm)
    label = "S (truncated to 0…1)" if kind == "S" else "σ_C (mm/N, log; grey: unstable)"
    fig.colorbar(im, cax=cax, label=label)
    ax.set_xticks([-180, -90, 0, 90, 180])
    ax.set_yticks([-180, -90, 0, 90, 180])
    ax.set_xlabel(f"θ_{pair[1]} (deg)")
    ax.set_ylabel(f"θ_{pair[0]} (deg)")
    ax.tick_params(labelsize=8)
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    x0, y0, x1, y1 = ax.get_window_extent().extents
    h = img.shape[0]
    return img, (int(np.ceil(x0)), int(np.ceil(h - y1)), int(np.floor(x1)) - 1, int(np.floor(h - y0)) - 1)


def sigma_range(m) -> tuple[float, float]:
    """Whole decades around the 2nd–98th percentile of σ_C [mm/N] in the stable region (σ_C diverges at the
    boundary, so the extremes would wash out the interior)."""
    sig = np.where(m.stable, m.sigma_c, np.nan) * 1e3
    if not np.any(np.isfinite(sig)):
        return 1.0, 1000.0
    lo, hi = np.nanpercentile(sig, 2), np.nanpercentile(sig, 98)
    return 10.0 ** np.floor(np.log10(lo)), 10.0 ** np.ceil(np.log10(max(hi, lo * 1.01)))


def _render(m, threshold: float, sigma_lims: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, tuple]:
    """The two map images (uint8 RGB, FIG_PX): the map pasted into the static axes and colour bar of
    :func:`_decor`, the stability boundary S = 0 (red) and the S* contour (white, dashed), as Fig. 5; and the
    axes' pixel box for the robot's dot and trail.  numpy only (no matplotlib per map)."""
    import matplotlib  # here, in the work pool's process: the server never imports it

    lo, hi = sigma_lims
    out, box = [], None
    for kind in ("S", "sigma"):
        lims = (lo, hi) if kind == "sigma" else (0.0, 1.0)  # S's colour range is fixed
        base, box = _decor(kind, *lims, tuple(m.pair))
        left, top, right, bottom = box
        w, h = right - left + 1, bottom - top + 1
        n2, n3 = m.stability.shape
        rows = np.minimum(((h - 1 - np.arange(h)) * n2) // h, n2 - 1)  # θ_2 upwards
        cols = np.minimum((np.arange(w) * n3) // w, n3 - 1)
        S = np.nan_to_num(m.stability, nan=-1.0)[rows][:, cols]
        if kind == "S":
            rgb = matplotlib.colormaps["viridis"](np.clip(S, 0.0, 1.0))[..., :3]
        else:
            sig = (np.where(m.stable, m.sigma_c, np.nan) * 1e3)[rows][:, cols]
            z = (np.log(np.clip(sig, lo, hi)) - np.log(lo)) / (np.log(hi) - np.log(lo))
            rgb = matplotlib.colormaps["magma"](np.nan_to_num(z, nan=0.0))[..., :3]
            rgb[~np.isfinite(sig)] = 0.35
        tile = (rgb * 255).astype(np.uint8)
        tile[_edge(S, 0.0)] = (230, 30, 30)
        if 0.0 < threshold < float(np.max(S)):
            dash = ((np.arange(h)[:, None] + np.arange(w)[None, :]) // 4) % 2 == 0
            tile[_edge(S, threshold) & dash] = (255, 255, 255)
        img = base.copy()
        img[top : bottom + 1, left : right + 1] = tile
        out.append(img)
    return out[0], out[1], box


def _edge(values: np.ndarray, level: float) -> np.ndarray:
    """Pixels where ``values`` crosses ``level`` toward a neighbour (a one-pixel contour)."""
    above = values >= level
    e = np.zeros_like(above)
    e[:-1] |= above[:-1] != above[1:]
    e[:, :-1] |= above[:, :-1] != above[:, 1:]
    return e
