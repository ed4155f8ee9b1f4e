"""Replay (app/live/replay/session.py): every format the app writes reads back to the recorded steps, and the replayed
snapshot at a time is the recorded step at that time (tip, joints, snaps); the browser test is in
tests/test_browser.py."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import run_steps as run

from app.live.control import formats
from app.live.foxglove import mcapfile
from app.live.replay.reading import ReplayError, read_log
from app.live.replay.session import ReplaySession


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A stepped session (a target, a tip load, a torus that snaps) and its exports in each format."""
    from app.live.control.session import Session

    d = tmp_path_factory.mktemp("rec")
    s = Session("table3", d / "sessions")
    s.set_target([5e-3, -20e-3, 50e-3])
    run(s, 150)
    s.set_load(mass_g=20)
    run(s, 50)
    s.set_load(force=(0, 0, 0))
    s.set_mode(stability_aware=False)
    s.play("torus", duration=0.5)
    run(s, 120)
    log = s.log
    files = {"folder": log.path}
    (d / "log.csv").write_bytes(b"".join(formats.iter_csv(log)))
    (d / "log.json").write_bytes(b"".join(formats.iter_json(log)))
    (d / "log.parquet").write_bytes(formats.parquet_bytes(log))
    (d / "log.mcap").write_bytes(mcapfile.mcap_bytes(log))
    files.update({ext: d / f"log.{ext}" for ext in ("csv", "json", "parquet", "mcap")})
    table = log.table()
    s.stop()
    return files, table


@pytest.mark.parametrize("fmt", ["folder", "parquet", "csv", "json", "mcap"])
def test_each_format_reads_back_to_the_recorded_steps(recorded, fmt):
    files, table = recorded
    log = read_log(files[fmt])
    assert len(log) == table.num_rows == 320 and log.n == 3
    np.testing.assert_allclose(log.time, table.column("time").to_numpy(), rtol=0, atol=1e-9)  # MCAP: integer ns
    for a in "xyz":
        np.testing.assert_allclose(
            log.columns["tip_physical"][:, "xyz".index(a)], table.column(f"tip_physical_{a}").to_numpy(), rtol=1e-6
        )
    np.testing.assert_allclose(log.columns["q_model"][:, 4], table.column("q_model_r2").to_numpy(), rtol=1e-6)
    assert log.meta["preset"] == "table3"


@pytest.mark.parametrize("fmt", ["folder", "mcap"])
def test_the_replayed_snapshot_is_the_recorded_step_at_that_time(recorded, fmt):
    files, table = recorded
    rs = ReplaySession(read_log(files[fmt]), files[fmt].name)
    t = table.column("time").to_numpy()
    tips = np.column_stack([table.column(f"tip_physical_{a}").to_numpy() for a in "xyz"])
    for k in (0, 37, 160, 175, 319):  # before, with and after the load, and the torus
        rs.seek(float(t[k]) + 0.001)  # between steps: the step shown is the last one at or before the time
        snap = rs.snapshot()
        assert snap.time_s == pytest.approx(t[k], abs=1e-9) and snap.step == k
        np.testing.assert_array_equal(snap.tip_physical, tips[k].astype(np.float64))
        np.testing.assert_allclose(snap.backbone_physical[-1], tips[k], atol=2e-6)  # re-solved (float32 joints)
    rs.seek(float(t[175]))
    assert rs.snapshot().tip_force is not None and rs.snapshot().load_deflection is not None
    snaps = int(table.column("snap").to_numpy().sum())
    rs.seek(float(t[-1]))
    assert len(rs.snapshot().snaps) == len(rs.snaps) == snaps
    rs.seek(float(t[0]))
    assert len(rs.snapshot().snaps) == 0


def test_the_clock_plays_at_the_chosen_speed_and_stops_at_the_end(recorded):
    files, table = recorded
    rs = ReplaySession(read_log(files["parquet"]))
    rs.set_speed(4.0)
    rs.set_playing(True)
    import time

    time.sleep(0.2)
    t = rs.time_now()
    assert 0.6 < t - rs.t0 < 1.2  # 0.2 s of wall time at 4×
    rs.seek(rs.t0 + rs.duration - 0.01)
    time.sleep(0.1)
    assert rs.time_now() == rs.t0 + rs.duration and not rs.playing
    with pytest.raises(ValueError, match="speed must be one of"):
        rs.set_speed(3.0)
    with pytest.raises(ValueError, match="replay of a recorded session"):
        rs.set_target([0, 0, 0.05])


@pytest.mark.parametrize(
    "name, content, words",
    [
        ("missing.parquet", None, "no such file"),
        ("notes.txt", b"hello", "not a session log"),
        ("log.csv", b"a,b\n1,2\n", "without the tubes"),
        ("log.json", b"{not json", "cannot be read as a session log"),
        ("log.mcap", b"\x89MCAP0\r\n garbage", "cannot be read as a session log"),
    ],
)
def test_a_file_that_is_not_a_log_gets_one_line(tmp_path, name, content, words):
    p = tmp_path / name
    if content is not None:
        p.write_bytes(content)
    with pytest.raises(ReplayError, match=words) as err:
        read_log(p)
    assert "\n" not in str(err.value)


def test_a_preset_change_is_replayed_with_each_rows_robot(tmp_path):
    from app.live.control.session import Session

    s = Session("table3", tmp_path)
    run(s, 20)
    s.set_preset("table4")
    run(s, 20)
    path = s.log.path
    table = s.log.table()
    s.stop()
    s2 = ReplaySession(read_log(path))
    for k, name in ((5, "table3"), (30, "table4")):
        s2.seek(float(table.column("time").to_numpy()[k]))
        snap = s2.snapshot()
        assert snap.preset == name
        tip = np.array([table.column(f"tip_physical_{a}").to_numpy()[k] for a in "xyz"])
        np.testing.assert_allclose(snap.backbone_physical[-1], tip, atol=2e-6)
