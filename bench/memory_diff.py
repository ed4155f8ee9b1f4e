"""Where a process of ``serve`` grew: its memory figures, and its Python allocations by site.

    CTR_MEMORY_PROFILE=/tmp/prof python bench/soak.py --minutes 8 --browsers 1
    CTR_MEMORY_PROFILE=/tmp/prof CTR_MEMORY_TRACE=1 python bench/soak.py ...   # with tracemalloc (slow)
    python bench/memory_diff.py /tmp/prof [--role server] [--top 15]

Every process of ``serve`` writes its figures there each minute (app/live/control/memory.py: profile_if_asked).
For each process (role and pid) this prints, from its second minute (start-up done) to its last, the slope of
its anonymous resident memory and of glibc's heap: in use (``uordblks``: live native and Python blocks), free
inside the heaps (``fordblks``: fragmentation) and mmapped (``hblkhd``).  With tracing, the growth of Python's
heap by allocation site (the innermost frame in this project, with the innermost frame of all), largest first.
"""

from __future__ import annotations

import argparse
import json
import re
import tracemalloc
from collections import defaultdict
from pathlib import Path

OURS = ("/app/", "/ctr_core/")


def site(tb: tracemalloc.Traceback) -> str:
    """The innermost frame of ours in ``tb`` with the innermost frame of all, as one line."""
    frames = list(tb)  # tracemalloc keeps the most recent frame last
    inner = frames[-1]
    ours = next((f for f in reversed(frames) if any(o in f.filename for o in OURS)), None)
    where = f"{Path(inner.filename).name}:{inner.lineno}"
    if ours is not None and ours is not inner:
        where = f"{Path(ours.filename).name}:{ours.lineno} -> {where}"
    return where


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folder")
    ap.add_argument("--role", default=None)
    ap.add_argument("--top", type=int, default=15)
    args = ap.parse_args(argv)
    for p in sorted(Path(args.folder).glob("*.jsonl")):
        if args.role is not None and not p.name.startswith(args.role + "-"):
            continue
        rows = [json.loads(line) for line in p.read_text().splitlines()][1:]
        if len(rows) < 2:
            print(f"{p.stem}: {len(rows)} minute(s) after start-up, too few")
            continue
        span = rows[-1]["minute"] - rows[0]["minute"]
        parts = []
        for key, label in (
            ("RssAnon", "anon RSS"),
            ("anon_heap", "[heap]"),
            ("anon_other", "unnamed"),
            ("uordblks", "glibc in use"),
            ("fordblks", "glibc free"),
            ("hblkhd", "glibc mmapped"),
        ):
            if key in rows[0] and key in rows[-1]:
                d = (rows[-1][key] - rows[0][key]) / 2**20
                parts.append(f"{label} {rows[-1][key] / 2**20:.1f} MB ({d / span:+.2f} MB/min)")
        if "py_blocks" in rows[0]:
            parts.append(
                f"Python blocks {rows[-1]['py_blocks']} ({(rows[-1]['py_blocks'] - rows[0]['py_blocks']) / span:+.0f}/min)"
            )
        print(f"{p.stem}: " + ", ".join(parts))
    runs: dict[str, list[Path]] = defaultdict(list)
    for p in sorted(Path(args.folder).glob("*.tracemalloc")):
        m = re.match(r"(.+)-(\d+)-(\d+)\.tracemalloc$", p.name)
        if m and (args.role is None or m.group(1) == args.role):
            runs[f"{m.group(1)}-{m.group(2)}"].append(p)
    for name, files in sorted(runs.items()):
        if len(files) < 3:
            print(f"{name}: {len(files)} snapshot(s), too few")
            continue
        a, b = tracemalloc.Snapshot.load(str(files[1])), tracemalloc.Snapshot.load(str(files[-1]))
        minutes = len(files) - 2
        grew: dict[str, list[int]] = defaultdict(lambda: [0, 0])
        for st in b.compare_to(a, "traceback"):
            g = grew[site(st.traceback)]
            g[0] += st.size_diff
            g[1] += st.count_diff
        total = sum(st.size for st in b.statistics("filename")) - sum(st.size for st in a.statistics("filename"))
        print(f"{name}: traced heap {total / 2**20:+.2f} MB over {minutes} min ({total / 2**20 / minutes:+.2f} MB/min)")
        for where, (size, count) in sorted(grew.items(), key=lambda kv: -kv[1][0])[: args.top]:
            print(f"  {size / 2**10:+9.1f} kB {count:+8d} blocks  {where}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
