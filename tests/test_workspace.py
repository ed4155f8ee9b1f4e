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
        S = _reference_S(ts, q)
        assert S >= THRESHOLD and S == pytest.approx(ws.witness_S[i, j], rel=2e-3)  # float32 S on the grid


def test_classes_nest_and_the_sigma_range_is_over_connected_configurations(coarse):
    _, g, out, ws = coarse
    assert np.all(ws.connected <= ws.stable) and np.all(ws.stable <= ws.reachable)
    assert ws.home_connected and ws.connected.any()
    assert np.all(np.isnan(ws.sigma_min[~ws.connected]))
    both = ws.connected
    assert np.all(ws.sigma_min[both] <= ws.sigma_max[both]) and np.all(ws.sigma_min[both] > 0)
    assert ws.area("reachable") > ws.area("stable")  # Table 3 snaps: some of its workspace only unstably
    # Pappus: a volume is the areas' sum of 2π R_centre
    assert ws.volume("stable") == pytest.approx(2 * math.pi * np.sum(ws.stable * ws.R_centres[:, None]) * ws.cell**2)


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
    assert conn.sum() * 25 == pytest.approx(first["area_mm2"]["connected"])
    assert "connected" in (tmp_path / "report.md").read_text()
    assert main(args) == 0  # resumed: nothing solved again, the same figures
    again = json.loads((tmp_path / "summary.json").read_text())
    assert again["chunks_solved_now"] == 0 and again["area_mm2"] == first["area_mm2"]
    assert main([*args, "--cell", "-1"]) == 2 and "cell" in capsys.readouterr().err
