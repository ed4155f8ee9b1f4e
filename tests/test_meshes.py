"""Tube meshes against geometry known in closed form: a straight tube and a circular arc."""

import numpy as np

from app.live.view.meshes import RINGS, SIDES, tube_faces, tube_vertices


def test_straight_tube_is_a_cylinder():
    s = np.linspace(0.0, 0.05, 26)
    pts = np.c_[np.zeros_like(s), np.zeros_like(s), s]
    v = tube_vertices(pts, s, 0.04, 0.7e-3).reshape(RINGS, SIDES, 3)
    assert v.dtype == np.float32
    np.testing.assert_allclose(np.hypot(v[..., 0], v[..., 1]), 0.7e-3, rtol=1e-5)
    np.testing.assert_allclose(v[:, :, 2], np.linspace(0, 0.04, RINGS)[:, None] * np.ones(SIDES), atol=1e-8)


def test_arc_rings_are_normal_to_the_centreline_at_the_radius():
    R, n = 0.03, 200
    th = np.linspace(0.0, np.pi / 2, n)  # a quarter circle in the x-z plane, leaving the plate along +z
    pts = np.c_[R * (1 - np.cos(th)), np.zeros(n), R * np.sin(th)]
    s = R * th
    rad = 0.5e-3
    v = tube_vertices(pts, s, s[-1], rad).reshape(RINGS, SIDES, 3).astype(np.float64)
    phi = np.linspace(0.0, np.pi / 2, RINGS)[1:-1]  # interior rings (central-difference tangents)
    centre = np.c_[R * (1 - np.cos(phi)), np.zeros_like(phi), R * np.sin(phi)]
    tangent = np.c_[np.sin(phi), np.zeros_like(phi), np.cos(phi)]
    d = v[1:-1] - centre[:, None, :]
    np.testing.assert_allclose(np.linalg.norm(d, axis=2), rad, rtol=2e-3)  # the chord of the resampled arc
    assert np.max(np.abs(np.einsum("rsk,rk->rs", d, tangent))) < 2e-3 * rad  # in the plane normal to the arc


def test_faces_index_every_vertex():
    f = tube_faces()
    assert f.min() == 0 and f.max() == RINGS * SIDES - 1 and f.shape[1] == 3
