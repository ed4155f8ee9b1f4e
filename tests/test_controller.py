"""WDLS controller objectives (paper eqs 6–20) and short closed loops on the model."""

import math

import numpy as np
import pytest

from ctr_core import presets, solve
from ctr_core.controller import (
    Gains,
    JointLimits,
    damping_weight,
    joint_limit_weight,
    stability_weight,
    step,
    tracking_velocity,
)
from ctr_core.trajectories import Regulation, Torus, Waypoints

HOME = np.array([0, 0, 0, 0.02, 0.02, 0.02])


def test_tracking_velocity_follows_table2_profile():
    g = Gains().to_array()
    p = np.zeros(3)
    for dist, speed in [(0.5e-3, 0.013), (1e-3, 0.013), (3e-3, 0.013 + (0.1 - 0.013) * 0.5), (5e-3, 0.1), (20e-3, 0.1)]:
        xd, ne = tracking_velocity(p, np.array([dist, 0, 0]), g)
        assert ne == pytest.approx(dist)
        np.testing.assert_allclose(xd, [speed, 0, 0], rtol=1e-12)
    xd, _ = tracking_velocity(p, np.array([5e-9, 0, 0]), g)  # inside the converged radius ρ = 1e-8 m
    assert np.all(xd == 0)


def test_weights_match_equations():
    g = Gains()
    wD = damping_weight(3, g.to_array())
    np.testing.assert_allclose(wD, [0.1 * (180 / (2 * math.pi)) ** 2] * 3 + [0.1 * 5e8] * 3)
    lim = JointLimits.uniform(3, 1e-3, 40e-3).to_array()
    q = np.r_[0, 0, 0, 0.0205, 0.03, 0.002]
    wJ = joint_limit_weight(q, lim, g.to_array())
    assert np.all(wJ[:3] == 20.0)  # no rotational limits: α_J (1 + 0)
    h = 1e-9
    for i in range(3):
        r = q[3 + i]
        Jf = lambda r: 0.25 * (39e-3) ** 2 / ((40e-3 - r) * (r - 1e-3))
        dJ = (Jf(r + h) - Jf(r - h)) / (2 * h)
        assert wJ[3 + i] == pytest.approx(20.0 * (1 + abs(dJ)), rel=1e-5)
    assert wJ[3] == pytest.approx(20.0, rel=1e-3)  # mid-range: gradient ≈ 0
    ws, capped = stability_weight(1.0, g.to_array())
    assert ws == pytest.approx(math.e - 1) and not capped
    assert stability_weight(1e-4, g.to_array()) == (1e12, True)  # overflow → the cap
    assert stability_weight(-0.5, g.to_array()) == (1e12, True)  # at or below S*: the cap
    assert stability_weight(0.6, g.replace(threshold=0.5).to_array())[0] == pytest.approx(math.expm1(10))


def test_read_only_and_strided_inputs_reuse_the_compiled_kernels(table3):
    """solve() and step() copy q and the target: a read-only array (a Solution's tip) or a strided one would be
    another signature, which numba compiles for seconds (12 s for wdls_step) in the middle of a script."""
    from ctr_core.controller.wdls import wdls_step
    from ctr_core.kinematics.kernel import kernel_packed

    target = np.array([0.0, -0.03, 0.04])
    solve(table3, HOME)
    step(table3, HOME, target)
    kernels, steps = len(kernel_packed.signatures), len(wdls_step.signatures)
    read_only = HOME.copy()
    read_only.flags.writeable = False
    strided = np.repeat(HOME, 2)[::2]
    tip = solve(table3, read_only).tip_position
    assert not tip.flags.writeable  # the case a script meets: a solved tip as the next target
    solve(table3, strided)
    step(table3, read_only, tip)
    step(table3, strided, tip[::1])
    assert (len(kernel_packed.signatures), len(wdls_step.signatures)) == (kernels, steps)


def test_zero_error_gives_zero_step(table3):
    tip = solve(table3, HOME).tip_position
    r = step(table3, HOME, tip, stability_aware=False)
    assert r.error == 0.0
    np.testing.assert_array_equal(r.qdot, 0.0)
    # stability-aware: no tracking part; what remains is q̇_s = A W_S v_S (eq 23), tiny far from S*
    r = step(table3, HOME, tip, stability_aware=True)
    assert r.norm_qdot_r == 0.0
    assert np.linalg.norm(r.qdot) == pytest.approx(r.norm_qdot_s, rel=1e-12)
    assert r.norm_qdot_s < 1e-4


def test_stability_weight_vanishes_far_from_threshold_and_zero_gain_disables(table3):
    target = np.array([0.01, -0.03, 0.04])
    unaware = step(table3, HOME, target, stability_aware=False)
    off = step(table3, HOME, target, stability_aware=True, gains=Gains(aS=0.0))
    # S = 13 at home: W_S = e^(1/13) − 1 ≈ 0.08 only adds damping; with α_S = 0 the preferred velocity is zero
    assert off.w_s == pytest.approx(math.expm1(1 / 13.091), rel=1e-3)
    assert off.phi_rotation == 0.0 and off.phi_translation == 0.0
    np.testing.assert_allclose(off.qdot, unaware.qdot, rtol=1e-2, atol=1e-12)
    zero_c = step(table3, HOME, target, stability_aware=False, compliance=True, gains=Gains(aC=0.0, kC=0.0))
    np.testing.assert_allclose(zero_c.qdot, unaware.qdot, rtol=1e-12, atol=1e-15)


def test_gradient_of_stability_points_uphill(table3):
    """Near S* the instability-avoidance term dominates and q̇ ascends S (eq 16)."""
    q = np.array([0.0, 1.9, 0.0, 0.02, 0.02, 0.02])  # S ≈ 0.3
    s0 = solve(table3, q, jacobian=False, compliance=False).stability
    tip = solve(table3, q).tip_position
    r = step(table3, q, tip, gains=Gains(threshold=s0 - 0.05))
    assert r.phi_rotation > 0.9
    s1 = solve(table3, q + 1e-3 * r.qdot / np.linalg.norm(r.qdot), jacobian=False, compliance=False).stability
    assert s1 > s0


def simulate(tubes, traj, duration, aware=True, compliance=False, gains=None, limits=None):
    """Closed loop on the model (ctr_core.simulate): final q, and S, error, σ_C and r per step."""
    from ctr_core.simulate import simulate as run

    mode = "off" if not compliance else ("min" if gains is not None and gains.aC < 0 else "max")  # sign of α_C
    res = run(tubes, traj, duration=duration, stability_aware=aware, compliance=mode, gains=gains, limits=limits)
    L = res.log
    return L["q_model"][-1], L["stability"], L["error_model"], L["sigma_c"], L["q_model"][:, 3:]


def test_held_reachable_target_converges(table3):
    target = np.array([5e-3, -25e-3, 50e-3])
    q, S, err, _, _ = simulate(table3, Regulation(tuple(target)), 3.0)
    assert err[-1] < 1e-5  # < 0.01 mm while holding a point (paper §3.1.2)
    assert np.all(S > 0)


def test_stability_aware_torus_stays_stable_and_unaware_goes_unstable(table3):
    _, S_aw, err_aw, _, _ = simulate(table3, Torus(), 4.0, aware=True)
    _, S_un, _, _, _ = simulate(table3, Torus(), 4.0, aware=False)
    assert S_aw.min() > 0
    assert S_un.min() < 0
    assert np.mean(err_aw[200:]) < 2e-3  # ~1 mm along the moving path


def test_joint_limits_are_never_crossed(table3):
    # a target far beyond the reach of r_max drives r into its limit
    lim = JointLimits.uniform(3, 1e-3, 25e-3)
    _, _, _, _, rs = simulate(table3, Regulation((0.0, -0.02, 0.12)), 1.5, limits=lim)
    assert rs.min() >= 1e-3 and rs.max() <= 25e-3
    assert rs.max() > 24e-3  # it did push against the limit


def test_compliance_objective_moves_sigma_c(table3):
    tubes = presets.get("table3-stiffness")
    p = (1e-3, 1e-3, 55e-3)
    runs = {}
    for ac in (300.0, 0.0, -300.0):
        _, _, err, sig, _ = simulate(tubes, Regulation(p), 2.0, aware=False, compliance=True, gains=Gains(aC=ac))
        runs[ac] = sig[-1]
        assert err[-1] < 1e-4
    assert runs[300.0] > 1.05 * runs[0.0]  # maximising is fast here (+48 % in 2 s)
    assert runs[-300.0] < runs[0.0]  # minimising is slow near this point (−1.3 % in 2 s)


def test_bad_controller_input(table3):
    with pytest.raises(ValueError, match="target"):
        step(table3, HOME, [float("nan"), 0, 0])
    with pytest.raises(ValueError, match="shape"):
        step(table3, HOME[:5], [0, 0, 0.05])
    with pytest.raises(ValueError, match="psi_2L"):
        step(table3, np.r_[0, np.inf, 0, 0.02, 0.02, 0.02], [0, 0, 0.05])
    with pytest.raises(ValueError, match="gain a0"):
        Gains(a0=float("inf"))
    with pytest.raises(ValueError, match="joint limits"):
        JointLimits.uniform(3, 0.02, 0.01)


def test_trajectories():
    tor = Torus()
    np.testing.assert_allclose(tor(0.0), [18e-3, 0, 55e-3], atol=1e-15)
    np.testing.assert_allclose(tor(2.5), [0, 15e-3, 55e-3 + 3e-3 * math.sin(5 * math.pi / 2)], atol=1e-12)
    w = Waypoints(((0, 0, 0.05), (0.01, 0, 0.05)), (0.0, 1.0))
    np.testing.assert_allclose(w(0.5), [0.005, 0, 0.05])
    with pytest.raises(ValueError):
        Torus(duration=0.0)
    with pytest.raises(ValueError):
        Regulation((0, float("inf"), 0))
