"""Kinematics kernel against closed-form references (docs/model.md §7), finite differences and an independent
loaded-model implementation (tests/reference.py)."""

import math

import numpy as np
import pytest
from conftest import MM, full_overlap_pair, kink_free, random_stable_poses, tube, two_tube_c
from numba import njit
from reference import loaded_tip
from scipy.optimize import brentq

from ctr_core import TubeSet, presets, solve

FINE = dict(max_step=2.5e-4)  # RK4 step for comparisons at ~1e-7 relative
E, NU = 50e9, 0.33


def stab(tubes, q, **kw):
    return solve(tubes, q, jacobian=False, compliance=False, backbone=False, **kw)


def arc_tip(psi, kappa, arc, straight):
    """Tip of a straight part `straight` followed by a circular arc of length `arc`, bending towards −y at ψ=0."""
    a = kappa * arc
    return np.array(
        [
            math.sin(psi) * (1 - math.cos(a)) / kappa,
            -math.cos(psi) * (1 - math.cos(a)) / kappa,
            straight + math.sin(a) / kappa,
        ]
    )


# ---------------------------------------------------------------------------------------------------- TC1
def test_tc1_single_tube_is_a_circular_arc():
    t = TubeSet((tube("T1", length=150 * MM, straight_length=100 * MM, curvature=30.0),))
    psi = 0.7
    st = solve(t, [psi, 70 * MM], **FINE)  # β = −80 mm: 20 mm straight then a 50 mm arc exposed
    expected = arc_tip(psi, 30.0, 50 * MM, 20 * MM)
    np.testing.assert_allclose(expected / MM, [19.9549, -23.6913, 53.2498], atol=5e-5)
    np.testing.assert_allclose(st.tip_position, expected, rtol=0, atol=1e-10)
    assert st.stability == pytest.approx(1.0, abs=1e-12)
    assert st.base_angles[0] == pytest.approx(psi, abs=1e-12)
    np.testing.assert_allclose(st.jacobian[:3, 0], np.cross([0, 0, 1], expected), atol=1e-10)
    np.testing.assert_allclose(st.jacobian[:3, 1], [0, 0, 1], atol=1e-9)
    # β = −110 mm: the curvature onset is behind the plate, only 40 mm of arc is exposed
    st = solve(t, [psi, 40 * MM], **FINE)
    expected = arc_tip(psi, 30.0, 40 * MM, 0.0)
    np.testing.assert_allclose(expected / MM, [13.6927, -16.2565, 31.0680], atol=5e-5)
    np.testing.assert_allclose(st.tip_position, expected, atol=1e-10)
    tangent = [math.sin(psi) * math.sin(1.2), -math.cos(psi) * math.sin(1.2), math.cos(1.2)]
    np.testing.assert_allclose(st.jacobian[:3, 1], tangent, atol=1e-9)
    np.testing.assert_allclose(st.tip_rotation[:, 2], tangent, atol=1e-10)


# ---------------------------------------------------------------------------------------------------- TC2
def test_tc2_full_overlap_closed_form_stability():
    ts = full_overlap_pair(40 * MM)
    c = two_tube_c(*ts)
    # reference-formula check: the test's own closed form for c (equal tubes: c = (1 + ν) κ²), not project code
    assert c == pytest.approx((1 + NU) * 30.0**2, rel=1e-12)
    lam = math.sqrt(c) * 0.04
    assert lam == pytest.approx(1.3839075, abs=1e-7)
    q_pi = [0.0, math.pi, 0.0, 40 * MM]  # β = (0, 0): r_1 = 0 (ends together), r_2 = 40 mm
    q_0 = [0.0, 0.0, 0.0, 40 * MM]
    assert stab(ts, q_pi, **FINE).stability == pytest.approx(math.cos(lam), abs=1e-7)
    assert math.cos(lam) == pytest.approx(0.18580279, abs=1e-8)
    assert stab(ts, q_0, **FINE).stability == pytest.approx(math.cosh(lam), abs=1e-7)
    assert stab(ts, [0.0, math.pi / 2, 0.0, 40 * MM], **FINE).stability == pytest.approx(0.85738615, abs=1e-6)
    # shapes: aligned → a κ = 30 arc; anti-aligned → the stiffness-weighted curvature
    st = solve(ts, q_0, **FINE)
    np.testing.assert_allclose(st.tip_position, arc_tip(0.0, 30.0, 40 * MM, 0.0), atol=1e-10)
    k1, k2 = ts[0].bending_stiffness, ts[1].bending_stiffness
    u = 30.0 * (k1 - k2) / (k1 + k2)
    assert u == pytest.approx(-10.790563, abs=1e-6)
    st = solve(ts, q_pi, **FINE)
    np.testing.assert_allclose(st.tip_position, arc_tip(0.0, u, 40 * MM, 0.0), atol=1e-10)
    np.testing.assert_allclose(st.tip_position / MM, [0, 8.49926, 38.76953], atol=1e-5)
    # past the design limit the anti-aligned pose is unstable
    assert stab(full_overlap_pair(50 * MM), [0, math.pi, 0, 50 * MM], **FINE).stability == pytest.approx(
        -0.15841785, abs=1e-7
    )


# ---------------------------------------------------------------------------------------------------- TC3
def transmission_pair(coupled, l1=100 * MM, l2=70 * MM):
    """T1 and T2 curved over `coupled` [m] above the plate, straight transmissions l1, l2 behind it."""
    ts = TubeSet(
        (
            tube("T1", length=l1 + coupled, straight_length=l1, curvature=30.0),
            tube("T2", length=l2 + coupled, straight_length=l2, curvature=30.0),
        )
    )
    return ts, [0.0, math.pi, 0.0, coupled]


def transmission_closed_form(ts, coupled, l1, l2, aligned):
    t1, t2 = ts
    c = two_tube_c(t1, t2)
    lam = math.sqrt(c) * coupled
    k1t, k2t = t1.torsional_stiffness, t2.torsional_stiffness
    leff = (l1 * k2t + l2 * k1t) / (k1t + k2t)
    if aligned:
        return math.cosh(lam) + leff / coupled * lam * math.sinh(lam)
    return math.cos(lam) - leff / coupled * lam * math.sin(lam)


def test_tc3_transmission_closed_form_stability():
    ts, q = transmission_pair(30 * MM)
    t1, t2 = ts
    k1t, k2t = t1.torsional_stiffness, t2.torsional_stiffness
    # reference-formula check: the closed form's effective length, not project code
    assert (0.1 * k2t + 0.07 * k1t) / (k1t + k2t) == pytest.approx(90.39528 * MM, rel=1e-6)
    assert stab(ts, q, **FINE).stability == pytest.approx(-2.18585562, abs=1e-6)
    assert transmission_closed_form(ts, 0.03, 0.1, 0.07, False) == pytest.approx(-2.18585562, abs=1e-8)
    assert stab(ts, [0, 0, 0, 30 * MM], **FINE).stability == pytest.approx(5.44992037, abs=1e-6)
    ts8, q8 = transmission_pair(8 * MM)
    assert stab(ts8, q8, **FINE).stability == pytest.approx(0.10732474, abs=1e-7)
    assert stab(ts8, [0, 0, 0, 8 * MM], **FINE).stability == pytest.approx(1.91526909, abs=1e-7)
    # partial overlap on [10, 40] mm gives the same S (ℓ_i = 10 mm − β_i)
    part = TubeSet(
        (
            tube("T1", length=150 * MM, straight_length=100 * MM, curvature=30.0),
            tube("T2", length=100 * MM, straight_length=60 * MM, curvature=30.0),
        )
    )
    assert stab(part, [0, math.pi, 20 * MM, 40 * MM], **FINE).stability == pytest.approx(-2.18585562, abs=1e-6)


def test_two_tube_design_test_without_transmission():
    """S(θ = π) changes sign within 0.5 % of L_crit = π / (2 √c)."""
    c = two_tube_c(*full_overlap_pair(40 * MM))
    l_crit = math.pi / (2 * math.sqrt(c))
    assert l_crit == pytest.approx(45.4018 * MM, rel=1e-5)
    s_of_l = lambda L: stab(full_overlap_pair(L), [0, math.pi, 0, L]).stability  # default step
    assert s_of_l(0.9 * l_crit) > 0 > s_of_l(1.1 * l_crit)
    found = brentq(s_of_l, 0.9 * l_crit, 1.1 * l_crit, xtol=1e-9)
    assert abs(found - l_crit) / l_crit < 0.005
    assert abs(found - l_crit) / l_crit < 1e-4  # in fact much closer


def test_two_tube_design_test_with_transmission():
    """With transmissions the critical coupled length solves √c ℓ_eff tan(√c L) = 1."""
    ts, _ = transmission_pair(8 * MM)
    t1, t2 = ts
    c = two_tube_c(t1, t2)
    k1t, k2t = t1.torsional_stiffness, t2.torsional_stiffness
    leff = (0.1 * k2t + 0.07 * k1t) / (k1t + k2t)
    l_c = math.atan(1 / (math.sqrt(c) * leff)) / math.sqrt(c)
    assert l_c == pytest.approx(8.944930 * MM, rel=1e-6)

    def s_of_l(L):
        ts, q = transmission_pair(L)
        return stab(ts, q).stability

    assert s_of_l(0.9 * l_c) > 0 > s_of_l(1.1 * l_c)
    found = brentq(s_of_l, 0.9 * l_c, 1.1 * l_c, xtol=1e-10)
    assert abs(found - l_c) / l_c < 0.005
    assert abs(found - l_c) / l_c < 1e-4


# ---------------------------------------------------------------------------------------------------- TC4
def test_tc4_straight_cantilever_compliance():
    t = TubeSet((tube("T1", length=150 * MM, straight_length=150 * MM, curvature=0.0),))
    st = solve(t, [0.3, 50 * MM], **FINE)  # β = −100 mm, ℓ = 50 mm exposed
    EI, GJ = t[0].bending_stiffness, t[0].torsional_stiffness
    ell = 0.05
    np.testing.assert_allclose(st.compliance_force, np.diag([ell**3 / (3 * EI)] * 2 + [0.0]), atol=1e-10)
    assert ell**3 / (3 * EI) == pytest.approx(0.03657946, rel=1e-6)
    # in the tip frame (= base frame here, since the tube is straight and ψ only spins it about z)
    Cm = st.compliance_material
    assert Cm[0, 4] == pytest.approx(ell**2 / (2 * EI), rel=1e-9)
    assert Cm[1, 3] == pytest.approx(-(ell**2) / (2 * EI), rel=1e-9)
    assert Cm[3, 3] == pytest.approx(ell / EI, rel=1e-9) and Cm[4, 4] == pytest.approx(ell / EI, rel=1e-9)
    assert ell / EI == pytest.approx(43.895352, rel=1e-7)
    assert st.compliance[5, 5] == pytest.approx(0.0, abs=1e-12)  # Bishop frame does not twist
    assert Cm[5, 5] == pytest.approx((ell + 0.1) / GJ, rel=1e-9)  # tube 1 twists over its whole length
    assert (ell + 0.1) / GJ == pytest.approx(175.14245, rel=1e-7)
    assert st.sigma_c == pytest.approx(ell**3 / (3 * EI), rel=1e-9)


# ---------------------------------------------------------------------------------------------------- TC5
def test_tc5_curved_cantilever_with_transmission_twist():
    t = TubeSet((tube("T1", length=150 * MM, straight_length=100 * MM, curvature=20.0),))
    st = solve(t, [0.0, 50 * MM], **FINE)  # β = −100 mm, a 50 mm arc, φ = 1 rad
    EI, GJ = t[0].bending_stiffness, t[0].torsional_stiffness
    k, phi, b = 20.0, 1.0, 0.1
    s, c = math.sin(phi), math.cos(phi)
    den = EI * k**3
    Cyy = (phi * s**2 - 2 * s * (1 - c) + phi / 2 - math.sin(2 * phi) / 4) / den
    Czz = (phi * c**2 + phi / 2 - 0.75 * math.sin(2 * phi)) / den
    Cyz = -(phi * s * c - c + c**2 - s**2 / 2) / den
    Cxx = (
        (phi / 2 - math.sin(2 * phi) / 4) / den
        + (1.5 * phi - 2 * s + math.sin(2 * phi) / 4) / (GJ * k**3)
        + b * (1 - c) ** 2 / (GJ * k**2)
    )
    np.testing.assert_allclose([Cyy, Czz, Cyz, Cxx], [0.02272731, 0.01206612, 0.01621535, 0.09808643], atol=5e-9)
    np.testing.assert_allclose(st.tip_position / MM, [0, -22.9849, 42.0735], atol=5e-5)
    expected = np.array([[Cxx, 0, 0], [0, Cyy, Cyz], [0, Cyz, Czz]])
    np.testing.assert_allclose(st.compliance_force, expected, rtol=1e-7, atol=1e-11)
    assert st.sigma_c == pytest.approx(Cxx, rel=1e-7)


# ---------------------------------------------------------------------------------------------------- TC6
HOME = np.array([0, 0, 0, 20 * MM, 20 * MM, 20 * MM])


def test_tc6_table3_home(table3):
    st = solve(table3, HOME, **FINE)
    np.testing.assert_allclose(st.beta / MM, [-90, -60, -30], atol=1e-12)
    np.testing.assert_allclose(st.tip_position / MM, [0, -39.6914, 34.1694], atol=1e-4)
    np.testing.assert_allclose(st.base_angles, 0, atol=1e-14)
    assert st.stability == pytest.approx(13.091007, abs=2e-6)
    np.testing.assert_allclose(
        st.dalpha_dpsi,
        [[4.531327, -2.821765, -0.709562], [-1.078275, 3.075257, -0.996982], [-0.050619, -0.338732, 1.389351]],
        atol=2e-6,
    )
    np.testing.assert_allclose(
        st.compliance_force, [[0.0315951, 0, 0], [0, 0.0020150, 0.0037569], [0, 0.0037569, 0.0103200]], atol=1e-7
    )
    assert st.sigma_c == pytest.approx(0.0315951, abs=1e-7)


def test_tc6_smoothed_lab_build(table3):
    """With the lab library's 1 mm curvature smoothing the home pose moves as docs/model.md §7 reports."""
    st = solve(table3, HOME, smoothing=1e-3, **FINE)
    np.testing.assert_allclose(st.tip_position / MM, [0, -39.3267, 34.9241], atol=2e-4)
    assert st.stability == pytest.approx(12.061668, abs=2e-5)
    assert st.sigma_c / MM == pytest.approx(31.626, abs=2e-3)


def test_tc8vi_stiffness_tuning_set_at_home():
    st = solve(presets.get("table3-stiffness"), HOME, **FINE)
    np.testing.assert_allclose(st.tip_position / MM, [0, -23.9949, 53.4669], atol=1e-4)
    assert st.stability == pytest.approx(2.2160536, abs=1e-6)
    assert st.sigma_c / MM == pytest.approx(19.2706, abs=1e-4)


def test_default_step_accuracy(table3):
    """The default 2 mm step stays within 1e-8 m (tip) and 1e-6 relative (S, σ_C) of a 0.1 mm solve."""
    for q in random_stable_poses(table3, 4, seed=7, s_min=0.2):
        a, b = solve(table3, q), solve(table3, q, max_step=1e-4)
        assert np.abs(a.tip_position - b.tip_position).max() < 1e-8
        assert abs(a.stability - b.stability) < 1e-6 * max(1.0, abs(b.stability))
        assert abs(a.sigma_c - b.sigma_c) < 1e-6 * b.sigma_c


def test_smoothed_model_accurate_at_default_step(table3):
    """With 1 mm smoothing the default step stays within 1e-5 mm of a 0.02 mm-step solve (issue 11's bound): the
    ramps get steps of at most w/4 (docs/model.md §2.6).  One step per ramp, as before, was 1e-3 mm off."""
    rng = np.random.default_rng(11)
    checked = 0
    while checked < 8:
        q = np.r_[rng.uniform(-np.pi, np.pi, 3), rng.uniform(2e-3, 38e-3, 3)]
        try:
            a = stab(table3, q, smoothing=1e-3)
        except ValueError:
            continue
        b = stab(table3, q, smoothing=1e-3, max_step=2e-5)
        assert np.linalg.norm(a.tip_position - b.tip_position) < 1e-8, q
        checked += 1


@pytest.mark.slow
def test_lanes_do_not_change_the_numbers(table3):
    """A robot's S and tip are the same bits whether it is solved alone (its columns spread over the lanes) or as
    one of four robots side by side (kinematics.batch_solve), and whatever its neighbours are."""
    from ctr_core.kinematics import WANT_STABILITY, kernel
    from ctr_core.kinematics.kernel import batch_solve

    qs = np.array(random_stable_poses(table3, 5, seed=5, s_min=0.2))
    empty = np.empty(0, np.int64)

    @njit
    def batch(P, Q):
        return batch_solve(P, Q, 2e-3, 0.0, np.empty(0, np.int64), True, True, False, True)

    for Q in (qs, qs[::-1].copy(), qs[:1].copy()):
        ok, tips, S, _ = batch(table3.params, Q)
        assert ok.all()
        for k, q in enumerate(Q):
            sol = kernel(table3.params, q, 2e-3, 0.0, WANT_STABILITY, empty, 1e-6)
            assert S[k] == sol.S and np.array_equal(tips[k], sol.tip_position)


def test_skip_tip_changes_no_stability_number(table3):
    """The stability guard's solve (SKIP_TIP: R and p not integrated) gives the same bits of S, det Ψ's minimum, α
    and A as the solve with the tip, stable or not, sharp or smoothed; its tip pose is NaN, and the bit is ignored
    when the Jacobian, the compliance or the backbone needs the frame."""
    from ctr_core.kinematics import SKIP_TIP, WANT_BACKBONE, WANT_JACOBIAN, WANT_STABILITY, kernel

    empty = np.empty(0, np.int64)
    rng = np.random.default_rng(11)
    qs = [np.concatenate([rng.uniform(-np.pi, np.pi, 3), rng.uniform(1e-3, 40e-3, 3)]) for _ in range(20)]
    signs = set()
    for q in qs:
        for smooth in (0.0, 1e-3):
            a = kernel(table3.params, q, 2e-3, smooth, WANT_STABILITY, empty, 1e-6)
            b = kernel(table3.params, q, 2e-3, smooth, WANT_STABILITY | SKIP_TIP, empty, 1e-6)
            assert a.code == b.code
            if a.code != 0:
                continue
            signs.add(a.S > 0 and a.min_det > 0)
            assert a.S == b.S and a.min_det == b.min_det
            assert np.array_equal(a.alpha, b.alpha) and np.array_equal(a.A, b.A)
            assert np.all(np.isfinite(a.tip_position)) and np.all(np.isnan(b.tip_position))
        for what in (WANT_JACOBIAN, WANT_BACKBONE):
            c = kernel(table3.params, q, 2e-3, 0.0, what, empty, 1e-6)
            d = kernel(table3.params, q, 2e-3, 0.0, what | SKIP_TIP, empty, 1e-6)
            assert np.array_equal(c.tip_position, d.tip_position) and np.array_equal(c.J, d.J)
    assert signs == {True, False}  # both stable and unstable poses were compared


# ---------------------------------------------------------------------------------------------------- TC8
def test_tc8i_global_rotation_invariance(table3):
    q = np.array([0.3, -1.1, 2.0, 12 * MM, 17 * MM, 23 * MM])
    a = solve(table3, q)
    q2 = q.copy()
    q2[:3] += 0.9
    b = solve(table3, q2)
    Rz = np.array([[math.cos(0.9), -math.sin(0.9), 0], [math.sin(0.9), math.cos(0.9), 0], [0, 0, 1]])
    np.testing.assert_allclose(b.base_angles, a.base_angles + 0.9, atol=1e-13)
    np.testing.assert_allclose(b.tip_position, Rz @ a.tip_position, atol=1e-13)
    assert b.stability == pytest.approx(a.stability, abs=1e-12)
    assert b.sigma_c == pytest.approx(a.sigma_c, rel=1e-12)
    np.testing.assert_allclose(b.backbone, a.backbone @ Rz.T, atol=1e-13)


@pytest.mark.parametrize("psi", [(0, math.pi, 0), (0, 0, math.pi), (0, math.pi, math.pi)])
def test_tc8ii_anti_aligned_poses_are_unstable(table3, psi):
    st = stab(table3, np.r_[psi, 20 * MM, 20 * MM, 21 * MM])
    assert st.stability < 0 and not st.stable


def test_tc8iii_material_frame_compliance_is_spd(table3):
    """Maxwell–Betti: symmetric positive definite.  RK4 breaks the symmetry only at O(h⁴)."""
    asym = lambda C: np.abs(C - C.T).max() / np.abs(C).max()
    for q in random_stable_poses(table3, 3, seed=3):
        C = solve(table3, q, **FINE).compliance_material
        assert asym(C) < 1e-10
        assert np.linalg.eigvalsh(0.5 * (C + C.T)).min() > 0
        a1 = asym(solve(table3, q, max_step=1e-3).compliance_material)
        a2 = asym(solve(table3, q, max_step=5e-4).compliance_material)
        assert a1 > 8 * a2  # fourth-order convergence towards exact symmetry


def test_conjugate_point_check_catches_even_crossings():
    """Two fully overlapping tubes with λ ∈ (3π/2, 5π/2): S = cos λ > 0 yet the pose is unstable."""
    c = two_tube_c(*full_overlap_pair(40 * MM))
    L = 2.0 * math.pi / math.sqrt(c)  # λ = 2π
    st = stab(full_overlap_pair(L), [0, math.pi, 0, L], **FINE)
    assert st.stability == pytest.approx(1.0, abs=1e-5)
    assert st.min_det < 0 and not st.stable


# ---------------------------------------------------------------------------------------------------- TC7
def fd_jacobian(tubes, q, h_ang=1e-6, h_lin=1e-7, **kw):
    """Central differences of the tip pose: rows [p; rotation vector], base frame."""
    J = np.zeros((6, len(q)))
    R = solve(tubes, q, jacobian=False, compliance=False, **kw).tip_rotation
    n = len(tubes)
    for k in range(len(q)):
        h = h_ang if k < n else h_lin
        qp, qm = np.array(q, float), np.array(q, float)
        qp[k] += h
        qm[k] -= h
        a = solve(tubes, qp, jacobian=False, compliance=False, **kw)
        b = solve(tubes, qm, jacobian=False, compliance=False, **kw)
        J[:3, k] = (a.tip_position - b.tip_position) / (2 * h)
        W = (a.tip_rotation - b.tip_rotation) / (2 * h) @ R.T
        J[3:, k] = [W[2, 1], W[0, 2], W[1, 0]]
    return J


def test_tc7_jacobian_against_central_differences(table3):
    """At the default step the ψ_L columns are the exact derivative of the discrete map; the r columns are the
    derivative of the continuous model (moving a breakpoint rescales RK4 steps), so they differ by O(h⁴)."""
    for q in random_stable_poses(table3, 4, seed=11):
        st = solve(table3, q)
        Jfd = fd_jacobian(table3, q, steps=st.steps)  # same RK4 grid: FD of one smooth map
        scale = np.abs(st.jacobian).max()
        np.testing.assert_allclose(st.jacobian[:, :3], Jfd[:, :3], atol=2e-8 * scale)
        np.testing.assert_allclose(st.jacobian[:, 3:], Jfd[:, 3:], atol=2e-6 * scale)
        fine = solve(table3, q, **FINE).jacobian
        np.testing.assert_allclose(st.jacobian, fine, atol=2e-6 * scale)


def test_tc7_jacobian_with_smoothing(table3):
    """With curvature smoothing the r columns come from central differences; ψ columns stay analytic."""
    for q in random_stable_poses(table3, 2, seed=5):
        st = solve(table3, q, smoothing=1e-3)
        Jfd = fd_jacobian(table3, q, smoothing=1e-3, steps=st.steps)
        np.testing.assert_allclose(st.jacobian[:3], Jfd[:3], atol=1e-6 * np.abs(Jfd).max())
        np.testing.assert_allclose(st.jacobian[3:, :3], Jfd[3:, :3], atol=1e-6 * np.abs(Jfd).max())


def test_tc7_r_jacobian_and_dalpha_dbeta_to_seven_digits(table3):
    for q in random_stable_poses(table3, 3, seed=21):
        st = solve(table3, q, **FINE)
        Jfd = fd_jacobian(table3, q, h_lin=2e-6, steps=st.steps, **FINE)
        rel = np.abs(st.jacobian[:3, 3:] - Jfd[:3, 3:]).max() / np.abs(Jfd[:3, 3:]).max()
        assert rel < 1e-7
        # ∂α/∂β at fixed ψ_L, by differences of β (moving one actuator)
        n = 3
        for j in range(n):
            h = 1e-6
            dr = np.zeros(n)
            dr[j] = h  # β_j += h: r_j += h, r_{j-1} -= h
            if j > 0:
                dr[j - 1] = -h
            a = stab(table3, np.r_[q[:n], q[n:] + dr], steps=st.steps, **FINE)
            b = stab(table3, np.r_[q[:n], q[n:] - dr], steps=st.steps, **FINE)
            np.testing.assert_allclose(st.dalpha_dbeta[:, j], (a.base_angles - b.base_angles) / (2 * h), atol=1e-6)


def test_tc7_stability_is_det_of_fd_actuator_jacobian(table3):
    for q in random_stable_poses(table3, 3, seed=2):
        st = stab(table3, q, **FINE)
        A = np.zeros((3, 3))
        for k in range(3):
            qp, qm = q.copy(), q.copy()
            qp[k] += 1e-6
            qm[k] -= 1e-6
            A[:, k] = (stab(table3, qp, **FINE).base_angles - stab(table3, qm, **FINE).base_angles) / 2e-6
        np.testing.assert_allclose(st.dalpha_dpsi, A, atol=1e-7)
        assert st.stability == pytest.approx(np.linalg.det(A), rel=1e-7)


# ------------------------------------------------------------------------ compliance vs the loaded model (§5.3)
def loaded_compliance_fd(tubes, q, eps=1e-3):
    """§5.3(a): C_f[:,k] = Δp/ε − ∂p/∂ψ_L A⁻¹ Δα/ε, all from the independent loaded reference model."""
    n = len(tubes)
    dp, da = np.zeros((3, 3)), np.zeros((n, 3))
    for k in range(3):
        f = np.zeros(3)
        f[k] = eps
        pp, _, ap = loaded_tip(tubes, q, force_base=f)
        pm, _, am = loaded_tip(tubes, q, force_base=-f)
        dp[:, k] = (pp - pm) / (2 * eps)
        da[:, k] = (ap - am) / (2 * eps)
    Jpsi, A = np.zeros((3, n)), np.zeros((n, n))
    for k in range(n):
        qp, qm = np.array(q, float), np.array(q, float)
        qp[k] += 1e-6
        qm[k] -= 1e-6
        pp, _, ap = loaded_tip(tubes, qp)
        pm, _, am = loaded_tip(tubes, qm)
        Jpsi[:, k] = (pp - pm) / 2e-6
        A[:, k] = (ap - am) / 2e-6
    return dp - Jpsi @ np.linalg.solve(A, da)


def test_variational_compliance_matches_loaded_model(table3):
    for q in random_stable_poses(table3, 2, seed=8):
        st = solve(table3, q, **FINE)
        ref = loaded_compliance_fd(table3, q)
        np.testing.assert_allclose(st.compliance_force, ref, atol=1e-7 * np.abs(ref).max())


def test_shooting_compliance_matches_variational(table3):
    """§5.3(b): Newton on ψ_L until the loaded robot's actuator angles equal the unloaded ones, then Δp/ε."""
    q = random_stable_poses(table3, 1, seed=4)[0]
    st = solve(table3, q, **FINE)
    p0, _, alpha0 = loaded_tip(table3, q)
    eps = 2e-4
    Cs = np.zeros((3, 3))
    for k in range(3):
        cols = []
        for sign in (1, -1):
            f = np.zeros(3)
            f[k] = sign * eps
            psi = np.array(q[:3], float)
            for _ in range(4):
                _, _, a = loaded_tip(table3, np.r_[psi, q[3:]], force_base=f)
                psi -= np.linalg.solve(st.dalpha_dpsi, a - alpha0)
            p, _, a = loaded_tip(table3, np.r_[psi, q[3:]], force_base=f)
            assert np.abs(a - alpha0).max() < 1e-9
            cols.append(p)
        Cs[:, k] = (cols[0] - cols[1]) / (2 * eps)
    # the loaded equilibrium is nonlinear in the load: the central difference is off by O(ε²) (≈ 1e-6 here)
    np.testing.assert_allclose(st.compliance_force, Cs, atol=5e-6 * np.abs(Cs).max())


def test_reference_model_agrees_on_shape_and_actuators(table3):
    for q in random_stable_poses(table3, 2, seed=9):
        st = solve(table3, q, **FINE)
        p, R, a = loaded_tip(table3, q)
        np.testing.assert_allclose(st.tip_position, p, atol=1e-9)
        np.testing.assert_allclose(st.tip_rotation, R, atol=1e-8)
        np.testing.assert_allclose(st.base_angles, a, atol=1e-8)


# ---------------------------------------------------------------------------------------------- other outputs
def test_backbone_runs_from_plate_to_tip(table3):
    st = solve(table3, HOME)
    assert st.backbone_s[0] == 0.0 and st.backbone_s[-1] == pytest.approx(0.06)
    np.testing.assert_allclose(st.backbone[0], 0, atol=1e-15)
    np.testing.assert_allclose(st.backbone[-1], st.tip_position, atol=1e-15)
    np.testing.assert_allclose(st.backbone_rotations[0], np.eye(3), atol=1e-13)
    seg = np.linalg.norm(np.diff(st.backbone, axis=0), axis=1)
    assert np.all(seg <= np.diff(st.backbone_s) + 1e-12)  # chords never exceed arcs


def test_asking_for_less_gives_the_same_numbers(table3):
    q = np.array([0.2, 1.0, -0.4, 10 * MM, 15 * MM, 25 * MM])
    full = solve(table3, q)
    small = stab(table3, q)
    assert small.stability == full.stability
    np.testing.assert_array_equal(small.tip_position, full.tip_position)
    with pytest.raises(AttributeError):
        small.jacobian
    with pytest.raises(AttributeError):
        small.compliance


def test_kink_detection_helper_sees_the_home_kink(table3):
    assert not kink_free(table3, HOME)  # tube 2's curvature starts exactly at the plate (docs/model.md §4.3)


# ---------------------------------------------------------------------------------------------- linear algebra
def test_small_linear_algebra_against_numpy():
    """linalg's solve and σ_max against numpy on random matrices; a singular A solves to NaN (Newton stops, a
    compliance at a fold is NaN) instead of raising, and σ_max of a non-finite matrix is NaN."""
    from ctr_core.kinematics.linalg import largest_singular_value_3x3, solve_linear

    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 6):
        for _ in range(20):
            A = rng.normal(size=(n, n)) + 3 * np.eye(n)
            B = rng.normal(size=(n, 2))
            np.testing.assert_allclose(solve_linear(A, B), np.linalg.solve(A, B), rtol=1e-10, atol=1e-12)
    for _ in range(50):
        C = rng.normal(size=(3, 3)) * 10.0 ** rng.uniform(-4, 2)
        assert largest_singular_value_3x3(C) == pytest.approx(np.linalg.svd(C, compute_uv=False)[0], rel=1e-10)
    singular = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]])  # an exactly zero pivot
    assert np.all(np.isnan(solve_linear(singular, np.ones((3, 1)))))
    assert np.all(np.isnan(solve_linear(np.array([[0.0, 1.0], [0.0, 1.0]]), np.ones((2, 1)))))
    assert math.isnan(largest_singular_value_3x3(np.full((3, 3), np.nan)))
