"""The Plots tab's data: the whole session's S, errors and σ_C on simulation time, decimated for display.

:class:`PlotHistory` keeps one sample per rendered frame for the whole session (an hour at 30 Hz is 108 000
samples of 6 numbers) and the snaps; :meth:`PlotHistory.view` returns at most ``MAX_POINTS`` points of a window
("last N s" or the whole session) by min/max decimation, so a spike (a snap, an excursion of S) survives any
zoom-out.  :func:`length_unit` picks mm, µm or nm so that tick labels are never all "0".
"""

from __future__ import annotations

import numpy as np

MAX_POINTS = 500  # a plot is some 300 px wide: more points only cost every client bandwidth
FIELDS = ("t", "S", "S*", "e_model", "e_physical", "sigma_c")  # s, 1, 1, m, m, m/N
WINDOWS = {"last 10 s": 10.0, "last 60 s": 60.0, "last 10 min": 600.0, "whole session": None}


class PlotHistory:
    def __init__(self, capacity: int = 4096):
        self._data = np.empty((capacity, len(FIELDS)))
        self.n = 0
        self.snaps: list[tuple[float, float, float, float]] = []  # (t, S, e_physical, sigma_c) at each snap
        self._snap_keys: set = set()

    def add(self, t: float, S: float, threshold: float, e_model: float, e_physical: float, sigma_c: float) -> bool:
        """One sample at simulation time t [s]; ignored unless time moved on (paused: nothing new)."""
        if self.n and t <= self._data[self.n - 1, 0]:
            return False
        if self.n == len(self._data):
            self._data = np.concatenate([self._data, np.empty_like(self._data)])
        self._data[self.n] = (t, S, threshold, e_model, e_physical, sigma_c)
        self.n += 1
        return True

    def add_snap(self, key, t: float, S: float, e_physical: float, sigma_c: float) -> None:
        if key not in self._snap_keys:
            self._snap_keys.add(key)
            self.snaps.append((t, S, e_physical, sigma_c))

    def view(self, window_s: float | None, max_points: int = MAX_POINTS) -> dict[str, np.ndarray]:
        """The samples of the last ``window_s`` seconds (None: all), at most ``max_points``, and one marker
        column per plot (``snap_S``, ``snap_e``, ``snap_sigma``: the value at a snap, NaN elsewhere)."""
        d = self._data[: self.n]
        if window_s is not None and self.n:
            d = d[d[:, 0] >= d[-1, 0] - window_s]
        d = decimate(d, max_points)
        out = {f: d[:, i].copy() for i, f in enumerate(FIELDS)}
        for key in ("snap_S", "snap_e", "snap_sigma"):
            out[key] = np.full(len(d), np.nan)
        if len(d) and self.snaps:
            for t, S, e, sig in self.snaps:
                if t < d[0, 0] or t > d[-1, 0]:
                    continue
                k = int(np.clip(np.searchsorted(d[:, 0], t), 0, len(d) - 1))
                out["snap_S"][k], out["snap_e"][k], out["snap_sigma"][k] = S, e, sig
        return out


def decimate(d: np.ndarray, max_points: int) -> np.ndarray:
    """Rows of ``d`` (time first) reduced to at most ``max_points``: per bucket of consecutive rows (all of one
    length but the last, which is shorter), the bucket's first and last times carry each column's extreme finite
    values in the order they occur, so peaks and dips stay visible (a value may move by up to one bucket in time).
    A column at a time, every bucket at once (the GIL-holding Python per bucket cost the server's threads)."""
    n = len(d)
    if n <= max_points:
        return d
    size = -(-n // (max_points // 2))  # rows per bucket
    starts = np.arange(0, n, size)
    buckets = len(starts)
    out = np.empty((2 * buckets, d.shape[1]))
    out[0::2, 0], out[1::2, 0] = d[starts, 0], d[np.minimum(starts + size, n) - 1, 0]
    pad = buckets * size - n  # the last bucket repeats its last row up to the common length
    b = np.arange(buckets)
    for c in range(1, d.shape[1]):
        v = d[:, c] if not pad else np.concatenate([d[:, c], np.full(pad, d[-1, c])])
        v = v.reshape(buckets, size)
        bad = ~np.isfinite(v)
        lo = np.where(bad, np.inf, v).argmin(axis=1)  # the first of equal ones; none finite: the first row
        hi = np.where(bad, -np.inf, v).argmax(axis=1)
        out[0::2, c] = v[b, np.minimum(lo, hi)]
        out[1::2, c] = v[b, np.maximum(lo, hi)]
    return out


def length_unit(max_abs_m: float) -> tuple[str, float]:
    """(label, factor from m) so that the largest value shows as at least 1: mm, µm or nm."""
    if not np.isfinite(max_abs_m) or max_abs_m >= 1e-3:
        return "mm", 1e3
    if max_abs_m >= 1e-6:
        return "µm", 1e6
    return "nm", 1e9
