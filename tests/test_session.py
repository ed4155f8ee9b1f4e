"""The Session (app/live/control/session.py) without a browser: commands, the control step, failures, the session log."""

import numpy as np
import pytest
from conftest import run_steps as run

import ctr_core.simulate as loop_mod  # the control-period body the Session runs
from app.live.control import formats
from ctr_core.logschema import read_csv


def test_session_starts_at_home_and_tracks_a_target(sess):
    snap = sess.snapshot()
    np.testing.assert_array_equal(snap.q_model, [0, 0, 0, 0.02, 0.02, 0.02])
    assert snap.stability_aware and snap.compliance == "off" and snap.preset == "table3"
    sess.set_target([5e-3, -25e-3, 50e-3])
    run(sess, 600)  # 3 s at dt = 5 ms
    snap = sess.snapshot()
    assert snap.error_model < 1e-5 and snap.error_physical < 1e-5  # < 0.01 mm holding a point
    assert snap.time_s == pytest.approx(600 * 0.005)
    assert snap.sigma_c > 0 and snap.stability > 0


def test_bad_commands_are_refused_and_change_nothing(sess):
    run(sess, 5)
    before = sess.snapshot()
    for bad in ([np.nan, 0, 0.05], [0, np.inf, 0.05], [1.5, 0, 0], [0, 0], "abc"):
        with pytest.raises(ValueError):
            sess.set_target(bad)
    with pytest.raises(ValueError, match="compliance"):
        sess.set_mode(compliance="maybe")
    with pytest.raises(ValueError, match="threshold"):
        sess.set_mode(threshold=float("nan"))
    with pytest.raises(ValueError, match="unknown gain"):
        sess.set_gains(alpha=1.0)
    with pytest.raises(ValueError, match="a0"):
        sess.set_gains(a0=-1.0)
    with pytest.raises(ValueError, match="unknown preset"):
        sess.set_preset("table9")
    with pytest.raises(ValueError, match="kind"):
        sess.play("spiral")
    after = sess.snapshot()
    np.testing.assert_array_equal(after.target, before.target)
    assert after.gains == before.gains and after.compliance == before.compliance and after.preset == "table3"


def test_a_failing_step_keeps_the_last_good_state(sess, monkeypatch):
    sess.set_target([5e-3, -25e-3, 50e-3])
    run(sess, 10)
    good = sess.snapshot()
    rows = sess.log.rows
    real = loop_mod.law
    monkeypatch.setattr(loop_mod, "law", lambda *a: (_ for _ in ()).throw(FloatingPointError("boom")))
    run(sess, 3)
    bad = sess.snapshot()
    assert bad.failures == 3 and "boom" in bad.last_error
    np.testing.assert_array_equal(bad.q_model, good.q_model)
    assert bad.time_s == good.time_s and sess.log.rows == rows  # nothing half-applied, nothing logged
    failed = [e for e in sess.log.events() if e["kind"] == "step_failed"]  # the first of the run, in full
    assert len(failed) == 1 and failed[0]["error"] == "FloatingPointError: boom"
    assert failed[0]["q_model"] == sess._loop.robot.q.tolist() and failed[0]["target_m"] == good.target.tolist()
    assert failed[0]["gains"]["aS"] == good.gains.aS and failed[0]["stability_aware"] is True
    monkeypatch.setattr(loop_mod, "law", real)
    run(sess, 3)
    assert sess.snapshot().time_s > good.time_s and sess.log.rows == rows + 3


def test_log_is_written_through_with_metadata(sess):
    sess.set_target([5e-3, -25e-3, 50e-3])
    run(sess, 40)
    meta, cols, rows = read_csv(formats.csv_bytes(sess.log))
    assert rows.shape == (40, len(cols))
    assert meta["preset"] == "table3" and meta["version"] and meta["started_utc"] and "gains" in meta
    assert len(meta["tubes"]) == 3 and meta["r_max_m"] == [0.04] * 3
    np.testing.assert_allclose(rows[:, cols.index("time")], np.arange(40) * 0.005, atol=1e-12)
    np.testing.assert_allclose(rows[-1, cols.index("target_x") : cols.index("target_x") + 3], [5e-3, -25e-3, 50e-3])
    import json

    j = json.loads(formats.json_bytes(sess.log))
    assert j["rows"] == 40 and j["columns"] == cols and j["metadata"]["preset"] == "table3"
    assert j["data"]["time"] == rows[:, 0].tolist() and set(j["data"]["preset"]) == {"table3"}
    sess.stop()
    from app.live.control.log import read_session

    assert sorted(p.name for p in sess.log.path.iterdir()) == ["events.jsonl", "meta.json", "part-000000.parquet"]
    on_disk = read_session(sess.log.path, sess.log.schema)  # after stop: nothing lost, all compacted
    assert on_disk.num_rows == 40 and on_disk.column("time").to_pylist() == rows[:, 0].tolist()


def test_modes_pause_reset_preset_and_playback(sess):
    sess.set_mode(stability_aware=False, compliance="max", threshold=0.2)
    s = sess.snapshot()
    assert not s.stability_aware and s.compliance == "max" and s.threshold == 0.2
    sess.set_gains(aC=150.0)
    assert sess.snapshot().gains.aC == 150.0
    sess.set_mode(compliance="off")
    sess.play("torus")
    run(sess, 200)  # 1 s of the unaware torus: the robot snaps at 0.37 s
    s = sess.snapshot()
    assert s.trajectory == "torus" and len(s.snaps) >= 1 and not s.coincident
    assert s.backbone_model is not None and s.error_physical > 5 * s.error_model
    sess.pause(True)
    n = sess.log.rows
    run(sess, 20)
    assert sess.log.rows == n and sess.snapshot().paused
    sess.pause(False)
    sess.reset()
    s = sess.snapshot()
    assert s.snaps == () and s.coincident and s.backbone_model is None
    np.testing.assert_array_equal(s.q_physical, [0, 0, 0, 0.02, 0.02, 0.02])
    old = sess.log.path
    sess.set_preset("table4")
    s = sess.snapshot()
    assert s.preset == "table4" and sess.log.path == old and s.n == 3  # one session, one log
    ev = sess.log.events()[-1]
    assert ev["kind"] == "preset" and ev["preset"] == "table4" and len(ev["tubes"]) == 3
    run(sess, 5)
    sess.home()
    from ctr_core import presets, solve
    from ctr_core.simulate import home

    home_tip = solve(presets.get("table4"), home(3), jacobian=False, compliance=False, backbone=False).tip_position
    np.testing.assert_allclose(sess.snapshot().target, home_tip, atol=1e-12)  # Home targets the home tip
    run(sess, 200)
    assert sess.snapshot().error_physical < 1e-5  # and drives the robot there


def test_playback_ends_and_holds_its_last_point(sess):
    sess.play("regulation", point=[5e-3, 5e-3, 50e-3], duration=0.1)
    run(sess, 30)
    s = sess.snapshot()
    assert s.trajectory is None
    np.testing.assert_allclose(s.target, [5e-3, 5e-3, 50e-3])


def test_state_after_a_command_reports_errors_against_the_new_target(sess):
    """A snapshot published right after Set target pairs the new target with errors measured against it (it used
    to carry the previous step's errors: 0 mm at home although the new target is 22 mm away)."""
    run(sess, 1)
    target = np.array([5e-3, -25e-3, 50e-3])
    sess.set_target(target)
    s = sess.snapshot()
    np.testing.assert_array_equal(s.target, target)
    assert s.error_physical == pytest.approx(np.linalg.norm(s.tip_physical - target), rel=1e-12)
    assert s.error_model == pytest.approx(np.linalg.norm(s.tip_model - target), rel=1e-12)
    assert s.error_physical > 0.02  # 22 mm from home
