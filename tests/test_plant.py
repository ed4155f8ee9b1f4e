"""The physical robot (plant.py): continuation along stable branches, and snaps where the model says they must
happen — checked against the two-tube closed form (docs/model.md §3.3) and on the paper's unaware torus run."""

import math

import numpy as np
import pytest
from conftest import MM, full_overlap_pair, two_tube_c
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, minimize_scalar

from ctr_core import solve
from ctr_core.plant import Plant
from ctr_core.simulate import simulate
from ctr_core.trajectories import Torus


def base_relative_angle(c, length, theta_tip):
    """Closed-form model of two fully overlapping tubes without transmission: θ'' = c sin θ on [0, L] with
    θ(L) = θ_tip, θ'(L) = 0 (docs/model.md §3.3); returns θ(0), the relative actuator angle.  Independent scipy."""
    sol = solve_ivp(lambda s, y: [y[1], c * math.sin(y[0])], [length, 0.0], [theta_tip, 0.0], rtol=1e-12, atol=1e-13)
    return sol.y[0, -1]


def test_two_tube_fold_snap_matches_closed_form():
    length = 50 * MM  # λ = 1.73 > π/2: past the design limit, so rotating tube 2 must snap
    ts = full_overlap_pair(length)
    c = two_tube_c(*ts)
    fold = minimize_scalar(
        lambda t: -base_relative_angle(c, length, t), bounds=(1.0, math.pi), method="bounded", options={"xatol": 1e-10}
    )
    theta_fold, alpha_fold = fold.x, base_relative_angle(c, length, fold.x)
    assert math.pi < alpha_fold < 3.3  # the branch through θ_L < π ends beyond α = π

    r = np.array([0.0, length])  # β = (0, 0)
    plant = Plant(ts, np.r_[0.0, 2.0, r], budget=None)  # land within the call that leaves the branch
    plant.coincident = False  # drive the actuators directly
    da = 1e-3
    alpha = plant.alpha.copy()
    prev_rel = alpha[1] - alpha[0]
    event = None
    for k in range(1, 2000):
        cmd = alpha + np.array([0.0, k * da])
        event = plant.command(k * 0.005, r, cmd)
        if event is not None:
            break
        # before the snap the robot sits on the closed-form branch with θ_L < θ_fold
        rel_tip = plant.q[1] - plant.q[0]
        assert rel_tip < theta_fold + 1e-6
        assert base_relative_angle(c, length, rel_tip) == pytest.approx(cmd[1] - cmd[0], abs=2e-6)
        prev_rel = cmd[1] - cmd[0]
    assert event is not None
    rel = cmd[1] - cmd[0]
    # the snap happens at the first command past the closed-form fold (RK4 at 2 mm moves the fold by < 1e-5)
    assert prev_rel < alpha_fold + 1e-5 and rel > alpha_fold - 1e-5
    assert event.q_before[1] - event.q_before[0] == pytest.approx(theta_fold, abs=0.05)  # on the boundary
    # it lands on the other stable branch: same actuators, S > 0, and the closed-form θ_L beyond π
    after = solve(ts, plant.q, jacobian=False, compliance=False)
    np.testing.assert_allclose(after.base_angles, cmd, atol=1e-9)
    assert after.stability > 0 and after.stable and event.stability_after > 0
    theta_after = (plant.q[1] - plant.q[0]) % (2 * math.pi)
    expected = brentq(
        lambda t: base_relative_angle(c, length, t) - rel, 2 * math.pi - theta_fold + 1e-6, 2 * math.pi - 1e-9
    )
    assert theta_after == pytest.approx(expected, abs=1e-5)
    assert event.tip_jump > 5 * MM


def test_no_snap_along_a_stable_path():
    """Below the design limit (L < 45.4 mm) a full relative turn never snaps and stays on the closed form."""
    length = 40 * MM
    ts = full_overlap_pair(length)
    c = two_tube_c(*ts)
    r = np.array([0.0, length])
    plant = Plant(ts, np.r_[0.0, 0.0, r])
    plant.coincident = False
    for k in range(1, 158):
        cmd = np.array([0.0, 0.04 * k])  # 0 → 6.28 rad relative
        assert plant.command(k * 0.005, r, cmd) is None
        assert plant.stability > 0
        assert base_relative_angle(c, length, plant.q[1] - plant.q[0]) == pytest.approx(cmd[1], abs=2e-6)
    assert plant.events == []


def test_plant_follows_the_model_when_stable(table3):
    res = simulate(table3, Torus(duration=2.0), duration=1.0, stability_aware=True)
    assert res.summary["snaps"] == 0
    np.testing.assert_array_equal(res.log["q_physical"], res.log["q_model"])
    np.testing.assert_array_equal(res.log["error_physical"], res.log["error_model"])


def test_unaware_torus_snaps_where_model_stability_crosses_zero(table3):
    res = simulate(table3, Torus(), duration=1.0, stability_aware=False)
    L = res.log
    assert res.summary["snaps"] >= 1
    first = np.flatnonzero(L["stability"] <= 0)[0]
    assert res.snaps[0].time == pytest.approx(L["time"][first])  # declared when the model's S crosses 0
    assert np.all(L["error_physical"][:first] == L["error_model"][:first])  # identical until then
    for ev in res.snaps:
        k = int(round(ev.time / 0.005))  # the branch ended here; the landing search spans a few periods
        kl = int(round(ev.landed_time / 0.005))
        assert k < kl <= k + 10  # a snap in transit lasts at most 50 ms
        st = solve(table3, ev.q_after, jacobian=False, compliance=False)
        np.testing.assert_allclose(st.base_angles, L["alpha"][k], atol=1e-9)  # landed at that command
        assert st.stability > 0 and st.stable
        assert np.all(L["snapping"][k:kl] == 1) and L["snapping"][kl] == 0
        np.testing.assert_allclose(L["tip_physical"][k:kl], np.tile(ev.tip_before, (kl - k, 1)), atol=1e-12)
        # on landing it follows its new branch to the present command: same actuators as the model's
        now = solve(table3, L["q_physical"][kl], jacobian=False, compliance=False)
        np.testing.assert_allclose(now.base_angles, L["alpha"][kl], atol=1e-9)
        np.testing.assert_allclose(now.tip_position, L["tip_physical"][kl], atol=1e-12)
        assert now.stable and ev.tip_jump > 1 * MM
    # after the snap the physical robot is elsewhere while the model still believes it tracks
    assert np.min(L["error_physical"][-20:]) > 10 * np.max(L["error_model"][-20:])


def test_plant_rejects_bad_commands(table3):
    plant = Plant(table3, np.r_[0, 0, 0, 0.02, 0.02, 0.02])
    with pytest.raises(ValueError, match="finite"):
        plant.command(0.0, [0.02, 0.02, 0.02], [0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="invalid"):
        Plant(table3, np.r_[0, 0, 0, -0.02, 0.02, 0.02])


def test_the_plant_times_each_step_of_its_landing_search():
    """Each call that steps the landing search records (solves spent, wall seconds): the live loop paces the
    search with it (app/live/control/period.py).  A budget of 10 solves spreads the two-tube fold's search over
    several calls, each within the budget plus one Newton run."""
    from ctr_core.plant import MAX_ITER

    length = 50 * MM
    ts = full_overlap_pair(length)
    r = np.array([0.0, length])
    plant = Plant(ts, np.r_[0.0, 2.0, r], budget=10)
    plant.coincident = False
    alpha = plant.alpha.copy()
    seen = []
    for k in range(1, 4000):
        plant.last_search = None
        event = plant.command(k * 0.005, r, alpha + np.array([0.0, min(k, 1500) * 1e-3]))
        if plant.last_search is not None:
            seen.append(plant.last_search)
        if event is not None:
            break
    assert event is not None and len(seen) >= 2  # the search took several calls
    assert all(0 < solves <= 10 + MAX_ITER + 1 and seconds > 0.0 for solves, seconds in seen)
