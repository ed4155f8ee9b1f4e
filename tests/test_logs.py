"""The session log (app/live/control/log.py) and its exports (app/live/control/formats.py, app/live/foxglove/mcapfile.py): one folder per
session, compact Parquet parts, a CSV journal that survives a crash, the events log, and every export format read
back with its own reader against the values the control loop produced."""

import io
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import run_steps
from mcap.reader import make_reader

from app.live.control import formats
from app.live.control import log as logmod
from app.live.control.log import arrow_schema, fold_physical, read_session, unfold_physical
from app.live.foxglove import mcapfile
from app.live.foxglove import steps as step_msg
from ctr_core.logschema import read_csv


@pytest.fixture
def small_parts(monkeypatch):
    monkeypatch.setattr(logmod, "PART_ROWS", 50)


def _snapped(sess):
    """The unaware torus snaps at 0.37 s: afterwards the physical robot differs from the model."""
    sess.set_mode(stability_aware=False)
    sess.play("torus")
    run_steps(sess, 200)
    assert sess.snapshot().snaps and not sess.snapshot().coincident


def test_parts_are_compacted_and_read_back_exactly_as_float32(sess, small_parts):
    _snapped(sess)
    sess.log.flush()
    table = sess.log.table()
    meta, cols, rows = read_csv(formats.csv_bytes(sess.log))
    assert table.num_rows == rows.shape[0] == sess.log.rows == 200
    # the journal holds full float64 text; what is read back is its float32 rounding, wherever the part lives
    journal = b"".join(sess.log.part_path(k, "csv").read_bytes() for k in [sess.log._part])
    assert journal.startswith(b"time,")
    sess.stop()
    assert not list(sess.log.path.glob("part-*.csv"))  # all compacted at the end
    after = read_session(sess.log.path, sess.log.schema)
    assert after.combine_chunks().equals(table.combine_chunks())  # journal or Parquet: the same numbers
    np.testing.assert_allclose(after.column("time").to_numpy(), np.arange(200) * 0.005, rtol=0, atol=1e-12)
    for name in ("q_physical_psi1", "tip_physical_x", "stability_physical"):
        col = after.column(name).to_numpy()
        assert np.all(np.isfinite(col)) and col.dtype == np.float32
    # after the snap the physical robot's joints differ from the model's, and both are kept
    assert np.any(after.column("q_physical_psi1").to_numpy() != after.column("q_model_psi1").to_numpy())


def test_physical_columns_are_stored_once_while_they_equal_the_model(sess):
    _snapped(sess)
    table = sess.log.table()
    folded = fold_physical(table, 3)
    same = np.asarray(folded.column("tip_physical_x").is_null())
    assert same.any() and not same.all()  # coincident before the snap, apart after it
    equal = table.column("tip_physical_x").to_numpy() == table.column("tip_model_x").to_numpy()
    np.testing.assert_array_equal(same, equal)
    assert unfold_physical(folded, 3).equals(table)


def test_a_crash_leaves_a_readable_journal(sess, tmp_path):
    run_steps(sess, 30)
    sess.log.flush()
    path, k = sess.log.path, sess.log._part
    journal = sess.log.part_path(k, "csv")
    data = journal.read_bytes()
    journal.write_bytes(data + b"0.15,0.001,0.0")  # a kill -9 in the middle of a line
    t = read_session(path, arrow_schema(3))
    assert t.num_rows == 30  # the torn line is dropped, every whole row is there


def test_events_record_commands_refusals_snaps_and_presets(sess):
    sess.set_mode(threshold=0.5)
    with pytest.raises(ValueError):
        sess.set_mode(threshold=float("nan"))
    with pytest.raises(ValueError):
        sess.set_target([2.0, 0.0, 0.0])  # outside the ±1 m box
    sess.set_target([0.0, -0.03, 0.045])  # a target: in every row, not an event
    _snapped(sess)
    sess.set_preset("table4")
    ev = sess.log.events()
    kinds = [e["kind"] for e in ev]
    assert kinds[0] == "start" and "snap" in kinds and kinds[-1] == "preset"
    assert [e["threshold"] for e in ev if e.get("command") == "SetMode" and "threshold" in e] == [0.5]
    refused = [e for e in ev if e["kind"] == "refused"]
    assert [e["what"] for e in refused] == ["set_mode", "set_target"]
    assert not any(e.get("command") == "SetTarget" for e in ev)
    snap = next(e for e in ev if e["kind"] == "snap")
    assert set(snap) >= {"psi_before_rad", "r_before_m", "tip_jump_m", "time_s"}  # SI, units in the names
    assert len(ev[-1]["tubes"]) == 3 and ev[-1]["tubes"][0]["length"] == pytest.approx(0.3981)
    # one log across the preset change: the column says which robot each row is
    run_steps(sess, 5)
    assert set(sess.log.table().column("preset").to_pylist()) == {"table3", "table4"}


def test_refusals_are_rate_limited_so_a_client_cannot_fill_the_disk(sess):
    for _ in range(500):
        with pytest.raises(ValueError):
            sess.set_target([float("inf"), 0.0, 0.0])
    refused = [e for e in sess.log.events() if e["kind"] == "refused"]
    assert len(refused) == logmod.REFUSALS_PER_S and sess.log.events_suppressed == 500 - logmod.REFUSALS_PER_S


def test_every_export_reads_back_to_the_same_numbers(sess):
    sess.set_mode(compliance="max")  # the MCAP file draws the compliance ellipsoid while σ_C is tuned
    run_steps(sess, 40)
    sess.set_mode(compliance="off")
    _snapped(sess)
    table = sess.log.table()
    n = table.num_rows
    # CSV (the float32 values printed shortest, so they parse back to the same float32)
    meta, cols, rows = read_csv(formats.csv_bytes(sess.log))
    assert meta["units"]["q_model_r1"] == "m" and meta["units"]["q_model_psi1"] == "rad"
    np.testing.assert_array_equal(rows[:, cols.index("stability")].astype(np.float32), table.column("stability"))
    # JSON (columnar; NaN as null)
    j = json.loads(formats.json_bytes(sess.log))
    assert j["rows"] == n and j["columns"] == cols
    np.testing.assert_array_equal(np.float32(j["data"]["tip_physical_z"]), table.column("tip_physical_z"))
    assert set(j["data"]["snap"]) == {0, 1}
    # Parquet
    t = pq.read_table(io.BytesIO(formats.parquet_bytes(sess.log)))
    assert t.equals(table.replace_schema_metadata(t.schema.metadata))
    assert json.loads(t.schema.metadata[b"ctr_teleop"])["preset"] == "table3"
    # MCAP (Foxglove's SDK writer): every step on /log/step, in order, log time = the step's wall clock, the
    # simulation time in each message; the Foxglove channels at SCENE_HZ of simulation time
    reader = make_reader(io.BytesIO(mcapfile.mcap_bytes(sess.log)), validate_crcs=True)
    summary = reader.get_summary()
    counts = {c.topic: summary.statistics.channel_message_counts.get(c.id, 0) for c in summary.channels.values()}
    t = table.column("time").to_numpy()
    frames = len(mcapfile.scene_rows(t))
    assert counts == {
        "/log/step": n, "/events": len(sess.log.events()),
        "/robot": frames, "/tf": frames, "/joint_states": frames, "/stability": frames, "/compliance": frames,
    }  # fmt: skip
    assert 1 < frames < n / 10
    steps = [m for _, ch, m in reader.iter_messages(topics=["/log/step"], log_time_order=True)]
    wall_ns = np.round(table.column("wall_time").to_numpy() * 1e9).astype(np.int64)
    assert wall_ns[0] > 1.7e18  # 2023 or later: the wall clock, not the simulation time
    assert [m.log_time for m in steps] == wall_ns.tolist()
    rec = np.frombuffer(b"".join(m.data for m in steps), step_msg.payload_dtype(step_msg.step_channel(3)))
    np.testing.assert_array_equal(rec["t"], t)
    fields = step_msg.step_channel(3)["floats"]
    for col in ("q_physical_psi1", "q_model_r3", "tip_physical_z", "stability", "sigma_c_physical", "threshold"):
        np.testing.assert_array_equal(rec["f"][:, fields.index(col)], table.column(col).to_numpy())  # float32 both
    np.testing.assert_array_equal(rec["b"][:, 1], table.column("snap").to_numpy(zero_copy_only=False))
    schema = next(s for s in summary.schemas.values() if s.name == "ctr_teleop/msg/Step")
    assert schema.encoding == "ros2msg" and schema.data.startswith(b"float64 time_s\nfloat32[3] psi_model_rad")
    events = [json.loads(m.data) for _, ch, m in reader.iter_messages(topics=["/events"])]
    assert [e["kind"] for e in events][0] == "start" and "snap" in {e["kind"] for e in events}
    # the robot: a SceneUpdate whose first tube's line strip ends at the logged physical tip of its step
    robots = [(m.log_time, m.data) for _, ch, m in reader.iter_messages(topics=["/robot"])]
    k = int(np.searchsorted(wall_ns, robots[-1][0]))
    su = _scene_update(robots[-1][1], summary)
    tube1 = su.entities[0].lines[0]
    end = tube1.points[-1]
    tip = [table.column(f"tip_physical_{a}")[k].as_py() for a in "xyz"]
    np.testing.assert_allclose([end.x, end.y, end.z], tip, atol=2e-6)  # re-solved from float32 joints
    assert tube1.thickness == pytest.approx(sess.snapshot().outer_diameters[0])
    ids = [{e.id for e in _scene_update(d, summary).entities} for _, d in robots]
    assert "compliance" in ids[1] and "compliance" not in ids[-1]  # while compliance "max" ran, and after
    ts = su.entities[0].timestamp
    assert su.entities[0].frame_id == "base" and ts.seconds + ts.nanos * 1e-9 == pytest.approx(t[k], abs=1e-6)


def _scene_update(data: bytes, summary):
    """A /robot message decoded with the protobuf schema the file carries."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    schema = next(s for s in summary.schemas.values() if s.name == "foxglove.SceneUpdate")
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.SceneUpdate")).FromString(data)


def test_an_empty_session_exports(sess):
    assert formats.parquet_bytes(sess.log) and json.loads(formats.json_bytes(sess.log))["rows"] == 0
    reader = make_reader(io.BytesIO(mcapfile.mcap_bytes(sess.log)))
    assert reader.get_summary().statistics.message_count == 1  # the start event only
