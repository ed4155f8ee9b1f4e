"""The workspace (ctr_core/workspace.py, app/studies/workspace.py): witnesses checked by the independent reference
solver (tests/reference.py), connectivity on grids whose answer is known, the traditional design's scale at the
snap check's edge, and the command's files, resumed."""

import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest
from reference import loaded_tip

from ctr_core import presets
from ctr_core import workspace as W
from ctr_core.snapcheck import snap_check

THRESHOLD = 0.5


@pytest.fixture(scope="module")
def coarse():
    ts, lim = presets.get("table3"), presets.limits("table3")
    g = W.grid_for(ts, lim, angles=12, lengths=4)
    out = W.solve_block(ts, g.r_combos(), g.thetas, THRESHOLD)
    ws = W.classify(g, out["S"], out["sigma_c"], out["R"], out["z"], out["ok"], THRESHOLD, 4e-3, tubes=ts)
    return ts, g, out, ws


def _reference_S(ts, q, eps=1e-6):
    """S = det(∂α/∂ψ_L) by central differences of the reference model's actuator angles."""
    n = ts.n
    A = np.zeros((n, n))
    for k in range(n):
        qp, qm = q.copy(), q.copy()
        qp[k] += eps
        qm[k] -= eps
        A[:, k] = (loaded_tip(ts, qp)[2] - loaded_tip(ts, qm)[2]) / (2 * eps)
    return float(np.linalg.det(A))


def test_every_witness_checks_out_by_an_independent_solve(coarse):
    ts, g, out, ws = coarse
    cells = np.argwhere(ws.stable)
    assert len(cells) > 20
    for i, j in cells[np.linspace(0, len(cells) - 1, 6).astype(int)]:
        q = ws.witness[i, j]
        p = loaded_tip(ts, q)[0]
        R = math.hypot(p[0], p[1])
        assert i * ws.cell - 1e-6 <= R <= (i + 1) * ws.cell + 1e-6
        assert ws.z0 + j * ws.cell - 1e-6 <= p[2] <= ws.z0 + (j + 1) * ws.cell + 1e-6
        np.testing.assert_allclose(ws.witness_Rz[i, j], [R, p[2]], atol=2e-6)  # the grid's float32 tip
        S = _reference_S(ts, q)
        assert S >= THRESHOLD and S == pytest.approx(ws.witness_S[i, j], rel=2e-3)  # float32 S on the grid


def test_classes_nest_and_the_sigma_range_is_over_connected_configurations(coarse):
    _, g, out, ws = coarse
    assert np.all(ws.connected <= ws.stable) and np.all(ws.stable <= ws.reachable)
    assert ws.home_stable and ws.connected.any()
    assert np.all(np.isnan(ws.sigma_min[~ws.connected]))
    both = ws.connected
    assert np.all(ws.sigma_min[both] <= ws.sigma_max[both]) and np.all(ws.sigma_min[both] > 0)
    assert ws.area("reachable") > ws.area("stable")  # Table 3 snaps: some of its workspace only unstably
    # Pappus: a volume is the areas' sum of 2π R_centre; edge cells count half, inner ones whole
    w = ws.weights("stable")
    assert set(np.unique(w)) <= {0.0, 0.5, 1.0} and (w == 1).sum() > (w == 0.5).sum() > 0
    assert ws.volume("stable") == pytest.approx(2 * math.pi * np.sum(w * ws.R_centres[:, None]) * ws.cell**2)


def test_connectivity_wraps_the_angles_and_stops_at_unstable_walls():
    # a ring of 8 angles × 3 lengths, stable except angle 3 at every length: all stable nodes join around the
    # wrap; then a wall at length index 1 for every angle: length 2 is cut off from home (length 0)
    shape = np.array([8, 3], np.int64)
    st = np.ones((8, 3), bool)
    st[3, :] = False
    seen = W._flood(st.ravel(), shape, np.array([True, False]), 0)
    assert seen.reshape(8, 3).sum() == st.sum()
    seen = W._flood(st.ravel(), shape, np.array([False, False]), 0)  # without the wrap: angles 4…7 unreachable
    assert seen.reshape(8, 3)[4:].sum() == 0 and seen.reshape(8, 3)[:3].all()
    st[:, 1] = False
    seen = W._flood(st.ravel(), shape, np.array([True, False]), 0).reshape(8, 3)
    assert seen[:, 2].sum() == 0 and seen[:, 0].sum() == 7
    assert not W._flood(st.ravel(), shape, np.array([True, False]), 3 * 3).any()  # an unstable start: nothing


@pytest.mark.slow
def test_the_traditional_scale_is_where_the_snap_check_changes_its_answer():
    ts, lim = presets.get("table3"), presets.limits("table3")
    assert snap_check(ts, lim).can_snap
    c = W.traditional_scale(ts, lim, tol=0.01)
    assert 0 < c < 1
    assert not snap_check(W.scaled(ts, c), lim).can_snap and snap_check(W.scaled(ts, c + 0.01), lim).can_snap
    assert [t.curvature for t in W.scaled(ts, c)] == pytest.approx([t.curvature * c for t in ts])


def test_the_command_writes_its_files_and_resumes(tmp_path, capsys):
    from app.cli import main

    args = ["workspace", "--serial", "--no-progress", "--angles", "8", "--lengths", "3", "--cell", "5"]
    args += ["--threshold", "0.5", "--out", str(tmp_path)]
    assert main(args) == 0
    first = json.loads((tmp_path / "summary.json").read_text())
    assert first["chunks_solved_now"] > 0 and (tmp_path / "workspace.png").stat().st_size > 10_000
    t = pq.read_table(tmp_path / "cells.parquet")
    assert {
        "R_mm",
        "z_mm",
        "reachable",
        "stable",
        "connected",
        "sigma_c_min_mm_per_n",
        "witness_psi3",
        "witness_r1",
    } <= set(t.column_names)
    conn = np.asarray(t.column("connected"))
    assert conn.sum() * 25 * 0.5 <= first["area_mm2"]["connected"] <= conn.sum() * 25  # edge cells count half
    assert "connected" in (tmp_path / "report.md").read_text()
    assert main(args) == 0  # resumed: nothing solved again, the same figures
    again = json.loads((tmp_path / "summary.json").read_text())
    assert again["chunks_solved_now"] == 0 and again["area_mm2"] == first["area_mm2"]
    assert main([*args, "--cell", "-1"]) == 2 and "cell" in capsys.readouterr().err


@pytest.mark.slow
def test_design_ranks_designs_by_their_connected_workspace_on_dask(tmp_path):
    from app.cli import main
    from ctr_core import tubefile

    args = ["design", "--vary", "curvature3=5,20", "--objective", "connected_volume", "--workers", "2"]
    assert main([*args, "--no-progress", "--out", str(tmp_path)]) == 0
    rows = (tmp_path / "designs.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith("design,curvature3,connected_volume_mm3")
    report = (tmp_path / "report.md").read_text()
    assert "| 1 |" in report and "| 2 |" in report
    vols = {float(r.split(",")[1]): float(r.split(",")[2]) for r in rows[1:]}
    best, _ = tubefile.load(tmp_path / "best-1.toml")
    assert best.tubes[2].curvature == pytest.approx(max(vols, key=vols.get))  # the file is the top-ranked design
    assert all(v > 0 for v in vols.values())


@pytest.mark.slow
def test_the_live_workspace_view_shows_the_tip_and_goes_there_without_a_snap(app):
    from browser import wait_until

    from app.live.view.workspace import PX, image

    v = app.viewer.maps.workspace
    assert v.data is None and not v.asked  # nothing is computed unasked
    v.ask()  # what the Compute button does
    assert wait_until(lambda: v.data is not None, 180), "the live workspace was not computed"
    d = v.data
    assert (d["classes"] == 3).any() and d["threshold"] == app.session.snapshot().threshold
    snaps = len(app.session.snapshot().snaps)
    v.num_R.value, v.num_z.value = 35.0, 70.0
    v._go(None)  # what the button does
    target = v.target_for(35.0, 70.0, 0.0)
    assert wait_until(lambda: np.linalg.norm(app.session.snapshot().target[[2]] - target[[2]]) < 1e-9, 5)
    assert math.hypot(*app.session.snapshot().target[:2]) == pytest.approx(math.hypot(*target[:2]))
    assert wait_until(lambda: app.session.snapshot().error_physical < 0.5e-3, 30), "the tip did not arrive"
    s = app.session.snapshot()
    assert len(s.snaps) == snaps and s.stability_aware  # arrived without a snap, instability avoidance on
    img = image(d["classes"], d["cell"], d["z0"], s.tip_physical)
    assert img.shape == (d["classes"].shape[1] * PX, d["classes"].shape[0] * PX, 3)
    assert (img == 0).all(axis=2).sum() >= PX * PX  # the tip's black square is drawn


def test_the_area_of_a_known_region_converges_with_the_cell():
    # the half-disk R² + (z − 60 mm)² ≤ (30 mm)², marked as samples would mark it (every cell it touches): the
    # estimate (edge cells half) at 2 and 1 mm within 2 % of each other and 3 % of π r²/2; whole cells are not
    exact = math.pi * 0.03**2 / 2
    est, raw = [], []
    for cell in (2e-3, 1e-3):
        nR, nz = int(0.04 / cell), int(0.12 / cell)
        Rc = (np.arange(nR) + 0.5) * cell
        zc = (np.arange(nz) + 0.5) * cell
        dz = np.maximum(np.abs(zc[None, :] - 0.06) - cell / 2, 0)
        mask = np.hypot(np.maximum(Rc[:, None] - cell / 2, 0), dz) <= 0.03
        nan = np.full(mask.shape, np.nan)
        ws = W.Workspace(
            cell, 0.0, 0.0, mask, mask, mask, nan, nan, np.full(mask.shape + (6,), np.nan), nan, True, 0, 0, 0
        )
        est.append(ws.area("connected"))
        raw.append(mask.sum() * cell**2)
    assert est[0] == pytest.approx(est[1], rel=0.02) and all(abs(a / exact - 1) < 0.03 for a in est)
    assert raw[0] / raw[1] - 1 > 0.02


@pytest.mark.parametrize("phi", [0.0, 0.7, math.pi / 2, 2.5, math.pi, -2.0, -math.pi / 2])
def test_a_click_on_the_workspace_plane_in_the_3d_view_is_the_cell_under_it(phi):
    """The half-plane at the tip's azimuth: its quaternion turns the image's axes to (R outward, z down, normal),
    and a click's ray through the point (R, z) of that plane gives back (R, z) (app/live/view/workspace.py)."""
    from app.live.view.workspace import _plane_axes, plane_hit, plane_wxyz

    w, x, y, z = plane_wxyz(phi)
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    np.testing.assert_allclose(R, _plane_axes(phi), atol=1e-12)
    np.testing.assert_allclose(R[:, 0], [math.cos(phi), math.sin(phi), 0.0], atol=1e-12)  # R outward
    np.testing.assert_allclose(R[:, 1], [0.0, 0.0, -1.0], atol=1e-12)  # image rows go down in z
    camera = np.array([0.15, -0.2, 0.09])
    for Rz in ((0.02, 0.06), (0.035, 0.07), (0.001, 0.03)):
        point = np.array([Rz[0] * math.cos(phi), Rz[0] * math.sin(phi), Rz[1]])
        d = point - camera
        got = plane_hit(camera, d / np.linalg.norm(d), phi)
        if abs(np.dot(d, R[:, 2])) > 1e-9:  # not looking along the plane
            np.testing.assert_allclose(got, Rz, atol=1e-12)
    assert plane_hit(camera, R[:, 0], phi) is None  # a ray along the plane meets it nowhere
