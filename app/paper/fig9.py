"""Paper Fig. 9 (§3.2.2): regulation at (1, 1, 55) mm on the stiffness robot with α_C switching sign every 10 s
(maximise, minimise, …)."""

from __future__ import annotations

import numpy as np

from ctr_core import presets
from ctr_core.trajectories import Regulation

from .common import MM, Run, at, sim
from .plotting import plt, save

FIGURE = ("fig9_compliance_switching.png", "Fig. 9, regulation at (1, 1, 55) mm with α_C switching every 10 s")
PAPER = {"fig9_error_mm": 0.1}
POINT = (1e-3, 1e-3, 55e-3)
DURATION = 40.0


def schedule(t: float) -> str:
    """α_C > 0 (maximise) for 0–10 s, < 0 for 10–20 s, and so on (paper §3.2.2)."""
    return "max" if int(t // 10.0) % 2 == 0 else "min"


def runs() -> list[Run]:
    ts, lim3 = presets.get("table3-stiffness"), presets.limits("table3")
    return [
        Run(
            "fig9_switching",
            lambda p, d: sim(
                ts,
                Regulation(POINT, DURATION),
                duration=d,
                stability_aware=False,
                compliance=schedule,
                limits=lim3,
                progress=p,
            ),
            DURATION,
        )
    ]


def numbers(R: dict) -> dict:
    f9 = R["fig9_switching"]
    L9 = f9.log
    phases = []
    for i in range(4):
        t_end = 10.0 * (i + 1) - f9.config["dt_s"]
        phases.append(
            {
                "phase": f"{10 * i}-{10 * (i + 1)} s",
                "goal": schedule(10.0 * i + 1),
                "sigma_c_end_mm_per_n": float(at(f9, t_end, "sigma_c") * MM),
                "r_end_mm": (np.asarray(at(f9, t_end, "q_model"))[3:] * MM).tolist(),
            }
        )
    after = L9["time"] >= 0.5
    above = np.flatnonzero(L9["error_model"] >= 1e-4)
    settle = (
        float(L9["time"][above[-1] + 1])
        if above.size and above[-1] + 1 < len(L9["time"])
        else (0.0 if not above.size else None)
    )
    err_after = L9["error_model"][after]
    return {
        "fig9": {
            "phases": phases,
            "max_error_after_0.5s_mm": float(np.max(err_after) * MM) if err_after.size else None,
            "mean_error_after_0.5s_mm": float(np.mean(err_after) * MM) if err_after.size else None,
            "stays_below_0.1mm_from_s": settle,
            "snaps": f9.summary["snaps"],
            "min_stability": f9.summary["min_stability"],
        }
    }


def plot(R: dict, path) -> str:
    L = R["fig9_switching"].log
    t = L["time"]
    n = L["alpha"].shape[1]
    fig, ax = plt.subplots(5, 1, figsize=(8, 11), sharex=True)
    ax[0].plot(t, L["alpha_c"])
    ax[0].set_ylabel("α_C")
    for i in range(n):
        ax[1].plot(t, np.degrees(L["q_model"][:, i]), label=f"ψ{i + 1}L")
        ax[2].plot(t, L["q_model"][:, n + i] * MM, label=f"r{i + 1}")
    ax[1].set_ylabel("tip angle [deg]")
    ax[2].set_ylabel("r [mm]")
    ax[1].legend(fontsize=8)
    ax[2].legend(fontsize=8)
    ax[3].plot(t, L["sigma_c"] * MM)
    ax[3].set_ylabel("σ_C [mm/N]")
    ax[4].semilogy(t, np.maximum(L["error_model"] * MM, 1e-6))
    ax[4].set_ylabel("tip error [mm]")
    ax[4].set_xlabel("time [s]")
    for a in ax:
        a.grid(alpha=0.3)
    return save(fig, path)


def rows(N: dict) -> list[str]:
    f9 = N["fig9"]
    out = [
        f"| Fig. 9 {ph['phase']} ({ph['goal']}imise): σ_C at the end; r | {ph['sigma_c_end_mm_per_n']:.1f} mm/N; "
        f"{', '.join(f'{v:.1f}' for v in ph['r_end_mm'])} mm | switches clearly; r_3 → 0 when maximising | |"
        for ph in f9["phases"]
    ]
    out.append(
        f"| Fig. 9: regulation error after 0.5 s, max (mean); stays < 0.1 mm from | "
        f"{f9['max_error_after_0.5s_mm']:.3f} ({f9['mean_error_after_0.5s_mm']:.3f}) mm; "
        f"t = {f9['stays_below_0.1mm_from_s']} s | < 0.1 mm from 0.5 s on | |"
    )
    return out


def notes(N: dict) -> list[str]:
    return []
