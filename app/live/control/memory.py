"""Allocators that give memory back: every process of `serve` (server, control loop, work pool) calls
:func:`settle_allocators` first.

- glibc serves every allocation above 128 kB from its own mmap, returned to the system when freed.  By default
  glibc raises that threshold after the first large free, and the exports' pieces (MBs, made and freed every
  export) then fragment the heap: a 10-minute soak grew 44 MB a minute.
- at most two glibc arenas: each thread that allocates under contention otherwise gets an arena of its own
  (up to 8 per core), each fragmenting on its own; the server has some 13 threads.
- pyarrow allocates from the system allocator (so the two settings above apply to it), not from its bundled
  mimalloc, which kept every export's buffers: a whole-session export's peak grows with the session.

- :class:`Trimmer`: every few seconds, glibc gives back the free pages inside its heaps (``malloc_trim``).
  Freed small and medium blocks (an export's pieces, a reconnecting tab's messages) otherwise stay in the heap
  as holes that the next allocations do not fill: with exports and preset switches the server's heap held 15 MB
  free after 3 minutes and its RSS grew 9 MB a minute.  The server trims; the control process
  does not (a trim holds the allocator's lock for milliseconds, and the loop allocates).

Measured with `bench/soak.py` (the README's Benchmarks section).  Elsewhere than glibc: nothing changes.
"""

from __future__ import annotations

import functools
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


def settle_allocators(threshold: int = 128 * 1024, arenas: int = 2) -> None:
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
