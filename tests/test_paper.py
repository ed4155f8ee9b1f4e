"""The reproduction's figure modules (app/paper/): each figure's numbers from short runs, each PNG written."""

import json

import numpy as np
import pytest

from app.paper import fig4, fig7, fig8, reproduce
from app.paper.reproduce import FIGURES, numbers, plan, report, run_all

SCALE = 0.03  # every run 3 % of its length: 0.3 s of torus, 1.2 s of Fig. 9, 0.9 s of §4.2


@pytest.fixture(scope="module")
def short_runs():
    return run_all(progress_bar=False, scale=SCALE)


def test_plan_holds_every_run_once():
    keys = [r.key for r in plan()]
    assert len(keys) == len(set(keys))
    assert keys[:3] == ["fig4a_unaware", "fig4b_aware", "regulation_aware"]
    sweep = [float(k.rsplit("_", 1)[1]) for k in keys if k.startswith("sec42_maximised_travel_")]
    fine = [t for t in sweep if t >= 45.0]
    assert max(fine) >= 60.0 and set(np.diff(fine).round(9)) == {0.5}  # the §4.2 travel sweep, 0.5 mm
    runs_after = [r.key for r in plan() if r.after]  # runs that read earlier results come after the sweep
    assert all(keys.index(k) > keys.index("sec42_maximised_travel_60") for k in runs_after)
    assert all(r.steps(SCALE) == round(r.duration * SCALE / 0.005) for r in plan())


def test_each_figures_numbers_come_from_its_runs(short_runs):
    R = short_runs
    assert all(len(res.log["time"]) == run.steps(SCALE) for run in plan() for res in [R[run.key]])
    N4 = fig4.numbers(R)
    assert N4["fig4a"]["snaps"] == len(R["fig4a_unaware"].snaps)
    assert N4["fig4b"]["min_stability"] == pytest.approx(float(R["fig4b_aware"].log["stability"].min()))
    N7 = fig7.numbers(R)["fig7"]
    assert list(N7) == ["0", "0.1", "0.2", "0.3"] and N7["0"]["min_stability"] == N4["fig4b"]["min_stability"]
    N8 = fig8.numbers(R)["fig8"]
    ratio = R["fig8_maximise"].log["sigma_c"][-1] / R["fig8_minimise"].log["sigma_c"][-1]
    assert N8["final_ratio_max_min"] == pytest.approx(ratio)
    N = numbers(R)
    for fig in FIGURES:  # every module's section is in results.json and its rows render
        for key in fig.numbers(R):
            assert key in N
        assert all(row.startswith("| ") and row.endswith(" |") for row in fig.rows(N))
    text = report(N, 1.0)
    assert text.count("| Fig. 7 S* = ") == 4 and "§4.2 maximised σ_C vs travel" in text
    for key in (  # the keys the report's readers check (issue 25)
        "sec42.inferred_travel_mm",
        "sec42.at_inferred_travel.maximised.sigma_c_mm_per_n",
        "sec42.at_inferred_travel.nominal.sigma_c_mm_per_n",
        "sec42_load.load_point_mm_from_tip",
        "sec42_load.at_inferred_travel.minimised.deflection_mm",
        "sec411.unaware.stability_below_zero_episodes",
        "sec411.unaware.snaps",
        "sec411.unaware.mean_physical_error_mm",
        "sec411.aware.snaps",
        "sec411.aware.min_stability",
    ):
        v = N
        for part in key.split("."):
            v = v[part]
        assert v is None or isinstance(v, (int, float)), key
    for fig in FIGURES:
        assert fig.FIGURE[0] in text


def test_reproduce_writes_every_figure_and_the_report(tmp_path):
    N = reproduce(tmp_path, progress_bar=False, scale=SCALE)
    for fig in FIGURES:
        png = tmp_path / fig.FIGURE[0]
        assert png.stat().st_size > 10_000, png  # written and not blank
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["fig4a"]["snaps"] == N["fig4a"]["snaps"] and "sec42" in saved
    assert (tmp_path / "report.md").read_text().startswith("# ctr-teleop — reproduction")


def test_the_hanging_mass_is_the_loaded_model_at_the_runs_final_poses(short_runs):
    """§4.2's 50 g: each deflection in the report is solve(..., tip_force=m g d) at that run's final pose."""
    import numpy as np

    from app.paper import sec42_load
    from ctr_core import presets, solve

    N = sec42_load.numbers(short_runs)["sec42_load"]
    assert N["force_n"] == pytest.approx(0.050 * 9.81) and N["load_point_mm_from_tip"] == 4.0
    c = N["at_inferred_travel"]
    assert list(c) == ["nominal", "minimised", "maximised"] and list(N["at_default_travel"]) == list(c)
    t4 = presets.get("table4")
    q = short_runs["sec42_minimised_inferred"].log["q_model"][-1]
    ld = solve(t4, q, tip_force=(0.0, -N["force_n"], 0.0), load_from_tip=4e-3)
    assert c["minimised"]["deflection_mm"] == pytest.approx(np.linalg.norm(ld.deflection) * 1e3, rel=1e-9)
    tip = solve(t4, q, tip_force=(0.0, -N["force_n"], 0.0))
    assert c["minimised"]["at_tip"]["gravity-y"]["deflection_mm"] == pytest.approx(
        np.linalg.norm(tip.deflection) * 1e3, rel=1e-9
    )
    sv = np.linalg.svd(solve(t4, q).compliance_force, compute_uv=False)[0]
    assert c["minimised"]["linear_mm"] == pytest.approx(sv * N["force_n"] * 1e3, rel=1e-12)
    rows = sec42_load.rows(numbers(short_runs))
    assert len(rows) == 6 and all("measured" in r for r in rows)


def test_the_inferred_travel_is_where_the_sweep_crosses_the_papers_value():
    """sec42.inferred_travel on made-up sweep results: linear interpolation between the bracketing runs, else the
    nearest run, said so."""
    from types import SimpleNamespace

    from app.paper import sec42

    def result(v):
        return SimpleNamespace(summary={"final_sigma_c_mm_per_n": v})

    R = {f"sec42_maximised_travel_{t:g}": result(30.0 + (t - 40.0) * 2.0) for t in sec42.SWEEP_MM}  # 67.8 at 58.9
    R["sec42_maximised"] = result(300.0)
    t, how = sec42.inferred_travel(R)
    assert t == pytest.approx(58.9) and "interpolated between the 58.5 mm" in how
    R = {k: result(10.0) for k in R}
    t, how = sec42.inferred_travel(R)
    assert t == 40.0 and "nearest" in how
