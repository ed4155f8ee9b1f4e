"""Allocators that give memory back: every process of `serve` (server, control loop, work pool) calls
:func:`settle_allocators` first.

- glibc serves every allocation above 128 kB from its own mmap, returned to the system when freed.  By default
  glibc raises that threshold after the first large free, and the exports' pieces (MBs, made and freed every
  export) then fragment the heap: a 10-minute soak grew 44 MB a minute.
- at most two glibc arenas: each thread that allocates under contention otherwise gets an arena of its own
  (up to 8 per core), each fragmenting on its own; the server has some 13 threads.
- pyarrow allocates from the system allocator (so the two settings above apply to it), not from its bundled
  mimalloc, which keeps what it frees: ``ARROW_DEFAULT_MEMORY_POOL=system`` for Arrow's C++ code (the Parquet and
  CSV writers; set in app/__init__.py, before pyarrow is imported) and :func:`pyarrow.set_memory_pool` for what
  Python allocates.  With only the latter, writing the log's Parquet parts still went through mimalloc (a 1 GiB
  reservation in the control process, its resident part growing 1.3 MB a minute).

- :class:`Trimmer`: every few seconds, glibc gives back the free pages inside its heaps (``malloc_trim``).
  Freed small and medium blocks (an export's pieces, a reconnecting tab's messages) otherwise stay in the heap
  as holes that the next allocations do not fill: with exports and preset switches the server's heap held 15 MB
  free after 3 minutes and its RSS grew 9 MB a minute.  The server and the work pool trim; the control
  process does not (a trim holds the allocator's lock for milliseconds, and the loop allocates).

Measured with `bench/soak.py` (the README's Benchmarks section).  Elsewhere than glibc: nothing changes.
"""

from __future__ import annotations

import functools
import sys
import threading

M_ARENA_MAX = -8
M_MMAP_THRESHOLD = -3


@functools.cache
def _glibc():
    """glibc's allocator functions, or None elsewhere."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        return libc if hasattr(libc, "mallopt") and hasattr(libc, "malloc_trim") else None
    except OSError:
        return None


def settle_allocators(role: str, threshold: int = 128 * 1024, arenas: int = 2) -> None:
    """Set the allocators of this process as the module docstring says; ``role`` ("server", "control", "pool")
    names the process for :func:`profile_if_asked`."""
    profile_if_asked(role)
    libc = _glibc()
    if libc is not None:
        libc.mallopt(M_MMAP_THRESHOLD, threshold)  # setting it also stops glibc adjusting it
        libc.mallopt(M_ARENA_MAX, arenas)
    import pyarrow as pa

    pa.set_memory_pool(pa.system_memory_pool())


def trim() -> None:
    """Give the free pages inside glibc's heaps back to the system (nothing elsewhere)."""
    libc = _glibc()
    if libc is not None:
        libc.malloc_trim(0)


class Trimmer:
    """A daemon thread that calls :func:`trim` every ``every_s`` seconds until :meth:`stop`."""

    def __init__(self, every_s: float = 5.0):
        self.every_s = every_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ctr-malloc-trim", daemon=True)

    def start(self) -> Trimmer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            trim()


PROFILE_ENV = "CTR_MEMORY_PROFILE"  # a folder: every process of `serve` writes its memory figures there
TRACE_ENV = "CTR_MEMORY_TRACE"  # "1": also trace Python's allocations (tracemalloc; slows every allocation)
PROFILE_EVERY_S = 60.0
PROFILE_FRAMES = 12
MALLINFO2 = ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")


def malloc_stats() -> dict[str, int] | None:
    """glibc's heap figures [bytes] over every arena (``mallinfo2``): ``uordblks`` in use, ``fordblks`` free
    inside the heaps, ``hblkhd`` in mmapped blocks; None elsewhere than glibc >= 2.33."""
    import ctypes

    libc = _glibc()
    if libc is None or not hasattr(libc, "mallinfo2"):
        return None

    class Info(ctypes.Structure):
        _fields_ = [(name, ctypes.c_size_t) for name in MALLINFO2]

    libc.mallinfo2.restype = Info
    info = libc.mallinfo2()
    return {name: int(getattr(info, name)) for name in MALLINFO2}


def status_rss(pid: int | str = "self") -> dict[str, int]:
    """A process's resident memory [bytes] as the kernel counts it (/proc/<pid>/status): ``RssAnon``,
    ``RssFile``, ``RssShmem``; empty when the process is gone or this is not Linux."""
    try:
        with open(f"/proc/{pid}/status") as f:
            return {a: int(b.split()[0]) * 1024 for a, b in (ln.split(":", 1) for ln in f) if a.startswith("Rss")}
    except OSError:
        return {}


def anon_by_mapping() -> dict[str, int]:
    """This process's anonymous resident memory [bytes] by mapping (/proc/self/smaps): ``anon_heap`` (glibc's
    main arena, ``[heap]``), ``anon_stack`` (the main thread's), ``anon_other`` (unnamed mappings: the other glibc
    arenas, mmapped blocks, Python's object arenas, thread stacks, JIT code) and ``anon_in_files`` (private
    copies of file pages); ``anon_maps``: how many unnamed mappings hold some."""
    out = {"anon_heap": 0, "anon_stack": 0, "anon_other": 0, "anon_in_files": 0, "anon_maps": 0}
    key = "anon_other"
    try:
        with open("/proc/self/smaps") as f:
            for line in f:
                head = line.split(maxsplit=6)
                if "-" in head[0] and len(head) >= 5 and ":" in head[3]:  # a mapping's first line
                    name = head[5].strip() if len(head) > 5 else ""
                    key = {"[heap]": "anon_heap", "[stack]": "anon_stack", "": "anon_other"}.get(
                        name, "anon_in_files" if name.startswith("/") else "anon_other"
                    )
                elif head[0] == "Anonymous:":
                    kb = int(head[1])
                    out[key] += kb * 1024
                    out["anon_maps"] += key == "anon_other" and kb > 0
    except OSError:
        pass
    return out


def profile_if_asked(role: str) -> threading.Event | None:
    """A diagnosis, never in normal use.  With ``CTR_MEMORY_PROFILE=<folder>`` in the environment, this process
    appends its resident memory and glibc's heap figures (:func:`malloc_stats`) to
    ``<folder>/<role>-<pid>.jsonl`` every minute; with ``CTR_MEMORY_TRACE=1`` as well, it traces Python's
    allocations and writes a tracemalloc snapshot, ``<folder>/<role>-<pid>-<k>.tracemalloc``, each minute.
    ``bench/memory_diff.py`` reads both.  Returns an Event that stops the profile when set (None: not asked)."""
    import json
    import os

    folder = os.environ.get(PROFILE_ENV)
    if not folder:
        return None
    import tracemalloc
    from pathlib import Path

    Path(folder).mkdir(parents=True, exist_ok=True)
    trace = os.environ.get(TRACE_ENV) == "1"
    if trace:
        tracemalloc.start(PROFILE_FRAMES)
    prefix = Path(folder) / f"{role}-{os.getpid()}"

    stop = threading.Event()

    def run() -> None:
        k = 0
        while not stop.wait(PROFILE_EVERY_S):
            k += 1
            line = {"minute": k, **status_rss(), **anon_by_mapping(), "py_blocks": sys.getallocatedblocks()}
            line.update(malloc_stats() or {})
            with open(f"{prefix}.jsonl", "a") as f:
                f.write(json.dumps(line) + "\n")
            if trace:
                tracemalloc.take_snapshot().dump(f"{prefix}-{k:03d}.tracemalloc")

    threading.Thread(target=run, name="ctr-memory-profile", daemon=True).start()
    return stop
