"""Paper Fig. 4 (§3.1.3): the torus of eq 21, (a) stability-unaware — the robot snaps — and (b) stability-aware;
and holding the torus's first point (§3.1, the < 0.01 mm regulation claim)."""

from __future__ import annotations

import numpy as np

from ctr_core import presets
from ctr_core.trajectories import Regulation, Torus

from .common import MM, Run, first_below, sim
from .plotting import plt, save, snap_lines

FIGURE = ("fig4_stability_and_error.png", "Fig. 4 (a) unaware, (b) aware")
PAPER = {"fig4a_snaps": 2, "fig4b_error_mm": 1.0, "regulation_error_mm": 0.01}


def runs() -> list[Run]:
    t3, lim3, torus = presets.get("table3"), presets.limits("table3"), Torus()
    return [
        Run(
            "fig4a_unaware",
            lambda p, d: sim(t3, torus, duration=d, stability_aware=False, limits=lim3, progress=p),
            10.0,
        ),
        Run(
            "fig4b_aware", lambda p, d: sim(t3, torus, duration=d, stability_aware=True, limits=lim3, progress=p), 10.0
        ),
        Run(
            "regulation_aware",
            lambda p, d: sim(t3, Regulation(tuple(torus(0.0)), 3.0), duration=d, limits=lim3, progress=p),
            3.0,
        ),
    ]


def numbers(R: dict) -> dict:
    un, aw, reg = R["fig4a_unaware"].summary, R["fig4b_aware"].summary, R["regulation_aware"]
    out = {
        "fig4a": {
            k: un[k]
            for k in (
                "snaps",
                "snap_times_s",
                "snap_tip_jumps_mm",
                "min_stability",
                "mean_model_error_mm",
                "max_model_error_mm",
                "mean_physical_error_mm",
                "max_physical_error_mm",
                "wall_time_s",
            )
        }
    }
    if un["snaps"]:
        L = R["fig4a_unaware"].log
        before = L["time"] < un["snap_times_s"][0]
        out["fig4a"]["max_physical_error_before_first_snap_mm"] = float(np.max(L["error_physical"][before]) * MM)
    out["fig4b"] = {
        k: aw[k]
        for k in (
            "snaps",
            "min_stability",
            "approach_time_s",
            "mean_model_error_mm",
            "max_model_error_mm",
            "mean_physical_error_mm",
            "w_s_capped_steps",
            "wall_time_s",
        )
    }
    out["regulation"] = {
        "point_mm": (np.asarray(reg.log["target"][0]) * MM).tolist(),
        "final_error_mm": reg.summary["final_model_error_mm"],
        "time_below_0.01mm_s": first_below(reg, 1e-5),
    }
    return out


def plot(R: dict, path) -> str:
    fig, ax = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
    for col, (res, name) in enumerate(
        ((R["fig4a_unaware"], "(a) stability-unaware"), (R["fig4b_aware"], "(b) stability-aware"))
    ):
        L = res.log
        t = L["time"]
        ax[0, col].plot(t, L["stability"], label="model S")
        ax[0, col].axhline(0, color="k", lw=0.6)
        ax[0, col].set_title(f"{name}: {len(res.snaps)} snap(s)")
        ax[0, col].set_ylabel("S")
        ax[1, col].plot(t, L["error_model"] * MM, label="model error")
        ax[1, col].plot(t, L["error_physical"] * MM, "--", label="physical error")
        ax[1, col].set_ylabel("tip error [mm]")
        ax[1, col].set_xlabel("time [s]")
        ax[1, col].legend(fontsize=8)
        for a in ax[:, col]:
            snap_lines(a, res)
            a.grid(alpha=0.3)
    return save(fig, path)


def rows(N: dict) -> list[str]:
    a, b, reg = N["fig4a"], N["fig4b"], N["regulation"]
    return [
        f"| Fig. 4a unaware: snaps along the torus | {a['snaps']} (t = "
        f"{', '.join(f'{t:.3f}' for t in a['snap_times_s'])} s) | {PAPER['fig4a_snaps']} | count depends on the "
        "landing rule |",
        f"| Fig. 4a unaware: min S (model) | {a['min_stability']:.3f} | < 0 | |",
        f"| Fig. 4a unaware: mean / max model error | {a['mean_model_error_mm']:.2f} / "
        f"{a['max_model_error_mm']:.2f} mm | small | the controller thinks it tracks |",
        f"| Fig. 4a unaware: mean / max physical error | {a['mean_physical_error_mm']:.1f} / "
        f"{a['max_physical_error_mm']:.1f} mm | jumps at the snap | tracking is lost |",
        f"| Fig. 4b aware (S* = 0): snaps | {b['snaps']} | 0 | |",
        f"| Fig. 4b aware: min S | {b['min_stability']:.3f} | ≥ 0 | W_S cap reached in {b['w_s_capped_steps']} steps |",
        f"| Fig. 4b aware: mean / max tracking error | {b['mean_model_error_mm']:.2f} / "
        f"{b['max_model_error_mm']:.2f} mm | ~1 mm | after the {b['approach_time_s']:.2f} s approach from home |",
        f"| Holding a point ({', '.join(f'{v:.0f}' for v in reg['point_mm'])} mm), error after 3 s | "
        f"{reg['final_error_mm']:.2e} mm (< 0.01 mm from t = {reg['time_below_0.01mm_s']} s) | < 0.01 mm | |",
    ]


def notes(N: dict) -> list[str]:
    a = N["fig4a"]
    return [
        f"- **Snap count (Fig. 4a).** We see {a['snaps']} snap(s); the paper reports 2. The first snap happens "
        "when the model's S first crosses 0, as in the paper. Where the robot lands is a modelling choice the "
        "paper leaves open: it used `fsolve` from an unstated start. Our rule takes the nearest stable "
        "equilibrium ahead of the fold. A snap that lands on a barely stable branch can snap again soon after, "
        "so the count depends on this rule."
    ]
