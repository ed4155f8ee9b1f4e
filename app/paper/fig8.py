"""Paper Fig. 8 (§3.2.1): σ_C along the torus on the Table 3 stiffness robot for α_C = 0 and ±300
(stability-unaware), and the ratio of the maximised to the minimised σ_C."""

from __future__ import annotations

import numpy as np

from ctr_core import presets
from ctr_core.trajectories import Torus

from .common import Run, pct, sim
from .plotting import plt, save, sigma_and_error

FIGURE = ("fig8_compliance_torus.png", "Fig. 8, σ_C along the torus for α_C = 0, ±300")
PAPER = {"fig8_ratio": 4.0, "fig8_error_mm": 1.0}
MODES = (("nominal", "off"), ("maximise", "max"), ("minimise", "min"))


def runs() -> list[Run]:
    ts, lim3, torus = presets.get("table3-stiffness"), presets.limits("table3"), Torus()
    return [
        Run(
            f"fig8_{name}",
            lambda p, d, mode=mode: sim(
                ts, torus, duration=d, stability_aware=False, compliance=mode, limits=lim3, progress=p
            ),
            10.0,
        )
        for name, mode in MODES
    ]


def numbers(R: dict) -> dict:
    f8 = {k: R[f"fig8_{k}"] for k, _ in MODES}
    ratio = f8["maximise"].log["sigma_c"] / f8["minimise"].log["sigma_c"]
    return {
        "fig8": {
            "final_sigma_c_mm_per_n": {k: v.summary["final_sigma_c_mm_per_n"] for k, v in f8.items()},
            "final_ratio_max_min": float(ratio[-1]),
            "max_ratio_max_min": float(np.max(ratio)),
            "mean_model_error_mm": {k: v.summary["mean_model_error_mm"] for k, v in f8.items()},
            "snaps": {k: v.summary["snaps"] for k, v in f8.items()},
            "min_stability": {k: v.summary["min_stability"] for k, v in f8.items()},
        }
    }


def plot(R: dict, path) -> str:
    runs_ = {k: R[f"fig8_{k}"] for k, _ in MODES}
    fig, ax = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    sigma_and_error(ax[0], ax[2], runs_, log_error=False)
    ratio = runs_["maximise"].log["sigma_c"] / runs_["minimise"].log["sigma_c"]
    ax[1].plot(runs_["maximise"].log["time"], ratio, color="k")
    ax[1].set_ylabel("σ_C max / σ_C min")
    ax[1].grid(alpha=0.3)
    return save(fig, path)


def rows(N: dict) -> list[str]:
    f8 = N["fig8"]
    fs = f8["final_sigma_c_mm_per_n"]
    return [
        f"| Fig. 8: σ_C at the end, nominal / max / min | {fs['nominal']:.1f} / {fs['maximise']:.1f} / "
        f"{fs['minimise']:.1f} mm/N | — | |",
        f"| Fig. 8: σ_C max/min ratio at the end (largest on the way) | {f8['final_ratio_max_min']:.2f} "
        f"({f8['max_ratio_max_min']:.2f}) | nearly 4 | {pct(f8['final_ratio_max_min'], PAPER['fig8_ratio'])} |",
        "| Fig. 8: mean tracking error nominal / max / min | "
        + " / ".join(f"{f8['mean_model_error_mm'][k]:.2f}" for k in ("nominal", "maximise", "minimise"))
        + " mm | ~1 mm, similar | |",
    ]


def notes(N: dict) -> list[str]:
    return [
        f"- **Fig. 8 ratio.** Ours is {N['fig8']['final_ratio_max_min']:.2f} at the end of the torus; the paper "
        "says 'nearly four'. The difference likely comes from details the paper does not print: the exact "
        "compliance model (we use the variational C_f of the same Kirchhoff-rod model with no smoothing), the "
        "joint limits, and how the minimisation handles being near its optimum."
    ]
