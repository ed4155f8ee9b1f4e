"""The shape of the house: the gain table drives every gain list; eq 6 of the compiled step equals a plain numpy
reference; every objective is a well-formed Objective(H, c); the FD gradients are those of the model."""

import math
from dataclasses import fields

import numpy as np
import pytest
from conftest import random_stable_poses

from app.live.api.models import GainsIn
from app.live.control.session import GAIN_NAMES
from app.studies.sweep import GAINS as SWEEP_GAINS
from ctr_core import presets, solve
from ctr_core.controller import GAIN_LABELS, GAIN_RANGES, OPERATOR_GAINS, Gains, evaluate_model, wdls_step
from ctr_core.controller import gains as gains_module
from ctr_core.controller import objectives as obj
from ctr_core.controller.wdls import MODE_COMPLIANCE, MODE_PAPER_LIMITS, MODE_STABILITY


def test_gain_indices_follow_the_gain_table():
    names = [f.name for f in fields(Gains)]
    # distinct values, so a wrong index reads a wrong number
    g = Gains(a0=1.5e8, aD=0.2, bT=6e8, bR=900.0, aJ=21.0, aS=11.0, threshold=0.3, aC=-301.0, kC=1001.0)
    arr = g.to_array()
    consts = {k: v for k, v in vars(gains_module).items() if k.startswith("G_")}
    assert len(consts) == len(names) == arr.shape[0]
    by_index = {v: k for k, v in consts.items()}
    assert sorted(by_index) == list(range(len(names)))  # each field exactly one constant
    for name in names:
        i = names.index(name)
        assert arr[i] == getattr(g, name)
    assert consts["G_A0"] == names.index("a0") and consts["G_THR"] == names.index("threshold")
    assert consts["G_PSIDOT"] == names.index("psidot_max") and consts["G_RDOT"] == names.index("rdot_max")


def test_every_gain_list_is_derived_from_the_table():
    assert GAIN_NAMES == OPERATOR_GAINS == ("a0", "aD", "bT", "bR", "aJ", "aS", "aC", "kC")
    assert tuple(GainsIn.model_fields) == (*OPERATOR_GAINS, "dt")  # and the control period (the live loop's)
    assert SWEEP_GAINS == ("threshold", *OPERATOR_GAINS)
    assert set(GAIN_RANGES) == {*OPERATOR_GAINS, "threshold"}
    assert set(GAIN_LABELS) == {f.name for f in fields(Gains)}
    for name, (lo, hi) in GAIN_RANGES.items():  # the API schema carries the table's range
        if name in GainsIn.model_fields:
            schema = GainsIn.model_json_schema()["properties"][name]["anyOf"][0]
            assert schema["minimum"] == lo and schema["maximum"] == hi
    with pytest.raises(ValueError, match="aS"):
        Gains(aS=2e6)
    with pytest.raises(ValueError):
        Gains(a0=True)


def _eq6_numpy(ev, q, target, g: Gains, limits, mode):
    """Eq 6 written plainly (numpy), with eq 13's weight taken literally: the reference for the compiled law."""
    n = q.shape[0] // 2
    Jp = ev.J[:3]
    e = target - ev.tip
    ne = np.linalg.norm(e)
    v = np.interp(ne, [g.e_min, g.e_max], [g.v_min, g.v_max])  # eqs 7–9 (Table 2 profile)
    v = min(v, ne / g.dt)
    xd = v * e / ne
    W_D = np.diag([g.aD * g.bR] * n + [g.aD * g.bT] * n)  # eq 11
    lo, hi = np.asarray(limits.r_min), np.asarray(limits.r_max)
    r = q[n:]
    dJ = 0.25 * (hi - lo) ** 2 * ((r - lo) - (hi - r)) / ((hi - r) ** 2 * (r - lo) ** 2)  # ∂/∂r of eq 12
    W_J = np.diag([g.aJ] * n + list(g.aJ * (1 + np.abs(dJ))))  # eq 13
    M = g.a0 * Jp.T @ Jp + W_D + W_J
    b = g.a0 * Jp.T @ xd
    if mode & MODE_STABILITY:
        ws = math.expm1(1.0 / (ev.S - g.threshold))  # eq 15 (S well above S* here)
        M += ws * np.eye(2 * n)
        b += ws * g.aS * ev.grad_S  # eq 16
    if mode & MODE_COMPLIANCE:
        M += g.kC * np.eye(2 * n)  # eq 19
        b += g.kC * g.aC * ev.grad_sigma_c  # eq 20
    return np.linalg.solve(M, b)


@pytest.mark.parametrize("mode", [0, MODE_STABILITY, MODE_STABILITY | MODE_COMPLIANCE, MODE_COMPLIANCE])
def test_compiled_eq6_equals_a_numpy_reference(table3, mode):
    limits = presets.limits("table3")
    g = Gains()
    e = np.empty(0, np.int64)
    for q in random_stable_poses(table3, 3, seed=21, s_min=1.0):
        st = solve(table3, q, jacobian=False, compliance=False, backbone=False)
        target = st.tip_position + np.array([2e-3, -1e-3, 1.5e-3])
        m = mode | MODE_PAPER_LIMITS
        ev = evaluate_model(table3.params, q, g.to_array(), m, 2e-3, e)
        code, qdot, info, _ = wdls_step(table3.params, q, target, g.to_array(), limits.to_array(), m, 2e-3, e)
        assert code == 0 and info.limits_locked == 0
        ref = _eq6_numpy(ev, q, target, g, limits, mode)
        np.testing.assert_allclose(qdot, ref, rtol=1e-8, atol=1e-12 * np.abs(ref).max())
        assert info.norm_qdot_r > 0 and (info.norm_qdot_s > 0) == bool(mode & MODE_STABILITY)


def test_every_objective_is_a_well_formed_objective(table3):
    """mink-style generic check: each objective's H (2N, 2N) is symmetric positive semidefinite, c is (2N,), and
    q̇ = H⁻¹c of the objective alone moves its own measure the right way."""
    g = Gains().to_array()
    n = 3
    q = random_stable_poses(table3, 1, seed=5, s_min=1.0)[0]
    ev = evaluate_model(table3.params, q, g, MODE_STABILITY | MODE_COMPLIANCE, 2e-3, np.empty(0, np.int64))
    xd, _ = obj.tracking_velocity(ev.tip, ev.tip + np.array([1e-3, 0, 0]), g)
    ws, _ = obj.stability_weight(ev.S, g)
    objectives = {
        "tracking": obj.tracking(ev.J, xd, g),
        "damping": obj.damping(n, g),
        "stability": obj.stability(ws, ev.grad_S, g),
        "compliance": obj.compliance(ev.grad_sigma_c, g),
    }
    for name, o in objectives.items():
        assert o.H.shape == (2 * n, 2 * n) and o.c.shape == (2 * n,), name
        np.testing.assert_allclose(o.H, o.H.T, err_msg=name)
        assert np.linalg.eigvalsh(o.H).min() >= -1e-9 * np.abs(o.H).max(), name
    # with damping (H of tracking alone is rank 3), each objective's own step improves its own measure
    W = objectives["damping"].H
    step = lambda o: np.linalg.solve(o.H + W, o.c)
    assert np.dot(ev.J[:3] @ step(objectives["tracking"]), xd) > 0  # the tip moves toward the target
    assert np.dot(ev.grad_S, step(objectives["stability"])) > 0  # S rises
    assert np.dot(ev.grad_sigma_c, step(objectives["compliance"])) > 0  # σ_C rises (α_C > 0)


def test_fd_gradients_are_the_models(table3):
    """∇S and ∇σ_C of evaluate_model against central differences of solve() with a smaller step."""
    g = Gains().to_array()
    for q in random_stable_poses(table3, 2, seed=8, s_min=1.0):
        ev = evaluate_model(table3.params, q, g, MODE_STABILITY | MODE_COMPLIANCE, 2e-3, np.empty(0, np.int64))
        base = solve(table3, q, jacobian=False, backbone=False)
        for k in range(6):
            h = 1e-4 if k < 3 else 2e-6
            qp, qm = q.copy(), q.copy()
            qp[k] += h
            qm[k] -= h
            sp = solve(table3, qp, jacobian=False, backbone=False, steps=base.steps)
            sm = solve(table3, qm, jacobian=False, backbone=False, steps=base.steps)
            gS = (sp.stability - sm.stability) / (2 * h)
            gC = (sp.sigma_c - sm.sigma_c) / (2 * h)
            assert ev.grad_S[k] == pytest.approx(gS, rel=2e-3, abs=1e-6 * np.abs(ev.grad_S).max())
            assert ev.grad_sigma_c[k] == pytest.approx(gC, rel=2e-3, abs=1e-6 * np.abs(ev.grad_sigma_c).max())
