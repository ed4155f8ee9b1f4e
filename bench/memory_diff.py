"""Where a process's Python memory grew: compare two tracemalloc snapshots of ``serve``.

    CTR_MEMORY_PROFILE=/tmp/prof python bench/soak.py --minutes 8 --browsers 1
    python bench/memory_diff.py /tmp/prof [--role server] [--top 15]

Every process of ``serve`` writes a snapshot a minute there (app/live/control/memory.py: profile_if_asked).  For
each process (role and pid) this prints the growth from its second snapshot (start-up done) to its last, by
allocation site (the innermost frames in this project, or the innermost frame where none is), largest first.
Growth that tracemalloc does not see (native: numba, pyarrow, glibc's free pages) is the RSS slope minus this.
"""

from __future__ import annotations

import argparse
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
