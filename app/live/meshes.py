"""Tube surfaces from a backbone: numpy vertices on a fixed topology (faces built once per resolution)."""

from __future__ import annotations

import numpy as np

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


def _frames(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normals and binormals (k,3) for unit tangents t (k,3): the minimal rotation taking e_z to t."""
    # R = I + [v]× + [v]×² / (1 + c) with v = e_z × t, c = e_z · t (Rodrigues); ex = R e_x, ey = t × ex
    z = np.array([0.0, 0.0, 1.0])
    c = t @ z
    v = np.cross(z, t)
    k = 1.0 / np.maximum(1.0 + c, 1e-9)
    ex = np.stack(
        [1 - k * (v[:, 1] ** 2 + v[:, 2] ** 2), v[:, 2] + k * v[:, 0] * v[:, 1], -v[:, 1] + k * v[:, 0] * v[:, 2]],
        axis=1,
    )
    ey = np.cross(t, ex)
    return ex / np.linalg.norm(ex, axis=1, keepdims=True), ey / np.linalg.norm(ey, axis=1, keepdims=True)


def tube_vertices(
    points: np.ndarray, s: np.ndarray, s_end: float, radius: float, rings: int = RINGS, sides: int = SIDES
) -> np.ndarray:
    """Vertices (rings·sides, 3) float32 of a tube of ``radius`` [m] along the backbone from s = 0 to ``s_end``.

    points (k,3) [m] and s (k,) increasing arc lengths [m] from the plate; the centreline is resampled linearly.
    """
    s_end = float(np.clip(s_end, s[0], s[-1]))
    ss = np.linspace(s[0], s_end, rings)
    c = np.stack([np.interp(ss, s, points[:, a]) for a in range(3)], axis=1)
    t = np.gradient(c, axis=0)
    nrm = np.linalg.norm(t, axis=1, keepdims=True)
    t = np.where(nrm > 1e-12, t / np.maximum(nrm, 1e-300), np.array([0.0, 0.0, 1.0]))
    ex, ey = _frames(t)
    ang = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.cos(ang)[None, :, None] * ex[:, None, :] + np.sin(ang)[None, :, None] * ey[:, None, :]
    return (c[:, None, :] + radius * ring).reshape(-1, 3).astype(np.float32)
