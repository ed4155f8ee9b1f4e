"""Paper Fig. 7: the aware torus with stability thresholds S* = 0, 0.1, 0.2, 0.3 (S* = 0 is Fig. 4b's run)."""

from __future__ import annotations

from ctr_core import presets
from ctr_core.controller import Gains
from ctr_core.trajectories import Torus

from .common import MM, Run, sim
from .plotting import plt, save

FIGURE = ("fig7_thresholds.png", "Fig. 7, S* = 0, 0.1, 0.2, 0.3")
THRESHOLDS = (0.0, 0.1, 0.2, 0.3)


def runs() -> list[Run]:
    t3, lim3, torus = presets.get("table3"), presets.limits("table3"), Torus()
    return [
        Run(
            f"fig7_threshold_{thr:g}",
            lambda p, d, thr=thr: sim(t3, torus, duration=d, gains=Gains(threshold=thr), limits=lim3, progress=p),
            10.0,
        )
        for thr in THRESHOLDS[1:]
    ]


def _runs_by_threshold(R: dict) -> dict:
    return {thr: R["fig4b_aware"] if thr == 0.0 else R[f"fig7_threshold_{thr:g}"] for thr in THRESHOLDS}


def numbers(R: dict) -> dict:
    out = {}
    for thr, res in _runs_by_threshold(R).items():
        s = res.summary
        out[f"{thr:g}"] = {
            "min_stability": s["min_stability"],
            "holds": bool(s["min_stability"] >= thr),
            "approach_time_s": s["approach_time_s"],
            "mean_model_error_mm": s["mean_model_error_mm"],
            "snaps": s["snaps"],
        }
    return {"fig7": out}


def plot(R: dict, path) -> str:
    fig, ax = plt.subplots(3, 1, figsize=(8, 9))
    for thr, res in _runs_by_threshold(R).items():
        L = res.log
        ax[0].plot(L["time"], L["stability"], label=f"S* = {thr:g}")
        ax[1].plot(L["time"], L["error_model"] * MM, label=f"S* = {thr:g}")
        sel = L["time"] <= 0.3
        ax[2].plot(L["time"][sel], L["error_model"][sel] * MM, label=f"S* = {thr:g}")
    ax[0].set_ylabel("S")
    ax[1].set_ylabel("tip error [mm]")
    ax[2].set_ylabel("tip error [mm]")
    ax[2].set_title("first 0.3 s", fontsize=9)
    ax[2].set_xlabel("time [s]")
    for a in ax:
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    return save(fig, path)


def rows(N: dict) -> list[str]:
    return [
        f"| Fig. 7 S* = {thr}: min S; holds | {v['min_stability']:.3f}; "
        f"{'yes' if v['holds'] else 'NO'} | holds | approach {v['approach_time_s']:.3f} s, mean error "
        f"{v['mean_model_error_mm']:.2f} mm |"
        for thr, v in N["fig7"].items()
    ]


def notes(N: dict) -> list[str]:
    return []
