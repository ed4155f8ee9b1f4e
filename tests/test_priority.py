"""Tracking first (ctr_core/controller/priority.py): σ_C is tuned in the tracking null space, so a reachable
target stays held while the compliance modes work, S stays above S* and the bounds are named."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_stable_poses

from ctr_core.controller import MODE_COMPLIANCE, MODE_STABILITY, Gains, evaluate_model
from ctr_core.controller.objectives import joint_limit_gradient
from ctr_core.controller.priority import (
    HOLD_LIMIT,
    HOLD_NONE,
    HOLD_OPTIMUM,
    HOLD_STABILITY,
    null_space_compliance,
)
from ctr_core.joints import JointLimits
from ctr_core.simulate import simulate
from ctr_core.trajectories import Regulation

E = np.empty(0, np.int64)
TUNE_AFTER_S = 5.0  # reach the target with compliance off, then tune (as an operator does)


def _rate(table3, q, a_c, threshold=0.0, limits=None):
    g = Gains(aC=a_c, threshold=threshold).to_array()
    lim = (limits or JointLimits.uniform(3, 1e-3, 40e-3)).to_array()
    ev = evaluate_model(table3.params, q, g, MODE_STABILITY | MODE_COMPLIANCE, 2e-3, E)
    dJ = joint_limit_gradient(q, lim)
    qc, hold = null_space_compliance(
        ev.J, ev.grad_sigma_c, ev.sigma_c, ev.grad_S, ev.S, 0.0, q, lim, dJ, np.zeros(6), g, True
    )  # fmt: skip
    return ev, qc, hold


@pytest.mark.parametrize("a_c", [300.0, -300.0])
def test_the_tuning_rate_leaves_the_tip_still_and_moves_sigma_c_the_asked_way(table3, a_c):
    for q in random_stable_poses(table3, 4, seed=31, s_min=1.0):
        ev, qc, hold = _rate(table3, q, a_c)
        assert np.linalg.norm(qc) > 0 and hold == HOLD_NONE
        tip_rate = ev.J[:3] @ qc
        assert np.linalg.norm(tip_rate) < 1e-9 * np.linalg.norm(ev.J[:3], 2) * np.linalg.norm(qc) + 1e-12
        assert np.sign(ev.grad_sigma_c @ qc) == np.sign(a_c)


def test_a_joint_at_its_limit_is_not_pushed_past_it_and_a_locked_robot_is_held_by_the_limit(table3):
    q = random_stable_poses(table3, 1, seed=32, s_min=1.0)[0]
    ev, qc, _ = _rate(table3, q, 300.0)
    i = int(np.argmax(np.abs(qc[3:])))  # the exposed length the tuning moves most
    r = q[3 + i]
    lim = JointLimits.uniform(3, 1e-3, 40e-3)
    tight = JointLimits(
        tuple(r if k == i and qc[3 + i] < 0 else lim.r_min[k] for k in range(3)),
        tuple(r if k == i and qc[3 + i] > 0 else lim.r_max[k] for k in range(3)),
    )
    _ev, qc2, hold = _rate(table3, q, 300.0, limits=tight)
    assert qc2[3 + i] == 0.0
    assert np.linalg.norm(ev.J[:3] @ qc2) < 1e-9 * np.linalg.norm(qc2) + 1e-12
    r = q[3:]  # every length at the limit its tuning rate pushes it to: only the rotations remain free
    every = JointLimits(tuple(np.where(qc[3:] < 0, r, r - 1e-3)), tuple(np.where(qc[3:] > 0, r, r + 1e-3)))
    _ev, qc3, hold3 = _rate(table3, q, 300.0, limits=every)
    lo, hi = np.array(every.r_min), np.array(every.r_max)
    assert not np.any(((r <= lo) & (qc3[3:] < 0)) | ((r >= hi) & (qc3[3:] > 0)))  # none pushed past a limit
    assert hold3 in (HOLD_NONE, HOLD_LIMIT, HOLD_OPTIMUM)


def test_near_the_threshold_tuning_may_not_spend_the_stability_margin(table3):
    """With S* just below S, a tuning rate that lowers S is scaled so that one period uses at most GAMMA of the
    margin, and it is named as held by S* once σ_C then changes by under 0.1 % a second."""
    for q in random_stable_poses(table3, 6, seed=33, s_min=0.5):
        ev, qc, _ = _rate(table3, q, 300.0)
        if ev.grad_S @ qc >= 0:
            continue  # this pose's tuning raises S: nothing to bound
        ev2, qc2, hold = _rate(table3, q, 300.0, threshold=ev.S - 1e-6)
        assert ev2.grad_S @ qc2 * 0.005 >= -0.05 * 1e-6 * (1 + 1e-9)
        assert hold == HOLD_STABILITY
        return
    pytest.skip("no pose among the six where maximising σ_C lowers S")


def _tuning_run(table3, target_mm, mode, priority, threshold=0.0, duration=12.0):
    return simulate(
        table3, Regulation(tuple(v * 1e-3 for v in target_mm), duration), stability_aware=True,
        compliance=lambda t: "off" if t < TUNE_AFTER_S else mode, gains=Gains(threshold=threshold),
        priority=priority,
    )  # fmt: skip


def test_maximising_with_tracking_first_keeps_the_reachable_target_the_weighted_law_leaves(table3):
    """The issue's case: (18, 0, 55) mm, stability-aware, σ_C maximised once the target is reached."""
    k = int(TUNE_AFTER_S / 0.005)
    first = _tuning_run(table3, (18.0, 0.0, 55.0), "max", "tracking")
    e = first.log["error_model"][k:]
    assert e.max() < 0.5e-3  # within 0.5 mm all along (0.06 mm seen)
    assert first.log["sigma_c"][-1] > 1.5 * first.log["sigma_c"][k]  # and σ_C did go up (154 → 333 mm/N seen)
    assert first.log["stability"].min() > 0.0 and first.summary["snaps"] == 0
    assert np.all(first.log["priority"] == 1.0)
    weighted = _tuning_run(table3, (18.0, 0.0, 55.0), "max", "weighted")
    assert weighted.log["error_model"][-1] > 1e-3  # eq 6 trades the target for σ_C (4.6 mm seen at 30 s)


def test_with_a_threshold_tuning_stops_at_it_and_says_so(table3):
    """S* just under the S at the target: maximising σ_C cannot lower S past S*; the log names the bound."""
    base = _tuning_run(table3, (18.0, 0.0, 55.0), "off", "tracking", duration=TUNE_AFTER_S)
    S0 = float(base.log["stability"][-1])
    run = _tuning_run(table3, (18.0, 0.0, 55.0), "max", "tracking", threshold=S0 - 0.02)
    k = int(TUNE_AFTER_S / 0.005)
    assert run.log["stability"][k:].min() >= S0 - 0.02
    assert run.log["error_model"][k:].max() < 0.5e-3
    assert run.log["compliance_hold"][-1] in (HOLD_STABILITY, HOLD_OPTIMUM)


def test_the_live_loop_tunes_with_tracking_first_by_default_and_logs_the_bound(sess):
    """A live Session: priority "tracking" by default; maximising σ_C at the reached target keeps the tip on it; the
    log has the priority column and one compliance_hold event per bound; PUT-able back to eq 6."""
    from conftest import run_steps as run

    from app.live.api.state import state_json

    sess.set_target([18e-3, 0.0, 55e-3])
    run(sess, 1000)  # 5 s: the target is reached with compliance off
    assert state_json(sess)["priority"] == "tracking" and state_json(sess)["compliance_hold"] is None
    sess.set_mode(compliance="max")
    run(sess, 1600)  # 8 s of tuning
    t = sess.log.table()
    err = t.column("error_model").to_numpy()[-1500:]
    assert err.max() < 0.5e-3
    assert t.column("priority").to_numpy()[-1] == 1.0
    sc = t.column("sigma_c").to_numpy()
    assert sc[-1] > 1.5 * sc[999]
    holds = [e for e in sess.log.events() if e["kind"] == "compliance_hold"]
    assert len(holds) <= 3 and all(e["what"] for e in holds)  # settled codes only, no flicker
    assert state_json(sess)["compliance_hold"] in ("tuning", *[e["what"] for e in holds])
    sess.set_mode(priority="weighted")
    run(sess, 1)
    assert state_json(sess)["priority"] == "weighted"
    with pytest.raises(ValueError, match="priority must be one of"):
        sess.set_mode(priority="compliance")
