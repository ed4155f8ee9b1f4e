"""The log's exports are made in a process of their own (app/live/api/exporting.py): the same bytes as made in
the server, their errors reported before the first byte, and a download cut short ends the process."""

from __future__ import annotations

import io
import multiprocessing

import pyarrow.parquet as pq
import pytest
from conftest import run_steps

from app.live.api import exporting
from app.live.control import formats
from ctr_core.logschema import read_csv


def _exporters() -> list:
    return [p for p in multiprocessing.active_children() if p.name.startswith("ctr-export-")]


def test_an_export_made_in_its_own_process_is_the_servers_own_export_byte_for_byte(sess, monkeypatch):
    run_steps(sess, 120)
    want = {"csv": formats.csv_bytes(sess.log), "json": formats.json_bytes(sess.log)}
    # the server's own formatters, broken here, are not the ones that run: the export process imported its own
    for name in ("iter_csv", "iter_json", "parquet_bytes"):
        monkeypatch.setattr(formats, name, lambda *a, **k: pytest.fail("formatted in the server"))
    for what in ("csv", "json"):
        assert b"".join(exporting.export(what, sess.log)) == want[what]
    _, cols, rows = read_csv(b"".join(exporting.export("csv", sess.log)))
    assert rows.shape == (120, len(cols))
    table = pq.read_table(io.BytesIO(b"".join(exporting.export("parquet", sess.log))))
    assert table.num_rows == 120 and b"ctr_teleop" in table.schema.metadata
    assert _exporters() == []


def test_a_failing_export_raises_before_its_first_byte_with_the_reason(sess):
    run_steps(sess, 5)
    with pytest.raises(exporting.ExportFailed, match="no export 'xml'"):
        exporting.export("xml", sess.log)
    assert _exporters() == []


def test_a_download_cut_short_ends_the_export_process(sess):
    run_steps(sess, 50)
    pieces = exporting.export("csv", sess.log)
    assert next(pieces).startswith(b"#")
    pieces.close()  # what Starlette does when the client goes away
    assert _exporters() == []
