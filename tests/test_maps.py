"""Batched (θ_2, θ_3) maps (maps.py, paper Fig. 5) equal the single-pose solves they batch."""

import numpy as np
import pytest

from ctr_core import presets, solve
from ctr_core.maps import relative_angle_map, wrap


def test_map_equals_single_solves(table3):
    r = np.array([18e-3, 21e-3, 19e-3])
    m = relative_angle_map(table3, r, resolution=13, compliance=True)
    assert m.stability.shape == (13, 13) and m.sigma_c.shape == (13, 13)
    rng = np.random.default_rng(3)
    for a, b in rng.integers(0, 13, size=(6, 2)):
        st = solve(table3, np.r_[0.0, m.theta2[a], m.theta3[b], r])
        assert m.stability[a, b] == pytest.approx(st.stability, rel=1e-12)
        assert m.stable[a, b] == st.stable
        assert m.sigma_c[a, b] == pytest.approx(st.sigma_c, rel=1e-12)
    # a common rotation changes nothing: the map is a function of the relative angles only
    st = solve(table3, np.r_[0.9, 0.9 + m.theta2[4], 0.9 + m.theta3[7], r], jacobian=False, compliance=False)
    assert st.stability == pytest.approx(m.stability[4, 7], rel=1e-9)
    # aligned tubes are the most stable, anti-aligned ones are not (TC8 ii)
    assert m.stable[6, 6] and m.stability[6, 6] == m.stability.max()
    assert not m.stable[0, 6] and not m.stable[6, 0]


def test_map_bad_input(table3):
    with pytest.raises(ValueError, match="r_1"):
        relative_angle_map(table3, [-0.01, 0.02, 0.02])
    with pytest.raises(ValueError, match="pair must name"):
        relative_angle_map(table3, [0.02] * 3, pair=(2, 4))
    with pytest.raises(ValueError, match="relative must be 2"):
        relative_angle_map(table3, [0.02] * 3, relative=[0.1])
    with pytest.raises(ValueError, match="resolution"):
        relative_angle_map(table3, [0.02] * 3, resolution=1)
    np.testing.assert_allclose(wrap([3 * np.pi / 2, -3 * np.pi / 2, 0.1]), [-np.pi / 2, np.pi / 2, 0.1])


def test_two_tubes_give_a_curve_and_more_tubes_a_chosen_pair():
    """Each grid point is the model at that pose: θ_2 alone for two tubes; for four tubes (θ_2, θ_4) with θ_3 held."""
    t3 = presets.get("table3")
    two = t3.__class__(t3.tubes[1:])  # the middle and outer tubes of Table 3
    m = relative_angle_map(two, [0.02, 0.02], resolution=9, compliance=True)
    assert m.stability.shape == (9, 1) and m.pair == (2,)
    for a in (0, 4, 7):
        st = solve(two, np.r_[0.0, m.theta2[a], 0.02, 0.02])
        assert m.stability[a, 0] == pytest.approx(st.stability, rel=1e-12)
        assert m.sigma_c[a, 0] == pytest.approx(st.sigma_c, rel=1e-12)
    from ctr_core import tubefile

    four = tubefile.from_dict(
        {
            "name": "four",
            "tube": [
                {
                    "outer_diameter_mm": 0.8,
                    "inner_diameter_mm": 0.6,
                    "length_mm": 180,
                    "straight_length_mm": 120,
                    "curvature_per_m": 20,
                    "r_min_mm": 1,
                    "r_max_mm": 40,
                },
                *[
                    {
                        **dict(
                            zip(
                                (
                                    "outer_diameter_mm",
                                    "inner_diameter_mm",
                                    "length_mm",
                                    "straight_length_mm",
                                    "curvature_per_m",
                                ),
                                row,
                            )
                        ),
                        "r_min_mm": 1,
                        "r_max_mm": 40,
                    }
                    for row in ((1.1, 1.0, 150, 100, 25), (1.4, 1.3, 100, 60, 15), (1.7, 1.6, 50, 25, 10))
                ],
            ],
        }
    )[0]
    r = [0.02, 0.018, 0.015, 0.012]
    m = relative_angle_map(four, r, resolution=7, pair=(2, 4), relative=[0.0, 0.5, 0.0])
    assert m.stability.shape == (7, 7)
    for a, b in ((0, 3), (5, 1), (6, 6)):
        st = solve(four, np.r_[0.0, m.theta2[a], 0.5, m.theta3[b], r], jacobian=False, compliance=False)
        assert m.stability[a, b] == pytest.approx(st.stability, rel=1e-12)
