"""Anatomy and obstacles: a scene mesh (STL, OBJ, PLY, OFF, glTF) placed in the robot's base frame, and the
clearance between the tubes' surfaces and it (trimesh's proximity queries).

    scene = SceneMesh.load("heart.stl", units="mm", offset_mm=(0, -20, 60), rotate_deg=(0, 0, 90))
    c = scene.clearance(backbone, backbone_s, tube_ends, outer_diameters)   # one robot shape
    c.clearance_m, c.contact, c.robot_point, c.mesh_point

The robot's surface is the tube of radius ρ(s) around its centreline, ρ(s) = the outer radius of the outermost
tube present at arc length s; its cross-section at s is the circle of radius ρ(s) normal to the tangent t(s).
That circle reaches toward a mesh point in the unit direction u by ρ·|u × t|, so the clearance is

    min over s of  d(s) − ρ(s)·|u(s) × t(s)|      (d: the distance from c(s) to the mesh, u: its direction)

which is d − ρ where the nearest direction is normal to the robot (every interior minimum) and the exact reach
of the flat tube end at the tip.  It is negative when the robot penetrates: −(depth + reach) where a centreline
point lies inside a closed (watertight) mesh, by how far the surface reaches past the mesh otherwise.  The centreline is sampled every SAMPLE_M; exact
distances (trimesh.proximity.closest_point) are computed only for the samples that can be the nearest (a k-d tree
over the mesh vertices bounds every sample's distance from above and below), so a query of a few hundred samples
against a mesh of 10⁵ faces takes milliseconds.  Units: SI inside; the file's units are given (mm by default).
Uses trimesh, so it lives in ``app`` (ctr_core never imports it).
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass

import numpy as np

# trimesh and scipy.spatial are imported where a mesh is first used: they are 3 s of a server's start-up imports,
# and most sessions never load a scene

SAMPLE_M = 0.5e-3  # centreline sampling for the clearance [m]
MAX_FACES = 1_000_000  # a larger mesh is refused (decimate it first)
MAX_BYTES = 200 * 2**20  # a larger file is refused
EXTENT_LIMIT_M = 2.0  # a mesh larger than this after scaling is almost surely in the wrong units
UNITS = {"mm": 1e-3, "m": 1.0}
FORMATS = ("stl", "obj", "ply", "off", "glb", "gltf")


class SceneError(ValueError):
    """A mesh file that cannot be a scene, with one line saying why."""


@dataclass(frozen=True)
class Clearance:
    """The clearance of one robot shape to the scene (SI, base frame)."""

    clearance_m: float  # min distance tube surface → mesh [m]; negative: penetration depth
    contact: bool  # clearance ≤ 0
    robot_point: np.ndarray  # (3,) the robot's centreline point where it is nearest [m]
    mesh_point: np.ndarray  # (3,) the nearest point on the mesh [m]
    s_m: float  # arc length of robot_point [m]
    inside: bool  # robot_point lies inside the (watertight) mesh


class SceneMesh:
    """A mesh placed in the base frame (``mesh``: a trimesh.Trimesh in metres)."""

    def __init__(self, mesh, name: str = "scene"):
        self.mesh = mesh
        self.name = name
        from scipy.spatial import cKDTree

        self.watertight = bool(mesh.is_watertight)
        self._vtree = cKDTree(mesh.vertices)
        # every point of a face lies within this of one of the face's vertices (the circumradius bounds it)
        tri = mesh.triangles
        edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2)
        self._reach = float(edges.max()) if len(edges) else 0.0

    @property
    def vertices(self) -> np.ndarray:
        return np.asarray(self.mesh.vertices, dtype=np.float32)

    @property
    def faces(self) -> np.ndarray:
        return np.asarray(self.mesh.faces, dtype=np.uint32)

    @classmethod
    def load(cls, source, units: str = "mm", offset_mm=(0.0, 0.0, 0.0), rotate_deg=(0.0, 0.0, 0.0), name=None):
        """Read a mesh from a path or (bytes, filename), scale it from ``units`` to metres, rotate it by the XYZ
        Euler angles ``rotate_deg`` and move it by ``offset_mm`` (base frame).  SceneError on a bad file."""
        if units not in UNITS:
            raise SceneError(f"scene units must be one of {sorted(UNITS)}, got {units!r}")
        if isinstance(source, tuple):
            data, filename = source
        else:
            filename = os.fspath(source)
            try:
                size = os.path.getsize(filename)
            except OSError as exc:
                raise SceneError(f"scene file {filename}: cannot be read ({exc.strerror or exc})") from None
            if size > MAX_BYTES:
                raise SceneError(f"scene file {filename}: {size / 2**20:.0f} MB, more than {MAX_BYTES / 2**20:.0f} MB")
            with open(filename, "rb") as f:
                data = f.read()
        where = f"scene file {os.path.basename(filename)}"
        if len(data) > MAX_BYTES:
            raise SceneError(f"{where}: {len(data) / 2**20:.0f} MB, more than {MAX_BYTES / 2**20:.0f} MB")
        ext = os.path.splitext(filename)[1].lower().lstrip(".")
        if ext not in FORMATS:
            raise SceneError(f"{where}: the extension .{ext} is not one of {', '.join(FORMATS)}")
        try:
            import trimesh

            loaded = trimesh.load(io.BytesIO(data), file_type=ext, force="mesh", process=True)
        except Exception as exc:  # trimesh raises many kinds: say which file and why, never a traceback
            raise SceneError(f"{where}: not a readable {ext.upper()} mesh ({type(exc).__name__}: {exc})") from None
        if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
            raise SceneError(f"{where}: holds no triangles")
        if len(loaded.faces) > MAX_FACES:
            raise SceneError(f"{where}: {len(loaded.faces)} faces, more than {MAX_FACES} (decimate it first)")
        v = np.asarray(loaded.vertices, dtype=np.float64)
        if not np.all(np.isfinite(v)):
            raise SceneError(f"{where}: has non-finite vertex coordinates")
        for what, vec in (("offset_mm", offset_mm), ("rotate_deg", rotate_deg)):
            a = np.asarray(vec, dtype=np.float64)
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise SceneError(f"{what} must be 3 finite numbers, got {vec!r}")
        v = v * UNITS[units]
        extent = float(np.ptp(v, axis=0).max())
        if extent > EXTENT_LIMIT_M:
            raise SceneError(
                f"{where}: {extent:.3g} m across in {units}; a scene for a CTR is centimetres (wrong --scene-units?)"
            )
        from scipy.spatial.transform import Rotation

        R = Rotation.from_euler("xyz", np.radians(rotate_deg)).as_matrix()
        v = v @ R.T + np.asarray(offset_mm, dtype=np.float64) * 1e-3
        mesh = trimesh.Trimesh(v, np.asarray(loaded.faces), process=False)
        return cls(mesh, name or os.path.basename(filename))

    def clearance(self, backbone, backbone_s, tube_ends, outer_diameters) -> Clearance:
        """Clearance of the robot whose centreline is ``backbone`` (k,3) [m] at arc lengths ``backbone_s`` (k,)
        from the plate, tubes ending at ``tube_ends`` (N,) [m] with ``outer_diameters`` (N,) [m]."""
        pts, s, rho = centreline_samples(backbone, backbone_s, tube_ends, outer_diameters)
        return self._clearance(pts, s, rho)

    def _clearance(self, pts, s, rho) -> Clearance:
        dv, _ = self._vtree.query(pts)  # distance to the nearest vertex: ≥ the distance to the surface
        lower = dv - self._reach - rho  # ≤ the clearance at that sample (every face point is within reach of a vertex)
        inside = np.zeros(len(pts), dtype=bool)
        if self.watertight:
            inside = self.mesh.contains(pts)
        cand = np.flatnonzero((lower <= dv.min()) | inside)  # dv bounds each sample's clearance from above
        import trimesh

        closest, dist, _tri = trimesh.proximity.closest_point(self.mesh, pts[cand])
        tangent = np.gradient(pts, s, axis=0) if len(s) > 1 else np.array([[0.0, 0.0, 1.0]])
        tangent = tangent[cand] / np.linalg.norm(tangent[cand], axis=1)[:, None]
        u = closest - pts[cand]
        nu = np.linalg.norm(u, axis=1)
        u = np.divide(u, nu[:, None], out=np.zeros_like(u), where=nu[:, None] > 0)
        reach = rho[cand] * np.where(nu > 0, np.linalg.norm(np.cross(u, tangent), axis=1), 1.0)
        signed = np.where(inside[cand], -dist - reach, dist - reach)
        k = int(np.argmin(signed))
        c = float(signed[k])
        i = cand[k]
        return Clearance(c, c <= 0.0, pts[i].copy(), np.asarray(closest[k], float), float(s[i]), bool(inside[i]))


def centreline_samples(backbone, backbone_s, tube_ends, outer_diameters, spacing: float = SAMPLE_M):
    """Points (m,3) along the centreline every ``spacing`` [m] (and at every node), their arc lengths (m,) and
    the robot's outer radius ρ there (m,): that of the outermost tube present (tube i spans s ∈ [0, tube_ends[i]])."""
    bb = np.asarray(backbone, dtype=np.float64)
    s = np.asarray(backbone_s, dtype=np.float64)
    if len(s) < 2:
        return bb.copy(), s.copy(), np.full(len(s), float(np.max(outer_diameters)) / 2)
    length = s[-1] - s[0]
    dense = np.linspace(s[0], s[-1], max(int(np.ceil(length / spacing)) + 1, 2))
    ss = np.union1d(dense, s)
    pts = np.column_stack([np.interp(ss, s, bb[:, a]) for a in range(3)])
    ends = np.asarray(tube_ends, dtype=np.float64)
    radii = np.asarray(outer_diameters, dtype=np.float64) / 2
    present = ss[:, None] <= ends[None, :] + 1e-12
    rho = np.where(present, radii[None, :], 0.0).max(axis=1)
    return pts, ss, rho
