"""The 3D view's notices (app/live/view/cues.py), driven with stand-in snapshots: one per out-of-reach episode however
the reach flag wavers, one per σ_C-tuning bound."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np

from app.live.view.cues import Notices
from ctr_core.controller.priority import HOLD_LIMIT, HOLD_STABILITY


def _scene():
    notices, texts = [], []
    sc = SimpleNamespace(
        _texts=texts,
        _target_ball=SimpleNamespace(color=None),
        _target_ball_colour=None,
        _reach_marker=SimpleNamespace(position=None, visible=False),
        _reach_noticed=False,
        _reach_back_at=None,
        _reach_target=None,
        _hold_noticed=0,
        _notify=lambda client, title, body, colour: (notices.append(title), texts.append(body)),
    )
    return sc, notices


def _snap(reachable, target=(0.0, 0.0, 0.05), held_by="", way_out_on=True, **kw):
    return SimpleNamespace(
        reachable=reachable,
        target=np.array(target),
        tip_model=np.zeros(3),
        out_of_reach=2e-3,
        held_by=held_by,
        way_out_on=way_out_on,
        **kw,
    )


def test_a_wavering_reach_flag_gives_one_notice_and_a_new_episode_another(monkeypatch):
    sc, notices = _scene()
    now = [100.0]
    monkeypatch.setattr(time, "monotonic", lambda: now[0])
    for k in range(40):  # the flag flips every period for 2 s of the same target
        now[0] += 0.05
        Notices.reach(sc, _snap(reachable=k % 2 == 0))
    assert notices == ["Out of reach"]
    for _ in range(30):  # reachable for 1.5 s: the episode is over
        now[0] += 0.05
        Notices.reach(sc, _snap(True))
    Notices.reach(sc, _snap(False))
    assert len(notices) == 2
    Notices.reach(sc, _snap(False, target=(0.0, 0.0, 0.06)))  # another target out of reach: a new one
    assert len(notices) == 3
    sc, notices = _scene()  # held by the barrier: said as what it is
    Notices.reach(sc, _snap(False, held_by="the stability barrier (S = 2.168, S* = 2)"))
    assert notices == ["Held short of the target"]
    assert "plans a stable way out through home" in sc._texts[-1]
    sc, notices = _scene()  # held again after the way out: no promise of another
    led_back = "the stability barrier (S = 2.168, S* = 2); a stable way out through home led back here"
    Notices.reach(sc, _snap(False, held_by=led_back))
    assert "plans a stable way out" not in sc._texts[-1] and "reachable another way" in sc._texts[-1]
    sc, notices = _scene()  # the way out turned off: no promise of one either
    Notices.reach(sc, _snap(False, held_by="the stability barrier (S = 2.168, S* = 2)", way_out_on=False))
    assert "plans a stable way out" not in sc._texts[-1] and "reachable another way" in sc._texts[-1]


def test_each_tuning_bound_is_announced_once():
    sc, notices = _scene()
    for hold in (0, HOLD_STABILITY, HOLD_STABILITY, HOLD_STABILITY, HOLD_LIMIT, HOLD_LIMIT, 0, HOLD_LIMIT):
        Notices.tuning(sc, SimpleNamespace(compliance="max", priority="tracking", compliance_hold=hold, sigma_c=0.1))
    assert notices == [
        "σ_C maximising: held by instability avoidance (S near S*)",
        "σ_C maximising: held by a joint limit",
        "σ_C maximising: held by a joint limit",
    ]
