"""Tube surfaces from a backbone: numpy vertices on a fixed topology (faces built once per resolution)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

RINGS = 48  # cross-sections along each tube
SIDES = 12  # vertices around each cross-section


def tube_faces(rings: int = RINGS, sides: int = SIDES) -> np.ndarray:
    """Triangles (2·(rings−1)·sides + 2·(sides−2), 3) of an open-ended tube with capped ends, int32."""
    f = []
    for i in range(rings - 1):
        for j in range(sides):
            a, b = i * sides + j, i * sides + (j + 1) % sides
            c, d = a + sides, b + sides
            f += [(a, b, d), (a, d, c)]
    last = (rings - 1) * sides
    for j in range(1, sides - 1):  # fan caps
        f.append((0, j + 1, j))
        f.append((last, last + j, last + j + 1))
    return np.asarray(f, dtype=np.int32)


@njit(cache=True, nogil=True)
def _vertices(points, s, s_end, radius, rings, sides, out):
    """tube_vertices' work, compiled and without the interpreter lock (the render thread must not keep the
    control thread waiting): the centreline resampled at ``rings`` points, tangents by central differences, the
    minimal rotation taking e_z to each tangent (Rodrigues), a ring of ``sides`` vertices around each point."""
    k = s.shape[0]
    c = np.empty((rings, 3))
    j = 0
    for r in range(rings):
        sr = s[0] + (s_end - s[0]) * r / (rings - 1) if rings > 1 else s[0]
        while j < k - 2 and s[j + 1] < sr:
            j += 1
        ds = s[j + 1] - s[j] if k > 1 else 0.0
        w = (sr - s[j]) / ds if ds > 0.0 else 0.0
        w = min(max(w, 0.0), 1.0)
        for a in range(3):
            c[r, a] = points[j, a] + w * (points[j + 1, a] - points[j, a]) if k > 1 else points[0, a]
    for r in range(rings):
        lo = max(r - 1, 0)
        hi = min(r + 1, rings - 1)
        t0 = c[hi, 0] - c[lo, 0]
        t1 = c[hi, 1] - c[lo, 1]
        t2 = c[hi, 2] - c[lo, 2]
        nrm = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        if nrm > 1e-15:
            t0, t1, t2 = t0 / nrm, t1 / nrm, t2 / nrm
        else:
            t0, t1, t2 = 0.0, 0.0, 1.0
        v0, v1 = -t1, t0  # v = e_z × t (v2 = 0), cos = t2
        kk = 1.0 / max(1.0 + t2, 1e-9)
        ex0 = 1.0 - kk * v1 * v1
        ex1 = kk * v0 * v1
        ex2 = -v1  # R e_x = (1 − k v1², k v0 v1, −v1) with v = e_z × t = (−t_y, t_x, 0)
        ey0 = t1 * ex2 - t2 * ex1
        ey1 = t2 * ex0 - t0 * ex2
        ey2 = t0 * ex1 - t1 * ex0
        ne = math.sqrt(ex0 * ex0 + ex1 * ex1 + ex2 * ex2)
        ny = math.sqrt(ey0 * ey0 + ey1 * ey1 + ey2 * ey2)
        for q in range(sides):
            ang = 2.0 * math.pi * q / sides
            ca, sa = math.cos(ang) * radius, math.sin(ang) * radius
            o = r * sides + q
            out[o, 0] = c[r, 0] + ca * ex0 / ne + sa * ey0 / ny
            out[o, 1] = c[r, 1] + ca * ex1 / ne + sa * ey1 / ny
            out[o, 2] = c[r, 2] + ca * ex2 / ne + sa * ey2 / ny


def tube_vertices(
    points: np.ndarray, s: np.ndarray, s_end: float, radius: float, rings: int = RINGS, sides: int = SIDES
) -> np.ndarray:
    """Vertices (rings·sides, 3) float32 of a tube of ``radius`` [m] along the backbone from s = 0 to ``s_end``.

    points (k,3) [m] and s (k,) increasing arc lengths [m] from the plate; the centreline is resampled linearly.
    """
    s = np.array(s, dtype=np.float64)  # copies: a read-only array (replay's) would be another signature to compile
    points = np.array(points, dtype=np.float64, order="C")
    s_end = float(np.clip(s_end, s[0], s[-1]))
    out = np.empty((rings * sides, 3), dtype=np.float32)
    _vertices(points, s, s_end, float(radius), rings, sides, out)
    return out


def warm() -> None:
    """The compile family of the 3D view's meshes (app/live/control/kernels.py): a tube along a straight backbone."""
    s = np.linspace(0.0, 0.05, 11)
    points = np.c_[np.zeros((11, 2)), s]
    tube_vertices(points, s, 0.05, 1e-3)
