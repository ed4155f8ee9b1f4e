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
    with pytest.raises(ValueError, match="3 tubes"):
        relative_angle_map(presets.get("table3").__class__(presets.get("table3").tubes[:2]), [0.02, 0.02])
    with pytest.raises(ValueError, match="resolution"):
        relative_angle_map(table3, [0.02] * 3, resolution=1)
    np.testing.assert_allclose(wrap([3 * np.pi / 2, -3 * np.pi / 2, 0.1]), [-np.pi / 2, np.pi / 2, 0.1])
