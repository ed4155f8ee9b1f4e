"""The compute engine for sweeps and large maps: Dask, embedded by default or a cluster by address.

- no address → an embedded ``LocalCluster`` of processes, one thread each, at most one worker per core, every
  socket on 127.0.0.1 (no dashboard);
- ``--cluster tcp://HOST:PORT`` → ``Client(address)`` on an existing scheduler.
Compiled kernels are warmed once in the driver (fills numba's on-disk cache) and once per worker
(``client.run``), so no task pays for compilation.  :func:`run_tasks` keeps a bounded number of futures in
flight and hands each result to a callback as it finishes; Dask retries the tasks of a killed worker, and a task
it gives up on gets one more try on its own before it is reported as failed.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from contextlib import contextmanager

__all__ = ["engine", "run_tasks", "TaskFailed"]


class TaskFailed:
    """The outcome of a task that Dask gave up on (e.g. it killed its worker every time it ran)."""

    def __init__(self, key, error: str):
        self.key, self.error = key, error


def _warm() -> float:
    from ctr_core import warm_up

    return warm_up()


@contextmanager
def engine(cluster: str | None = None, workers: int | None = None):
    """Yield a connected ``distributed.Client`` (and close what it started)."""
    import dask
    from distributed import Client, LocalCluster

    _warm()  # the driver fills the compile cache first; workers then only load it
    dask.config.set(
        {
            "distributed.scheduler.allowed-failures": 3,
            "distributed.worker.daemon": False,
            "distributed.worker.profile.enabled": False,
        }
    )  # its 10 ms stack sampling costs ~10 % here
    if cluster:
        client = Client(cluster, timeout="20s")
        lc = None
    else:
        cores = os.cpu_count() or 1
        n = max(1, min(workers or cores, cores))
        lc = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            scheduler_port=0,
            silence_logs=40,
        )
        client = Client(lc)
    try:
        client.wait_for_workers(1, timeout=60)
        client.run(_warm)
        yield client
    finally:
        client.close()
        if lc is not None:
            lc.close()


def run_tasks(
    client, fn: Callable, items: Iterable, on_result: Callable, in_flight: int | None = None, progress=None
) -> None:
    """Submit fn(item) for every (key, item) of ``items`` with at most ``in_flight`` pending; call
    ``on_result(key, result_or_TaskFailed)`` as each finishes (in completion order)."""
    from distributed import KilledWorker, as_completed

    items = iter(items)
    n_workers = max(1, len(client.scheduler_info().get("workers", {})))
    in_flight = in_flight or 2 * n_workers + 2
    keys = {}
    ac = as_completed()

    def submit_next() -> bool:
        try:
            key, item = next(items)
        except StopIteration:
            return False
        fut = client.submit(fn, item, key=f"{fn.__name__}-{key}", pure=False)
        keys[fut.key] = (key, item)
        ac.add(fut)
        return True

    for _ in range(in_flight):
        if not submit_next():
            break
    blamed = []  # (key, item) whose worker died while they were on it
    for fut in ac:
        key, item = keys.pop(fut.key)
        try:
            result = fut.result()
        except KilledWorker:
            blamed.append((key, item))
            result = None
        except Exception as exc:  # an error the task did not catch
            result = TaskFailed(key, f"{type(exc).__name__}: {exc}")
        fut.release()
        if result is not None:
            on_result(key, result)
            if progress is not None:
                progress()
        submit_next()
    # Dask blames every task that was on a worker when it died, so a task that kills its worker takes innocent
    # neighbours down with it.  Give each blamed task a second chance alone: only the culprit fails again.
    for key, item in blamed:
        fut = client.submit(fn, item, key=f"{fn.__name__}-{key}-alone", pure=False)
        try:
            result = fut.result()
        except Exception as exc:
            result = TaskFailed(key, f"{type(exc).__name__}: {exc}")
        fut.release()
        on_result(key, result)
        if progress is not None:
            progress()
