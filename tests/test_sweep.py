"""Sweeps and large maps on Dask (app/studies/): embedded 2-worker clusters, a
scheduler and workers started here on 127.0.0.1, resume, a killed worker, a task that always fails."""

import csv
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from app.live.server import free_port
from app.studies import bigmap
from app.studies.sweep import SUMMARY_KEYS, base_case, parse_vary, read_rows, sweep

BASE = base_case(duration=1.0)


def read_summary(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_grid_and_random_specs():
    names, cases = parse_vary(["threshold=0,0.1,0.2", "curvature2=10,20"], None, 0)
    assert names == ["threshold", "curvature2"] and len(cases) == 6
    names, cases = parse_vary(["curvature2=10:40", "aS=5:15"], 5, 3)
    assert len(cases) == 5 and all(10 <= c["curvature2"] <= 40 for c in cases)
    assert cases == parse_vary(["curvature2=10:40", "aS=5:15"], 5, 3)[1]  # seeded
    for bad in (["zeta=1,2"], ["threshold"], ["compliance=sideways"], ["aS=1:0"]):
        with pytest.raises(ValueError):
            parse_vary(bad, 3 if ":" in bad[0] else None, 0)


@pytest.mark.slow
def test_embedded_sweep_one_row_per_point_then_resume(tmp_path):
    out = tmp_path / "sw"
    vary = ["threshold=0,0.2", "controller=aware,unaware"]
    r = sweep(BASE, vary, out, workers=2, progress_bar=False)
    assert r == {**r, "runs": 4, "computed": 4, "rows": 4, "failed": 0}
    rows = read_summary(out / "summary.csv")
    assert len(rows) == 4
    assert list(rows[0])[:2] == ["threshold", "controller"] and set(SUMMARY_KEYS) <= set(rows[0])
    by = {(row["threshold"], row["controller"]): row for row in rows}
    assert int(by[("0.0", "unaware")]["snaps"]) >= 1 and int(by[("0.0", "aware")]["snaps"]) == 0  # physics, not a stub
    assert float(by[("0.2", "aware")]["min_stability"]) >= 0.2
    assert (out / "report.md").read_text().count("|") > 10 and list(out.glob("*.png"))
    assert len(list((out / "parts").glob("*.parquet"))) == 4 and not list((out / "parts").glob(".*tmp"))
    t0 = time.perf_counter()
    again = sweep(BASE, vary, out, workers=2, progress_bar=False)  # resume: nothing left to do
    assert again["computed"] == 0 and again["rows"] == 4 and time.perf_counter() - t0 < 5


def test_failing_task_is_reported_and_the_rest_finish(tmp_path):
    r = sweep(BASE, ["duration=1,0"], tmp_path, workers=2, progress_bar=False)
    rows = {row["duration"]: row for row in read_summary(tmp_path / "summary.csv")}
    assert r["rows"] == 2 and r["failed"] == 1
    assert rows["0.0"]["status"] == "failed" and "duration" in rows["0.0"]["error"]
    assert rows["1.0"]["status"] == "ok" and float(rows["1.0"]["steps"]) == 200


@pytest.fixture(scope="module")
def external_cluster(tmp_path_factory):
    """A scheduler and two one-thread workers started as processes on 127.0.0.1 (what `--cluster` points at),
    shared by this module's cluster tests (the one that kills a worker comes last; the nanny restarts it)."""
    tmp_path = tmp_path_factory.mktemp("cluster")
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    dask = os.path.join(os.path.dirname(sys.executable), "dask")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs = [
        subprocess.Popen(
            [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--dashboard-address", "127.0.0.1:0"],
            env=env,
            cwd=tmp_path,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
    ]
    time.sleep(1.5)
    procs.append(
        subprocess.Popen(
            [
                dask,
                "worker",
                addr,
                "--nworkers",
                "2",
                "--nthreads",
                "1",
                "--host",
                "127.0.0.1",
                "--dashboard-address",
                "127.0.0.1:0",
            ],
            env=env,
            cwd=tmp_path,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # its own group: the nanny's workers go with it
        )
    )
    from distributed import Client

    with Client(addr, timeout="30s") as c:
        c.wait_for_workers(2, timeout=60)
    yield addr
    # Killed, not shut down: the scheduler's orderly shutdown of nannies and workers took 8.5 s of the run.  Each
    # process is its own group (the nanny's workers with it), and everything it wrote is under tmp_path.
    for p in procs[::-1]:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    for p in procs:
        p.wait(10)


def test_sweep_on_a_cluster_by_address(tmp_path, external_cluster):
    r = sweep(BASE, ["aS=5,10,15"], tmp_path, cluster=external_cluster, progress_bar=False)
    assert r["rows"] == 3 and r["failed"] == 0


def test_killing_a_worker_mid_sweep_loses_no_rows(tmp_path, external_cluster):
    from distributed import Client

    out = tmp_path / "sw"
    base = {**BASE, "duration": 6.0}  # ~0.4 s per run, so the kill lands while tasks run
    vary = ["aS=5,7,9,11,13,15"]
    box = {}
    th = threading.Thread(
        target=lambda: box.update(r=sweep(base, vary, out, cluster=external_cluster, progress_bar=False))
    )
    th.start()
    t0 = time.monotonic()
    while not list((out / "parts").glob("*.parquet")) and time.monotonic() - t0 < 120:
        time.sleep(0.05)
    with Client(external_cluster, timeout="30s") as c:
        pids = c.run(os.getpid)
    os.kill(next(iter(pids.values())), signal.SIGKILL)  # the nanny restarts it; Dask retries its task
    th.join(300)
    assert box["r"]["rows"] == 6 and box["r"]["failed"] == 0
    assert len(read_rows(out / "parts")) == 6


@pytest.mark.slow
def test_map_on_two_workers_equals_serial():
    par = bigmap.compute("stability", "table3", r=(0.018, 0.021, 0.019), resolution=41, chunk=200, workers=2)
    ser = bigmap.compute("stability", "table3", r=(0.018, 0.021, 0.019), resolution=41, chunk=200, serial=True)
    assert par["chunks"] == ser["chunks"] > 1
    np.testing.assert_array_equal(par["stability"], ser["stability"])
    np.testing.assert_array_equal(par["stable"], ser["stable"])
    from ctr_core import presets
    from ctr_core.maps import relative_angle_map

    whole = relative_angle_map(presets.get("table3"), (0.018, 0.021, 0.019), resolution=41)
    np.testing.assert_array_equal(par["stability"], whole.stability)
    wp = bigmap.compute("workspace", "table3", samples=30_000, chunk=10_000, bins=20, workers=2)
    ws = bigmap.compute("workspace", "table3", samples=30_000, chunk=10_000, bins=20, serial=True)
    np.testing.assert_array_equal(wp["stable"], ws["stable"])
    np.testing.assert_array_equal(wp["unstable"], ws["unstable"])
    assert wp["stable"].sum() + wp["unstable"].sum() > 25_000 and wp["unstable"].sum() > 0


def test_map_command_writes_png_and_grid(tmp_path):
    from app.cli import main

    assert (
        main(
            [
                "map",
                "workspace",
                "--samples",
                "5000",
                "--chunk",
                "2500",
                "--bins",
                "10",
                "--serial",
                "--no-progress",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    d = np.load(tmp_path / "workspace.npz")
    assert d["stable"].shape == (10, 20) and (tmp_path / "workspace.png").stat().st_size > 5000


@pytest.mark.slow
def test_a_task_that_kills_its_worker_every_time_is_recorded_and_the_rest_finish():
    from crashers import crash_on

    from app.studies.engine import TaskFailed, engine, run_tasks

    results = {}
    with engine(workers=2) as client:
        run_tasks(
            client,
            crash_on,
            [(k, v) for k, v in enumerate(["a", "crash", "b", "c"])],
            lambda k, r: results.update({k: r}),
        )
    assert results[0] == "a" and results[2] == "b" and results[3] == "c"
    assert isinstance(results[1], TaskFailed) and "KilledWorker" in results[1].error
