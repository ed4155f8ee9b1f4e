"""A seeded random operator over this round's features, stepping a live Session: targets anywhere (reachable or
not), loads from nothing to far beyond what the robot carries, masses, modes and S* changed mid-motion, scene
meshes placed across the robot and removed, trajectories started and stopped.  After every action the state is
strict JSON, every step is either logged or counted as a failure, a load the robot carries is the exact loaded
equilibrium at the physical robot's joints, and the clearance is consistent with its contact flag."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from conftest import run_steps as run

from app.live.api.state import state_json
from app.obstacles import SceneMesh
from ctr_core import solve


def random_action(rng, s):
    R = s._loop.robot
    k = int(rng.integers(8))
    tip = s.snapshot().tip_physical
    if k == 0:
        s.set_target(rng.uniform([-0.06, -0.06, -0.01], [0.06, 0.06, 0.09]))  # anywhere, reachable or not
    elif k == 1:
        s.set_target(tip + rng.normal(scale=3e-3, size=3))
    elif k == 2:
        s.set_load(force=rng.uniform(-5.0, 5.0, 3) * rng.choice([0.01, 0.1, 1.0]))
    elif k == 3:
        s.set_load(mass_g=float(rng.uniform(0, 200)), gravity=str(rng.choice(["-x", "+y", "-y", "-z"])))
    elif k == 4:
        s.set_load(force=(0.0, 0.0, 0.0))
    elif k == 5:
        s.set_mode(
            stability_aware=bool(rng.integers(2)),
            compliance=str(rng.choice(["off", "max", "min"])),
            threshold=float(rng.uniform(-1, 5)),
        )
    elif k == 6:
        if rng.integers(3) == 0:
            s.set_scene(None)
        else:
            box = trimesh.creation.box(extents=rng.uniform(2e-3, 12e-3, 3))
            box.apply_translation(tip + rng.normal(scale=4e-3, size=3))
            s.set_scene(SceneMesh(box, "random box"))
    else:
        if R.trajectory is None:
            s.play("torus", duration=float(rng.uniform(0.2, 1.0)))
        else:
            s.stop_trajectory()
    return k


@pytest.mark.parametrize("seed", [0, 1, 6])  # 6: many loads past a fold and contacts
def test_a_random_operator_keeps_every_promise(tmp_path, seed):
    from app.live.control.session import Session

    rng = np.random.default_rng(seed)
    s = Session("table3", tmp_path)
    steps = 0
    checked_loads = 0
    try:
        for _ in range(40):
            random_action(rng, s)
            n = int(rng.integers(5, 25))
            run(s, n)
            steps += n
            s.clearance.update()  # the monitor's query, in this thread (its thread runs only with the loop)
            st = state_json(s)
            json.dumps(st, allow_nan=False)  # strict JSON, whatever happened
            snap = s.snapshot()
            assert snap.problems == () or all("t = " in p for p in snap.problems), snap.problems
            assert s.log.rows + snap.failures == steps
            if snap.tip_force is not None and snap.load_deflection is not None and checked_loads < 6:
                checked_loads += 1
                exact = solve(s._loop.robot.tubes, snap.q_physical, tip_force=snap.tip_force)
                assert np.linalg.norm(exact.tip_position - snap.tip_physical) < 1e-9
            c = s.clearance.latest
            if s.clearance.scene is not None and c is not None:
                assert np.isfinite(c.clearance_m) and c.contact == (c.clearance_m <= 0.0)
                assert st["contact"] == c.contact
            else:
                assert st["clearance_mm"] is None
        events = s.log.events()
        applied = [e for e in events if e.get("command") == "SetLoad"]
        assert applied  # the operator did hang loads
        assert all(e["kind"] != "failed" for e in events)  # no command ever failed to apply
    finally:
        s.stop()
