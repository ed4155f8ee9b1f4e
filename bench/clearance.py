"""Benchmark: the clearance query of app/obstacles.py (what the live ClearanceMonitor runs 20 times a second).

    python bench/clearance.py [--repeat N]

The Table 3 robot at a generic pose against spheres of 1,280, 20,480 and 327,680 faces placed 2 mm beside its tip
(closed meshes: the query also tests containment).  Prints the median query time, and the baseline in the same
run: trimesh.proximity.closest_point on every centreline sample (no k-d tree bounds), with their ratio and the
difference of the two clearances.  Pinned to one core.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import trimesh

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from kinematics import median_time, one_core  # noqa: E402  (bench/kinematics.py: the benches' one timing loop)

from app.obstacles import SceneMesh, centreline_samples  # noqa: E402
from ctr_core import presets, solve  # noqa: E402

Q = np.array([0.4, -0.6, 0.2, 24e-3, 18e-3, 16e-3])


def median_ms(fn, repeat: int) -> float:
    return 1e3 * median_time(fn, repeat, warm=1)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args(argv)
    one_core()
    ts = presets.get("table3")
    st = solve(ts, Q)
    ends = np.asarray(st.beta) + np.array([t.length for t in ts])
    dia = np.array([t.outer_diameter for t in ts])
    pts, s, rho = centreline_samples(st.backbone, st.backbone_s, ends, dia)
    radius = 10e-3
    centre = st.tip_position + np.array([radius + 2e-3, 0.0, 0.0])
    print(f"clearance query, Table 3 robot ({len(pts)} centreline samples), medians on one core:")
    for sub in (3, 5, 7):
        mesh = trimesh.creation.icosphere(subdivisions=sub, radius=radius)
        mesh.apply_translation(centre)
        scene = SceneMesh(mesh)

        def ours():
            return scene.clearance(st.backbone, st.backbone_s, ends, dia)

        def baseline():
            _c, d, _t = trimesh.proximity.closest_point(mesh, pts)
            inside = mesh.contains(pts)
            return float(np.min(np.where(inside, -d, d) - rho))

        t_ours = median_ms(ours, args.repeat)
        t_base = median_ms(baseline, max(3, args.repeat // 4))
        diff = abs(ours().clearance_m - baseline())
        print(
            f"  {len(mesh.faces):7d} faces: ours {t_ours:7.2f} ms, baseline (every sample) {t_base:8.2f} ms, "
            f"ratio {t_base / t_ours:5.1f}x; clearance {ours().clearance_m * 1e3:.3f} mm (|ours - baseline| "
            f"{diff * 1e3:.1e} mm)"
        )


if __name__ == "__main__":
    main()
