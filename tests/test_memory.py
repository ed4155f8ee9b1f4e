"""app/live/control/memory.py: the allocator settings and the trim give memory back (glibc only)."""

from __future__ import annotations

import ctypes
import sys

import pytest

from app.live.control import memory

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator")


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


def test_the_trim_gives_back_freed_blocks_held_inside_the_heap():
    """128 MB of 64 kB blocks (below the mmap threshold: from the heap), all freed but the last, which pins the
    heap's top so that free() alone cannot shrink it: the holes stay resident until trim() gives them back."""
    libc = ctypes.CDLL("libc.so.6")
    libc.malloc.restype = ctypes.c_void_p
    libc.free.argtypes = [ctypes.c_void_p]
    memory.settle_allocators("test")
    before = rss_mb()
    blocks = [libc.malloc(64 * 1024) for _ in range(2048)]
    for b in blocks:
        ctypes.memset(b, 1, 64 * 1024)
    for b in blocks[:-1]:
        libc.free(b)
    held = rss_mb()
    memory.trim()
    after = rss_mb()
    libc.free(blocks[-1])
    assert held - before > 100  # the freed blocks are still resident
    assert held - after > 100, (before, held, after)  # and the trim gave them back


def test_the_trimmer_thread_stops():
    t = memory.Trimmer(every_s=0.01).start()
    t.stop()
    t._thread.join(2.0)
    assert not t._thread.is_alive()
