"""Compliance modes at reachable targets in both priorities (issue 24): does the tip stay on the target?

Table 3 robot (the live app's default), stability-aware (S* = 0) and unaware, at several reachable targets, the
live joint-limit rule: the target is reached from home with compliance off (APPROACH_S), then σ_C is maximised or
minimised for the rest of the run, as an operator (and the paper's §4.2) does it.  For each run: the tracking
error while tuning (mean, max, at the end), min S, σ_C when tuning starts and at the end, and the hold code at the
end (controller/priority.py).  "weighted" is eq 6 (the paper, what ``reproduce`` runs), "tracking" is tracking
first with σ_C tuned in its null space (the live default).

    ./scripts/run python bench/compliance_priority.py [--duration 40]
"""

from __future__ import annotations

import argparse

import numpy as np

from ctr_core import presets
from ctr_core.controller.priority import HOLD_NAMES
from ctr_core.simulate import simulate
from ctr_core.trajectories import Regulation

TARGETS_MM = ((18.0, 0.0, 55.0), (1.0, 1.0, 55.0), (10.0, -10.0, 50.0), (-15.0, 5.0, 60.0))
APPROACH_S = 5.0


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--preset", default="table3")
    args = ap.parse_args(argv)
    ts, lim = presets.get(args.preset), presets.limits(args.preset)
    print(
        f"{args.preset}, {args.duration:g} s: {APPROACH_S:g} s to the target, then tuning; errors while tuning (mm), "
        "σ_C in mm/N"
    )
    print(
        f"{'target mm':>17} {'aware':>5} {'mode':>4} {'priority':>8} | {'err mean':>8} {'err max':>8} {'err end':>8} "
        f"| {'min S':>6} | {'σ_C start':>9} {'σ_C end':>8} | end"
    )
    for tgt in TARGETS_MM:
        for aware in (True, False):
            for mode in ("max", "min"):
                for prio in ("weighted", "tracking"):
                    res = simulate(
                        ts, Regulation(tuple(v * 1e-3 for v in tgt), args.duration), stability_aware=aware,
                        compliance=lambda t, mode=mode: "off" if t < APPROACH_S else mode, limits=lim, priority=prio,
                    )  # fmt: skip
                    L = res.log
                    a = int(round(APPROACH_S / 0.005))
                    e = L["error_model"][a:] * 1e3
                    sc = L["sigma_c"] * 1e3
                    hold = HOLD_NAMES[int(L["compliance_hold"][-1])] if prio == "tracking" else "—"
                    print(
                        f"{str(tgt):>17} {aware!s:>5} {mode:>4} {prio:>8} | {np.mean(e):8.3f} {np.max(e):8.3f} "
                        f"{e[-1]:8.3f} | {np.min(L['stability']):6.3f} | {sc[min(a, len(sc) - 1)]:9.1f} "
                        f"{sc[-1]:8.1f} | {hold}; snaps {res.summary['snaps']}",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
