"""The tube-set design check (ctr_core/snapcheck.py): the two-tube closed form of docs/model.md §3.3 against the
kernel's S, and the verdicts on the shipped robots."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ctr_core import Tube, TubeSet, presets, solve
from ctr_core.joints import JointLimits
from ctr_core.snapcheck import snap_check, two_tube_closed_form

MM = 1e-3


def pair(k1=15.0, k2=8.0, l1=160, l2=110, ls1=110, ls2=80):
    return TubeSet((Tube(1.0 * MM, 0.8 * MM, l1 * MM, ls1 * MM, k1), Tube(1.6 * MM, 1.3 * MM, l2 * MM, ls2 * MM, k2)))


@pytest.mark.parametrize(
    "k1, k2, r", [(15.0, 8.0, (30.0, 30.0)), (30.0, 25.0, (20.0, 45.0)), (30.0, 25.0, (5.0, 60.0))]
)
def test_two_tube_closed_form_is_the_kernels_S_at_opposed_tips(k1, k2, r):
    ts = pair(k1, k2, l1=200, l2=150, ls1=120, ls2=80)
    r = np.array(r) * MM
    cf = two_tube_closed_form(ts, r)
    assert cf["coupled_length_m"] > 0
    S = solve(ts, np.r_[0.0, math.pi, r], max_step=2.5e-4).stability
    assert cf["stability_at_pi"] == pytest.approx(S, abs=1e-5)
    # the critical length is where S(π) crosses zero: λ tan λ = L/ℓ_eff at L = L_c
    lc, le, c = cf["critical_length_m"], cf["l_eff_m"], cf["c_per_m2"]
    assert math.sqrt(c) * le * math.tan(math.sqrt(c) * lc) == pytest.approx(1.0, rel=1e-9)
    assert cf["snaps"] == (S < 0)


def test_verdicts_on_the_shipped_robots():
    t3 = snap_check(presets.get("table3"), presets.limits("table3"))
    assert t3.can_snap and t3.worst.min_stability < 0
    # the paper's §4.1 robot snaps too, but not at its longest exposed lengths: the grid over r finds it
    t4 = snap_check(presets.get("table4"), presets.limits("table4"))
    assert t4.can_snap and not t4.longest.can_snap
    st = snap_check(presets.get("table3-stiffness"), presets.limits("table3-stiffness"))
    assert not st.can_snap and st.worst.min_stability > 0 and "Snap-free" in st.summary()
    # the lowest S it reports is the kernel's S at that pose
    w = t3.worst
    q = np.r_[0.0, w.angles_at_min, w.r]
    assert solve(presets.get("table3"), q).stability == pytest.approx(w.min_stability, rel=1e-9)


def test_two_tubes_that_barely_overlap_are_snap_free_and_say_so():
    c = snap_check(pair(), JointLimits((1e-3, 1e-3), (40e-3, 40e-3)))
    assert not c.can_snap and "Two tubes (closed form)" in c.summary()
    assert c.worst.two_tube["coupled_length_m"] < c.worst.two_tube["critical_length_m"]


def test_the_api_checks_a_tube_file_without_applying_it(app):
    import httpx

    from ctr_core import tubefile

    text = tubefile.dumps(presets.get("table3"), presets.limits("table3"))
    with httpx.Client(base_url=app.api_url, timeout=120.0) as c:
        before = c.get("/api/state").json()["preset"]
        r = c.post("/api/robot/check", content=text, headers={"content-type": "application/toml"})
        assert r.status_code == 200, r.text
        j = r.json()
        assert j["valid"] and j["can_snap"] and j["lowest"]["min_stability"] < 0 and j["tubes"] == 3
        bad = text.replace("length_mm = 150.0", "length_mm = -150.0", 1)
        r = c.post("/api/robot/check", content=bad, headers={"content-type": "application/toml"})
        assert r.status_code == 422 and "tube 1" in r.json()["detail"]
        assert c.get("/api/state").json()["preset"] == before  # nothing applied
