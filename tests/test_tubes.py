"""Tubes, presets, joints and the bad-input contract: a clear ValueError that names what is wrong."""

import math

import numpy as np
import pytest
from conftest import MM, tube

from ctr_core import Tube, TubeSet, presets, solve
from ctr_core.joints import beta_from_r, beta_jacobian, r_from_beta

GOOD = dict(outer_diameter=1.1e-3, inner_diameter=1.0e-3, length=0.15, straight_length=0.1, curvature=30.0)


def test_tube_stiffnesses_match_the_spec_numbers():
    t = Tube(**GOOD)
    assert t.second_moment == pytest.approx(2.2781455e-14, rel=1e-7)
    assert t.bending_stiffness == pytest.approx(1.1390728e-3, rel=1e-7)
    assert t.torsional_stiffness == pytest.approx(8.564457e-4, rel=1e-6)
    assert t.torsional_stiffness == pytest.approx(t.bending_stiffness / 1.33, rel=1e-12)


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("inner_diameter", 1.1e-3, "inner_diameter"),
        ("inner_diameter", 1.2e-3, "inner_diameter"),
        ("straight_length", 0.2, "straight_length"),
        ("length", float("nan"), "length"),
        ("curvature", float("inf"), "curvature"),
        ("curvature", -1.0, "curvature"),
        ("outer_diameter", -1e-3, "outer_diameter"),
        ("youngs_modulus", 0.0, "youngs_modulus"),
        ("poisson_ratio", 0.6, "poisson_ratio"),
        ("length", "long", "length"),
    ],
)
def test_invalid_tube_is_refused_with_the_field_named(field, value, match):
    with pytest.raises(ValueError, match=match):
        Tube(**{**GOOD, field: value})


def test_tubes_that_do_not_nest_are_refused():
    inner = tube("T2", length=0.1, straight_length=0.06, curvature=30.0)
    outer = tube("T1", length=0.15, straight_length=0.1, curvature=30.0)
    with pytest.raises(ValueError, match="do not nest"):
        TubeSet((inner, outer))
    with pytest.raises(ValueError, match="do not nest"):
        solve([inner, outer], [0, 0, 0.01, 0.01])
    with pytest.raises(ValueError, match="at least one"):
        TubeSet(())
    with pytest.raises(ValueError, match="not a Tube"):
        TubeSet((inner, "tube"))


def test_tube_is_frozen():
    t = Tube(**GOOD)
    with pytest.raises(Exception):
        t.length = 1.0  # type: ignore[misc]


def test_presets():
    assert presets.names()[:3] == ("table3", "table3-stiffness", "table4")  # then any registered in this process
    t3 = presets.get("table3")
    assert [t.curvature for t in t3] == [30.0, 30.0, 30.0]
    assert [t.curvature for t in presets.get("table3-stiffness")] == [10.0, 12.0, 22.0]
    t4 = presets.get("table4")
    assert t4[0].outer_diameter == pytest.approx(1.2446e-3) and t4[2].length == pytest.approx(0.1623)
    for name in presets.names():
        ts = presets.get(name)
        assert all(t.youngs_modulus == 50e9 and t.poisson_ratio == 0.33 for t in ts)
    with pytest.raises(ValueError, match="unknown preset"):
        presets.get("table9")


def test_solve_takes_a_plain_list_of_tubes():
    ts = presets.get("table3")
    q = [0.1, 0.2, 0.3, 0.01, 0.02, 0.03]
    a, b = solve(ts, q), solve(list(ts.tubes), q)
    np.testing.assert_array_equal(a.tip_position, b.tip_position)


def test_joint_maps_round_trip_for_any_n():
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 5):
        L = rng.uniform(0.05, 0.4, n)
        r = rng.uniform(0, 0.01, n)
        beta = beta_from_r(L, r)
        np.testing.assert_allclose(r_from_beta(L, beta), r, atol=1e-15)
        h = 1e-6
        for k in range(n):
            dr = np.zeros(n)
            dr[k] = h
            np.testing.assert_allclose((beta_from_r(L, r + dr) - beta) / h, beta_jacobian(n)[:, k], atol=1e-8)


def test_home_beta_of_table3():
    np.testing.assert_allclose(
        beta_from_r(np.array([0.15, 0.1, 0.05]), np.array([0.02, 0.02, 0.02])) / MM, [-90, -60, -30], atol=1e-12
    )


@pytest.mark.parametrize(
    "q,match",
    [
        ([0, 0, 0, 0.02, 0.02], r"shape \(6,\)"),
        ([[0, 0, 0, 0.02, 0.02, 0.02]], r"shape \(6,\)"),
        ([0, float("nan"), 0, 0.02, 0.02, 0.02], "psi_2L"),
        ([0, 0, 0, 0.02, float("inf"), 0.02], "r_2"),
        ([0, 0, 0, -0.001, 0.02, 0.02], "r_1 .* negative"),
        ([0, 0, 0, 0.02, 0.02, 0.06], "tube 3 .* too short"),
        ([0, 0, 0, 0.12, 0.02, 0.02], "tube 1 .* too short"),
        ([1e300, 0, 0, 0.02, 0.02, 0.02], "psi_1L .* beyond"),  # cos/sin of 1e300 rad: a wrong S, silently
        ([0, 0, -2e4, 0.02, 0.02, 0.02], "psi_3L .* beyond"),
    ],
)
def test_bad_joints_are_refused_with_a_clear_message(table3, q, match):
    with pytest.raises(ValueError, match=match):
        solve(table3, q)


def test_r_zero_is_valid(table3):
    st = solve(table3, [0, 0, 0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(st.tip_position, 0, atol=1e-15)
    st = solve(table3, [0, 0, 0, 0.0, 0.02, 0.02])  # tubes 1 and 2 end together
    assert math.isfinite(st.stability) and np.all(np.isfinite(st.jacobian))


def test_bad_solver_options(table3):
    q = [0, 0, 0, 0.02, 0.02, 0.02]
    with pytest.raises(ValueError, match="max_step"):
        solve(table3, q, max_step=0.0)
    with pytest.raises(ValueError, match="max_step"):
        solve(table3, q, max_step=1e-9)  # once 37 s of RK4 steps; now refused at once
    for bad in ("0.002", True, None):
        with pytest.raises(ValueError, match="max_step"):
            solve(table3, q, max_step=bad)
    with pytest.raises(ValueError, match="smoothing"):
        solve(table3, q, smoothing=-1e-3)


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("curvature", 1e6, "curvature .* outside"),  # once a NaN tip with no error
        ("outer_diameter", 1e200, "outer_diameter .* outside"),  # once OverflowError
        ("outer_diameter", 1e-200, "outer_diameter .* outside"),  # once ZeroDivisionError
        ("inner_diameter", 1.0995e-3, "inner_diameter .* wall"),
        ("curvature", "5", "curvature must be a number"),  # no strings
        ("length", True, "length must be a number"),  # no bools
        ("youngs_modulus", float("inf"), "youngs_modulus must be finite"),
        ("poisson_ratio", 0.5, "poisson_ratio"),
    ],
)
def test_physically_meaningless_tubes_are_value_errors(field, value, match):
    kw = dict(outer_diameter=1.1e-3, inner_diameter=1.0e-3, length=0.15, straight_length=0.1, curvature=30.0)
    kw[field] = value
    with pytest.raises(ValueError, match=match):
        Tube(**kw)


@pytest.mark.parametrize("name", [["table3"], 3, None, "table5"])
def test_unknown_presets_are_value_errors(name):
    with pytest.raises(ValueError, match="preset"):
        presets.get(name)


def test_the_widest_valid_tube_still_gives_finite_numbers():
    """The edges of TUBE_RANGES stay finite through the model (the ranges are there to keep it so)."""
    t = Tube(outer_diameter=1e-3, inner_diameter=0.9e-3, length=0.2, straight_length=0.0, curvature=1e4)
    st = solve([t], [0.0, 0.01], max_step=1e-5)
    assert np.all(np.isfinite(st.tip_position)) and math.isfinite(st.stability)
