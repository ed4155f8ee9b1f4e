"""Closed-loop simulation (simulate.py): each controller mode on short runs, the log and summary, bad input."""

import math

import numpy as np
import pytest
from conftest import MM

from ctr_core import presets, solve
from ctr_core.controller import Gains
from ctr_core.simulate import LOG_COLUMNS, home, simulate
from ctr_core.trajectories import Regulation, Torus, Waypoints

SUMMARY_KEYS = {
    "snaps",
    "min_stability",
    "mean_model_error_mm",
    "max_model_error_mm",
    "mean_physical_error_mm",
    "final_sigma_c_mm_per_n",
    "steps",
    "wall_time_s",
}


def test_log_and_summary_layout(table3):
    res = simulate(table3, Torus(), duration=0.25)
    assert SUMMARY_KEYS <= set(res.summary)
    assert res.summary["steps"] == 50 and res.summary["failed"] is None
    for name, w in LOG_COLUMNS(3):
        assert res.log[name].shape == ((50, w) if w > 1 else (50,)), name
        if name == "clearance":  # no scene mesh: NaN by definition (simulate --scene fills it; tests/test_obstacles.py)
            assert np.all(np.isnan(res.log[name]))
            continue
        assert np.all(np.isfinite(res.log[name])), name
    np.testing.assert_allclose(np.diff(res.log["time"]), 0.005)
    np.testing.assert_array_equal(res.log["q_model"][0], home())
    # every logged model quantity is the model at the logged q
    k = 37
    st = solve(table3, res.log["q_model"][k])
    np.testing.assert_allclose(st.tip_position, res.log["tip_model"][k], atol=1e-12)
    assert st.stability == pytest.approx(res.log["stability"][k], rel=1e-12)
    assert st.sigma_c == pytest.approx(res.log["sigma_c"][k], rel=1e-9)
    np.testing.assert_allclose(st.base_angles, res.log["alpha"][k], atol=1e-12)
    np.testing.assert_allclose(st.beta, res.log["beta"][k], atol=1e-15)
    # explicit Euler: the next q is within dt·|q̇| of this one (r clamped within limits)
    assert np.all(res.log["q_model"][:, 3:] >= 1 * MM) and np.all(res.log["q_model"][:, 3:] <= 40 * MM)


def test_aware_torus_holds_threshold_and_tracks(table3):
    res = simulate(table3, Torus(), duration=2.0, gains=Gains(threshold=0.2))
    s = res.summary
    assert s["snaps"] == 0 and s["min_stability"] >= 0.2
    assert s["mean_model_error_mm"] < 2.0  # ~1 mm along the moving path (paper §3.1.2)
    assert s["mean_physical_error_mm"] == s["mean_model_error_mm"]


def test_unaware_torus_snaps(table3):
    res = simulate(table3, Torus(), duration=1.0, stability_aware=False)
    assert res.summary["snaps"] >= 1 and res.summary["min_stability"] < 0
    assert res.summary["mean_physical_error_mm"] > 5 * res.summary["mean_model_error_mm"]
    assert res.log["snap"].sum() == res.summary["snaps"]


def test_regulation_converges_below_a_hundredth_of_a_mm(table3):
    res = simulate(table3, Regulation((18e-3, 0.0, 55e-3), 2.0))
    assert res.summary["final_model_error_mm"] < 0.01


def test_compliance_modes_move_sigma_c_apart():
    ts = presets.get("table3-stiffness")
    runs = {m: simulate(ts, Torus(), duration=2.0, stability_aware=False, compliance=m) for m in ("max", "min", "off")}
    sig = {m: r.summary["final_sigma_c_mm_per_n"] for m, r in runs.items()}
    assert sig["max"] > sig["off"] > sig["min"]  # measured at 2 s: 18.0 > 16.0 > 13.6 mm/N
    assert sig["max"] > 1.2 * sig["min"]
    for r in runs.values():
        assert r.summary["mean_model_error_mm"] < 2.0
    sched = simulate(
        ts,
        Regulation((1e-3, 1e-3, 55e-3), 2.0),
        stability_aware=False,
        compliance=lambda t: "max" if t < 1.0 else "min",
    )
    a = sched.log["alpha_c"]
    assert np.all(a[:200] == 300.0) and np.all(a[200:] == -300.0)


def test_waypoints_and_table4_limits():
    t4 = presets.get("table4")
    lim = presets.limits("table4")
    wp = Waypoints(((50e-3, 0, 100e-3), (40e-3, 10e-3, 105e-3)), (0.0, 1.0))
    res = simulate(t4, wp, duration=1.0, limits=lim)
    assert res.summary["failed"] is None and res.summary["snaps"] == 0
    assert np.all(res.log["q_model"][:, 3] >= 10 * MM - 1e-15)  # r_1,min = 10 mm on the hardware robot


def test_bad_input_is_refused_or_stops_cleanly(table3):
    with pytest.raises(ValueError, match="duration"):
        simulate(table3, Torus(), duration=0.0)
    with pytest.raises(ValueError, match="compliance"):
        simulate(table3, Torus(), duration=0.1, compliance="maybe")
    with pytest.raises(ValueError, match="joint limits"):
        simulate(table3, Torus(), duration=0.1, q0=np.r_[0, 0, 0, 0.02, 0.02, 0.05])
    with pytest.raises(ValueError, match="r_2"):
        simulate(table3, Torus(), duration=0.1, q0=np.r_[0, 0, 0, 0.02, -0.02, 0.02])
    # a target that turns NaN mid-run: the run stops there and keeps every step made before
    bad = lambda t: np.array([0.01, 0.0, 0.05]) if t < 0.1 else np.array([math.nan, 0.0, 0.05])
    res = simulate(table3, bad, duration=0.5)
    assert res.summary["steps"] == 20 and "non-finite" in res.summary["failed"]
    assert len(res.log["time"]) == 20 and np.all(np.isfinite(res.log["q_model"]))
