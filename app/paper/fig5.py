"""Paper Fig. 5: Gilbert's S over the relative tip angles (θ_2, θ_3) at each snap's exposed lengths, with the
robot's trail and the configurations before and after the snap (from Fig. 4a's unaware run)."""

from __future__ import annotations

import numpy as np

from ctr_core import presets
from ctr_core.maps import relative_angle_map, wrap

from .common import MM, Run
from .plotting import plt, save

FIGURE = (
    "fig5_stability_map.png",
    "Fig. 5, the S map over relative tip angles at each snap's r, with before/after points",
)
RESOLUTION = 121
MAX_MAPS = 2


def runs() -> list[Run]:
    return []  # uses fig4's unaware run


_computed: tuple = (None, [])  # (the unaware run the maps were computed for, the maps): numbers and plot share them


def _maps(R: dict) -> list:
    """The S map at each of the first MAX_MAPS snaps' r, with its SnapEvent (computed once per run)."""
    global _computed
    run = R["fig4a_unaware"]
    if _computed[0] is not run:  # the run itself is held, not its id (a freed object's id can be reused)
        t3 = presets.get("table3")
        maps = [(relative_angle_map(t3, ev.q_before[3:], resolution=RESOLUTION), ev) for ev in run.snaps[:MAX_MAPS]]
        _computed = (run, maps)
    return _computed[1]


def numbers(R: dict) -> dict:
    info = []
    for m, ev in _maps(R):
        b, a = ev.relative_angles()
        info.append(
            {
                "time_s": ev.time,
                "r_mm": (ev.q_before[3:] * MM).tolist(),
                "before_deg": np.degrees(b).tolist(),
                "after_deg": np.degrees(a).tolist(),
                "stability_after": ev.stability_after,
                "tip_jump_mm": ev.tip_jump * MM,
                "stable_fraction_of_map": float(m.stable.mean()),
            }
        )
    return {"fig5": info}


def plot(R: dict, path) -> str:
    maps = _maps(R)
    unaware = R["fig4a_unaware"]
    k = max(len(maps), 1)
    fig, axes = plt.subplots(1, k, figsize=(5.2 * k, 4.6), squeeze=False)
    L = unaware.log
    n = L["alpha"].shape[1]
    for ax, (m, ev) in zip(axes[0], maps):
        ext = np.degrees([m.theta3[0], m.theta3[-1], m.theta2[0], m.theta2[-1]])
        im = ax.imshow(np.clip(m.stability, 0, 1), origin="lower", extent=ext, aspect="auto", cmap="viridis")
        ax.contour(np.degrees(m.theta3), np.degrees(m.theta2), m.stability, levels=[0.0], colors="red", linewidths=1.2)
        sel = (L["time"] > ev.time - 0.3) & (L["time"] < ev.time)
        th = np.degrees(wrap(L["q_physical"][sel, 1:n] - L["q_physical"][sel, :1]))
        ax.plot(th[:, 1], th[:, 0], ".", ms=1.5, color="white", label="robot trail (0.3 s)")
        b, a = (np.degrees(x) for x in ev.relative_angles())
        ax.plot(b[1], b[0], "o", color="orange", mec="k", label="before snap")
        ax.plot(a[1], a[0], "o", color="magenta", mec="k", label="after snap")
        ax.set_xlabel("θ3 [deg]")
        ax.set_ylabel("θ2 [deg]")
        ax.set_title(f"snap at t = {ev.time:.3f} s, r = {np.round(m.r * MM, 1).tolist()} mm", fontsize=9)
        ax.legend(fontsize=7, loc="lower left")
        fig.colorbar(im, ax=ax, label="S (truncated to [0, 1])")
    return save(fig, path)


def rows(N: dict) -> list[str]:
    return []


def notes(N: dict) -> list[str]:
    return []
