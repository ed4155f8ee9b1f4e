"""app/live/control/memory.py: the allocator settings and the trim give memory back (glibc only)."""

from __future__ import annotations

import ctypes
import os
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


def test_the_memory_figures_count_what_is_allocated(monkeypatch, tmp_path):
    """The profile's figures (bench/memory_diff.py reads them) move with memory made and freed: glibc's in-use
    bytes and the anonymous memory by a 64 MB block touched; the mappings add up to the anonymous RSS; each
    profile line carries every figure."""
    import json
    import time

    libc = ctypes.CDLL("libc.so.6")
    libc.malloc.restype = ctypes.c_void_p
    libc.free.argtypes = [ctypes.c_void_p]
    before, anon0 = memory.malloc_stats(), memory.anon_by_mapping()
    block = libc.malloc(64 * 2**20)
    ctypes.memset(block, 1, 64 * 2**20)
    during, anon1 = memory.malloc_stats(), memory.anon_by_mapping()
    libc.free(block)
    # from a mapping of its own or, after the test above freed 128 MB inside the heap, from that free space.  The
    # figures are the process's: its other threads' frees meanwhile are taken off (400 bytes in one CI run), so
    # the block is counted to within 1 MB of its 64 MB (a figure blind to it would move by kilobytes)
    made = (during["uordblks"] + during["hblkhd"]) - (before["uordblks"] + before["hblkhd"])
    assert made >= 63 * 2**20, made
    grown = sum(anon1[k] - anon0[k] for k in ("anon_heap", "anon_other"))
    assert grown >= 60 * 2**20, (anon0, anon1)
    rss_anon = memory.status_rss()["RssAnon"]
    parts = sum(v for k, v in memory.anon_by_mapping().items() if k != "anon_maps")
    assert abs(parts - rss_anon) < 0.1 * rss_anon  # the mappings add up to the process's anonymous RSS

    monkeypatch.setenv(memory.PROFILE_ENV, str(tmp_path))
    monkeypatch.setattr(memory, "PROFILE_EVERY_S", 0.05)
    stop = memory.profile_if_asked("test")
    lines = []
    try:
        for _ in range(100):
            files = list(tmp_path.glob("test-*.jsonl"))
            lines = files[0].read_text().splitlines() if files else []
            if len(lines) >= 2:
                break
            time.sleep(0.05)
    finally:
        stop.set()
    row = json.loads(lines[0])
    assert {"RssAnon", "anon_other", "uordblks", "fordblks", "py_blocks"} <= set(row)


def test_arrow_writes_the_log_and_its_exports_through_the_system_allocator(tmp_path):
    """A process that imports the app (as every process of `serve` does) writes its log's Parquet parts and the
    exports without Arrow's bundled mimalloc: that pool keeps what it frees (app/__init__.py).  Its counter of bytes
    ever held must stay 0; pyarrow.set_memory_pool alone left the Parquet writer on it (3.8 MB for one part)."""
    import subprocess
    import textwrap

    code = textwrap.dedent(
        f"""
        import app
        import pyarrow as pa
        from app.live.control import formats, log
        from app.live.control.session import Session

        log.PART_ROWS = 50
        s = Session("table3", {str(tmp_path)!r})
        for _ in range(160):
            s.step_once()
        s.log.flush()
        sizes = [len(formats.parquet_bytes(s.log)), len(formats.csv_bytes(s.log))]
        s.stop()
        parts = len(list(s.log.path.glob("part-*.parquet")))
        print(pa.mimalloc_memory_pool().max_memory(), pa.system_memory_pool().max_memory(), parts, *sizes)
        """
    )
    env = {k: v for k, v in os.environ.items() if k != "ARROW_DEFAULT_MEMORY_POOL"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    mimalloc, system, parts, *sizes = (int(x) for x in out.stdout.split()[-5:])
    assert parts >= 3 and min(sizes) > 0  # the parts were compacted to Parquet and both exports written
    assert system > 0  # Arrow did allocate, from the system pool
    assert mimalloc == 0, f"Arrow allocated {mimalloc} bytes from mimalloc"
