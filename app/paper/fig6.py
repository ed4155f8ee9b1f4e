"""Paper Fig. 6: φ_s of eq 24 — the share of the joint rates that the stability objective commands — for the
rotational and translational joints along Fig. 4b's aware torus."""

from __future__ import annotations

import numpy as np

from .common import Run
from .plotting import plt, save

FIGURE = ("fig6_phi_s.png", "Fig. 6, φ_s for the rotational and translational joints")


def runs() -> list[Run]:
    return []  # uses fig4's aware run


def numbers(R: dict) -> dict:
    L = R["fig4b_aware"].log
    low = L["stability"] < 1.0
    return {
        "fig6": {
            "max_phi_rotation": float(np.max(L["phi_rotation"])),
            "max_phi_translation": float(np.max(L["phi_translation"])),
            "mean_phi_rotation_S_below_1": float(np.mean(L["phi_rotation"][low])),
            "mean_phi_rotation_S_above_1": float(np.mean(L["phi_rotation"][~low])),
            "mean_phi_translation_S_below_1": float(np.mean(L["phi_translation"][low])),
            "mean_phi_translation_S_above_1": float(np.mean(L["phi_translation"][~low])),
        }
    }


def plot(R: dict, path) -> str:
    L = R["fig4b_aware"].log
    t = L["time"]
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for a, key, name in ((ax[0], "phi_rotation", "φ_s,ψL"), (ax[1], "phi_translation", "φ_s,r")):
        a.plot(t, L[key], color="tab:purple", label=name)
        a.set_ylabel(name)
        a.set_ylim(-0.02, 1.02)
        b = a.twinx()
        b.plot(t, L["stability"], color="tab:green", lw=0.8, label="S")
        b.set_ylim(0.0, 1.5)
        b.set_ylabel("S (green, axis cut at 1.5)")
        a.grid(alpha=0.3)
    ax[1].set_xlabel("time [s]")
    return save(fig, path)


def rows(N: dict) -> list[str]:
    f = N["fig6"]
    return [
        f"| Fig. 6: φ_s,ψL max; mean while S < 1 vs S ≥ 1 | {f['max_phi_rotation']:.2f}; "
        f"{f['mean_phi_rotation_S_below_1']:.2f} vs {f['mean_phi_rotation_S_above_1']:.3f} | "
        "prominent when S is low | |",
        f"| Fig. 6: φ_s,r max; mean while S < 1 vs S ≥ 1 | {f['max_phi_translation']:.2f}; "
        f"{f['mean_phi_translation_S_below_1']:.2f} vs {f['mean_phi_translation_S_above_1']:.3f} | "
        "short bursts when S is low | |",
    ]


def notes(N: dict) -> list[str]:
    return []
