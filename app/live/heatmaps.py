"""Fig. 5-style heatmaps for the GUI: S and σ_C over the relative tip angles (θ_2, θ_3) at the robot's current r.

A background thread recomputes the maps (ctr_core.maps, compiled, GIL released) whenever r moved by more than
``R_TOL`` since the last map; drawing the current point and its trail on the cached image is cheap and done by
the caller at its own rate.
"""

from __future__ import annotations

import threading

import matplotlib
import numpy as np

from ctr_core.maps import relative_angle_map, wrap

R_TOL = 0.5e-3  # [m]
RESOLUTION = 48
UPSCALE = 4


class Heatmaps:
    """Owns the latest maps and their base images (uint8 RGB, θ_2 up, θ_3 right, both −180° … 180°)."""

    def __init__(self, resolution: int = RESOLUTION):
        self.resolution = resolution
        self._lock = threading.Lock()
        self._want = None  # (tubes, r)
        self._have_r = None
        self._have_preset = None
        self.base_s = self.base_c = None
        self.map = None
        self.version = 0  # counts the maps made (a new one: redraw)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ctr-heatmaps", daemon=True)
        self._thread.start()

    def request(self, tubes, r) -> None:
        """Ask for maps at r (3,) [m] if r moved by more than R_TOL (or the tube set changed)."""
        r = np.asarray(r, dtype=np.float64)
        if tubes.n != 3:
            return
        if self._have_r is not None and self._have_preset == tubes.name and np.max(np.abs(r - self._have_r)) < R_TOL:
            return
        with self._lock:
            self._want = (tubes, r.copy())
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
            tubes, r = want
            try:
                m = relative_angle_map(tubes, r, resolution=self.resolution, compliance=True)
            except ValueError:
                continue
            base_s, base_c = _render(m)
            with self._lock:
                self.map, self.base_s, self.base_c = m, base_s, base_c
                self.version += 1
                self._have_r, self._have_preset = r, tubes.name

    def images(self, q_physical, trail) -> tuple[np.ndarray, np.ndarray] | None:
        """(S image, σ_C image) with the current relative tip angles and the trail (k, 2) drawn; None if no map."""
        with self._lock:
            if self.base_s is None:
                return None
            a, b = self.base_s.copy(), self.base_c.copy()
        n = self.resolution * UPSCALE
        for img in (a, b):
            for th in trail:
                _dot(img, th, n, 1, (255, 255, 255))
            th = wrap(np.asarray(q_physical[1:3]) - q_physical[0])
            _dot(img, th, n, 3, (255, 40, 40))
        return a, b


def _pixel(theta, n):
    """(row, col) of relative angles (θ_2, θ_3) [rad] in an n×n image with θ_2 upwards."""
    col = int(round((theta[1] + np.pi) / (2 * np.pi) * (n - 1)))
    row = int(round((np.pi - theta[0]) / (2 * np.pi) * (n - 1)))
    return min(max(row, 0), n - 1), min(max(col, 0), n - 1)


def _dot(img, theta, n, half, color) -> None:
    r, c = _pixel(theta, n)
    img[max(r - half, 0) : r + half + 1, max(c - half, 0) : c + half + 1] = color


def _render(m) -> tuple[np.ndarray, np.ndarray]:
    viridis = matplotlib.colormaps["viridis"]
    magma = matplotlib.colormaps["magma"]
    S = np.clip(np.nan_to_num(m.stability, nan=-1.0), 0.0, 1.0)  # Fig. 5: S truncated to [0, 1]
    img_s = (viridis(S)[..., :3] * 255).astype(np.uint8)
    sig = np.where(m.stable, m.sigma_c, np.nan) * 1e3  # mm/N, stable region only
    # σ_C diverges at the boundary (S → 0): scale colours on the 2nd–98th percentile so the interior shows
    lo, hi = (np.nanpercentile(sig, 2), np.nanpercentile(sig, 98)) if np.any(m.stable) else (1.0, 10.0)
    z = np.clip((np.log(sig) - np.log(lo)) / max(np.log(hi) - np.log(lo), 1e-9), 0, 1)
    img_c = (magma(np.nan_to_num(z, nan=0.0) * 0.9 + 0.05)[..., :3] * 255).astype(np.uint8)
    img_c[~m.stable] = (90, 90, 90)
    unstable = ~m.stable
    edge = np.zeros_like(unstable)  # the stability boundary in red, as in Fig. 5
    edge[:-1] |= unstable[:-1] != unstable[1:]
    edge[:, :-1] |= unstable[:, :-1] != unstable[:, 1:]
    out = []
    for img in (img_s, img_c):
        img = img.copy()
        img[edge] = (230, 30, 30)
        img = img[::-1]  # θ_2 upwards
        out.append(np.ascontiguousarray(np.repeat(np.repeat(img, UPSCALE, 0), UPSCALE, 1)))
    return out[0], out[1]
