"""The robot under a tip load (ctr_core/kinematics/loaded.py, docs/model.md §5.1) against the independent scipy
reference (tests/reference.py: DOP853 + MINPACK on its own loaded IVP), its small-load limit C_f·f, and the held
actuators."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import MM, random_stable_poses
from reference import _pass as reference_pass
from reference import loaded_equilibrium as reference_equilibrium

from ctr_core import LoadedState, Tube, TubeSet, solve
from ctr_core.kinematics.integrate import s_tip, segment_steps
from ctr_core.kinematics.loaded import loaded_pass
from ctr_core.kinematics.rhs import breakpoints


def random_loads(rng, count, f_max=1.0):
    d = rng.normal(size=(count, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    return d * rng.uniform(0.05, f_max, size=(count, 1))


def tube(od_mm, id_mm, length_mm, straight_mm, kappa):
    return Tube(od_mm * MM, id_mm * MM, length_mm * MM, straight_mm * MM, kappa)


def four_tubes():
    return TubeSet(
        (
            tube(0.9, 0.7, 180, 120, 14.0),
            tube(1.3, 1.1, 150, 100, 10.0),
            tube(1.8, 1.5, 110, 80, 6.0),
            tube(2.4, 2.0, 80, 60, 3.0),
        )
    )


def two_tubes():
    return TubeSet((tube(1.0, 0.8, 160, 110, 15.0), tube(1.6, 1.3, 110, 80, 8.0)))


def test_zero_load_is_the_unloaded_robot(table3):
    q = random_stable_poses(table3, 1, seed=3)[0]
    st = solve(table3, q)
    ld = solve(table3, q, tip_force=(0.0, 0.0, 0.0))
    assert isinstance(ld, LoadedState) and ld.iterations == 0
    np.testing.assert_array_equal(ld.q, q)
    np.testing.assert_allclose(ld.tip_position, st.tip_position, atol=1e-15)
    np.testing.assert_allclose(ld.tip_rotation, st.tip_rotation, atol=1e-14)
    np.testing.assert_allclose(ld.backbone, st.backbone, atol=1e-15)
    np.testing.assert_allclose(ld.base_angles, st.base_angles, atol=1e-15)
    assert np.all(ld.deflection == 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_loaded_solve_matches_the_reference_at_random_poses_and_loads_up_to_1N(table3, seed):
    """Random stable poses (S > 0.5) and loads of 0.05–1 N: where the reference finds the equilibrium ours is the
    same point; where ours finds none (the robot would snap under that load) the reference finds none either."""
    rng = np.random.default_rng(100 + seed)
    solved = 0
    for q, f in zip(random_stable_poses(table3, 6, seed=seed), random_loads(rng, 6)):
        tau = rng.normal(size=3) * 2e-3 if seed == 2 else np.zeros(3)  # a tip moment too (N·m about the tip)
        try:
            ld = solve(table3, q, tip_force=f, tip_moment=tau)
        except ValueError as exc:
            assert "no equilibrium under the tip load" in str(exc)
            with pytest.raises(RuntimeError, match="did not converge"):
                reference_equilibrium(table3, q, f, tau)
            continue
        solved += 1
        p, R, psi, _alpha = reference_equilibrium(table3, q, f, tau)
        assert np.linalg.norm(ld.deflection) > 1e-4  # the load does bend the robot (0.1 mm or more)
        np.testing.assert_allclose(ld.tip_position, p, atol=1e-5)  # the bar; we see about 1e-8 m
        np.testing.assert_allclose(ld.tip_rotation, R, atol=1e-5)
        np.testing.assert_allclose(ld.q[:3], psi, atol=1e-5)
    assert solved >= 4


@pytest.mark.parametrize("tubes", [two_tubes, four_tubes], ids=["2 tubes", "4 tubes"])
def test_loaded_solve_matches_the_reference_for_other_tube_counts(tubes):
    ts = tubes()
    n = ts.n
    rng = np.random.default_rng(7)
    r = np.array([30.0, 25.0, 20.0, 15.0][:n]) * MM
    for _ in range(2):
        q = np.r_[rng.uniform(-0.5, 0.5, n), r]
        f = random_loads(rng, 1, 0.5)[0]
        ld = solve(ts, q, tip_force=f)
        p, R, psi, _alpha = reference_equilibrium(ts, q, f)
        np.testing.assert_allclose(ld.tip_position, p, atol=1e-5)
        np.testing.assert_allclose(ld.q[:n], psi, atol=1e-5)


def test_the_actuators_are_held_where_the_unloaded_robot_has_them(table3):
    """α of the loaded equilibrium, integrated again from its own (ψ_L, tip wrench) by the same pass, equals the
    unloaded robot's α at q to 1e-9 rad; the reference model integrating our solution agrees to its own accuracy."""
    rng = np.random.default_rng(5)
    for q, f in zip(random_stable_poses(table3, 3, seed=11, s_min=3.0), random_loads(rng, 3, 0.3)):
        un = solve(table3, q)
        ld = solve(table3, q, tip_force=f)
        P = table3.params
        beta = np.array(un.beta)
        bps = breakpoints(P, beta, max(s_tip(P, beta), 0.0), 0.0)
        steps = segment_steps(P, beta, bps, 2e-3, 0.0)
        w = ld.tip_wrench
        alpha, R0, _p0, _s, _y = loaded_pass(
            P, ld.q[:3].copy(), beta, w[:3].copy(), w[3:].copy(), bps, steps, bps.shape[0] - 1, False
        )
        np.testing.assert_allclose(alpha, un.base_angles, atol=1e-9)
        np.testing.assert_allclose(R0.T @ w[:3], f, atol=1e-9)  # the tip-frame force is the base-frame load
        np.testing.assert_allclose(ld.base_angles, un.base_angles, atol=1e-12)  # what it reports as held
        _R, _p, a_ref = reference_pass(table3, ld.q[:3], q[3:], w[:3], w[3:], 1e-11, 1e-13)
        _R, _p, a_ref0 = reference_pass(table3, q[:3], q[3:], np.zeros(3), np.zeros(3), 1e-11, 1e-13)
        np.testing.assert_allclose(a_ref, a_ref0, atol=1e-6)  # RK4 at 2 mm vs DOP853: about 2e-7 rad


def test_small_loads_give_the_compliance_prediction(table3):
    rng = np.random.default_rng(8)
    for q in random_stable_poses(table3, 3, seed=21, s_min=3.0):
        un = solve(table3, q)
        for f in random_loads(rng, 2, 1.0):
            f = f / np.linalg.norm(f) * 1e-4
            ld = solve(table3, q, tip_force=f)
            lin = un.compliance_force @ f
            assert np.linalg.norm(ld.deflection - lin) <= 1e-3 * np.linalg.norm(lin)
            np.testing.assert_allclose(ld.linear_deflection, lin, rtol=1e-12)


@pytest.mark.slow
def test_a_load_past_a_fold_is_refused_and_the_reference_finds_no_equilibrium_either(table3):
    """At this pose (S = 4.5) the robot carries 0.6 of this 0.67 N load and snaps before 0.75 of it."""
    q = np.array([-0.53337658, 0.33451826, 1.08916706, 21.143208 * MM, 12.016636 * MM, 37.278356 * MM])
    f = np.array([0.23151445, 0.62555397, 0.06040886])
    assert np.linalg.norm(solve(table3, q, tip_force=0.6 * f).deflection) > 7e-3
    with pytest.raises(ValueError, match="no equilibrium under the tip load"):
        solve(table3, q, tip_force=f)
    with pytest.raises(RuntimeError, match="did not converge"):
        reference_equilibrium(table3, q, f, ramp=32)


def test_a_large_load_is_not_its_linear_prediction(table3):
    """At 1 N the deflection differs from C_f·f by more than 10 % (the point of an exact loaded solve)."""
    q = np.array([0.1, 0.5, -0.3, 21 * MM, 19.5 * MM, 20 * MM])
    ld = solve(table3, q, tip_force=(0.3, -0.8, 0.2) / np.linalg.norm((0.3, -0.8, 0.2)))
    lin = ld.linear_deflection
    assert np.linalg.norm(ld.deflection - lin) > 0.1 * np.linalg.norm(lin)
    p, _R, _psi, _a = reference_equilibrium(table3, ld.unloaded.q, ld.tip_force)
    np.testing.assert_allclose(ld.tip_position, p, atol=1e-5)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(tip_force=(np.nan, 0, 0)), "tip_force must be 3 finite numbers"),
        (dict(tip_force=(1, 2)), "tip_force must be 3 finite numbers"),
        (dict(tip_force="up"), "tip_force must be 3"),
        (dict(tip_force=(0, 0, 1e3)), "beyond ±100 N"),
        (dict(tip_moment=(0, np.inf, 0)), "tip_moment must be 3 finite numbers"),
        (dict(tip_force=(0, 0.1, 0), smoothing=1e-3), "sharp model only"),
    ],
)
def test_bad_loads_are_refused_with_a_clear_message(table3, kwargs, words):
    q = np.array([0.1, 0.5, -0.3, 21 * MM, 19.5 * MM, 20 * MM])
    with pytest.raises(ValueError, match=words):
        solve(table3, q, **kwargs)


def _shortened(ts: TubeSet, a: float) -> TubeSet:
    """The tube set with tube 1 shortened by a [m] at its distal end (its straight part and actuator unchanged)."""
    t1 = ts.tubes[0]
    assert a <= t1.length - t1.straight_length  # the cut stays in the curved part
    first = Tube(
        t1.outer_diameter, t1.inner_diameter, t1.length - a, t1.straight_length, t1.curvature,
        t1.youngs_modulus, t1.poisson_ratio,
    )  # fmt: skip
    return TubeSet((first, *ts.tubes[1:]))


def _arc(R, psi1: float, kappa: float, a: float) -> np.ndarray:
    """The chord (3,) [m] of tube 1's unloaded constant-curvature stretch of length a beyond a frame R (3,3):
    body curvature u = κ (cos ψ_1, sin ψ_1, 0) about the unit axis w, so ∫₀ᵃ exp(ŵ κσ) e3 dσ =
    sin(κa)/κ e3 + (1 − cos κa)/κ w × e3 (w ⊥ e3)."""
    w = np.array([np.cos(psi1), np.sin(psi1), 0.0])
    e3 = np.array([0.0, 0.0, 1.0])
    return R @ (np.sin(kappa * a) / kappa * e3 + (1.0 - np.cos(kappa * a)) / kappa * np.cross(w, e3))


@pytest.mark.parametrize("a_mm", [2.0, 4.0, 7.5])
@pytest.mark.slow
def test_a_load_back_from_the_tip_is_the_shortened_robot_tip_loaded_and_its_free_arc(table3, a_mm):
    """A force a back from the tip (on tube 1's stretch beyond tube 2) against an independent construction: the
    stretch beyond the load carries nothing, so it is a rigid arc on the loaded frame there, and the robot up to
    the load is tube 1 shortened by a with the force on its tip, solved by the reference (DOP853 + MINPACK)."""
    a = a_mm * MM
    rng = np.random.default_rng(int(a_mm * 10))
    kappa = table3.tubes[0].curvature
    checked = 0
    for q, f in zip(random_stable_poses(table3, 12, seed=21, s_min=1.0), random_loads(rng, 12, 0.5)):
        if q[3] - q[4] < a + 1e-3:  # the load must sit on tube 1 alone
            continue
        ld = solve(table3, q, tip_force=f, load_from_tip=a)
        short = np.r_[q[:3], q[3] - a, q[4:]]
        p, R, psi, _alpha = reference_equilibrium(_shortened(table3, a), short, f)
        expected = p + _arc(R, psi[0], kappa, a)
        assert np.linalg.norm(ld.deflection) > 1e-4
        np.testing.assert_allclose(ld.tip_position, expected, atol=1e-5)  # the tip-load test's bar
        np.testing.assert_allclose(ld.q[1:3], psi[1:], atol=1e-5)  # tubes 2, 3 end at the same points
        np.testing.assert_allclose(ld.q[0], psi[0], atol=1e-5)  # tube 1 untwisted beyond the load
        checked += 1
        if checked == 3:
            break
    assert checked >= 2


def test_a_load_at_zero_from_the_tip_is_the_tip_load_and_moving_it_back_bends_less(table3):
    q = random_stable_poses(table3, 1, seed=4)[0]
    f = (0.0, -0.3, 0.0)
    tip = solve(table3, q, tip_force=f)
    zero = solve(table3, q, tip_force=f, load_from_tip=0.0)
    np.testing.assert_array_equal(zero.tip_position, tip.tip_position)
    np.testing.assert_array_equal(zero.q, tip.q)
    d = [np.linalg.norm(solve(table3, q, tip_force=f, load_from_tip=a * MM).deflection) for a in (0.0, 2.0, 4.0)]
    assert d[0] > d[1] > d[2] > 0  # a shorter lever arm


def test_a_small_load_back_from_the_tip_moves_the_tip_by_the_lever_arm_rule(table3):
    """At 0.1 mN the tip moves with tube 1's material frame at the load point: Δp_tip = Δp_f + (Δθ_f + Δψ_1 t_f) ×
    (p_tip − p_f), with (Δp_f, Δθ_f) = C' (f, 0) from the shortened robot's linearised tip compliance C'
    (docs/model.md §5.2; Δθ_f turns its Bishop frame) and Δψ_1 tube 1's twist against that frame under the load."""
    a = 4.0 * MM
    q = next(q for q in random_stable_poses(table3, 10, seed=8, s_min=1.0) if q[3] - q[4] > a + 1e-3)
    f = np.array([0.0, -1e-4, 0.0])
    ld = solve(table3, q, tip_force=f, load_from_tip=a)
    short_q = np.r_[q[:3], q[3] - a, q[4:]]
    short = solve(_shortened(table3, a), short_q)
    twist = short.compliance[:, :3] @ f  # (Δp, Δθ) of the load point, base frame
    d_psi1 = solve(_shortened(table3, a), short_q, tip_force=f).q[0] - q[0]
    lever = solve(table3, q).tip_position - short.tip_position
    predicted = twist[:3] + np.cross(twist[3:] + d_psi1 * short.tip_rotation[:, 2], lever)
    np.testing.assert_allclose(ld.deflection, predicted, rtol=0, atol=1e-3 * np.linalg.norm(predicted))  # 4e-5 seen


def test_a_load_point_off_the_robot_is_refused(table3):
    q = random_stable_poses(table3, 1, seed=4)[0]
    for a in (-1e-3, 1.0, float("nan"), True):
        with pytest.raises(ValueError, match="load_from_tip"):
            solve(table3, q, tip_force=(0.0, -0.1, 0.0), load_from_tip=a)
