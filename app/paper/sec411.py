"""Paper §4.1.1, simulated: the hardware torus on the Table 4 robot with S* = 0.5, run as the paper ran it.

"From the home configuration, the robot was commanded to the first point of the trajectory (x = 40 mm, y = 0 mm,
z = 110 mm) using the instability avoidance control law ... Once the robot tip reached the first point in the
trajectory, it stopped for 10 seconds before following the trajectory", the helix of eq 21 with R = 28 mm,
r = 12 mm, N_T = 2, z_off = 110 mm over 50 s, with and without instability avoidance.  The paper then says "a
simulation of this experiment reveals that the stability measure goes below zero twice when not using instability
avoidance, but only one snap occurred during the experimental trials".

Here: a stability-aware regulation to the first point; from the step 10 s after the tip first came within
REACHED_M of it, the torus unaware and aware (both model and physical robot start there).  The physical robot snaps
when the model says it must (ctr_core/plant.py).  The travel is the one inferred from §4.2 (sec42.py).  A third
run takes the unaware torus from home, without the approach, to show that the procedure matters.
"""

from __future__ import annotations

import numpy as np

from ctr_core import presets
from ctr_core.controller import Gains
from ctr_core.trajectories import Regulation, Torus

from .common import DT, MM, Run, pct, sim
from .plotting import plt, save, snap_lines
from .sec42 import _limits, inferred_travel

FIGURE = ("sec411_hardware_torus.png", "§4.1.1 the hardware torus simulated: S and the physical error, unaware/aware")
PAPER = {  # hardware, 3 trials each (mean ± sd over all data); the simulation claim of its last paragraph
    "unaware_error_mm": (13.84, 10.95),
    "aware_error_mm": (4.18, 1.98),
    "simulated_below_zero": 2,
    "hardware_snaps": 1,
}
THRESHOLD = 0.5  # S*: "We performed these experiments with a stability threshold S* of 0.5"
FIRST_POINT = (40e-3, 0.0, 110e-3)
TORUS = Torus(major_radius=28e-3, minor_radius=12e-3, turns=2.0, z_offset=110e-3, duration=50.0)
APPROACH_S = 15.0  # long enough to reach the first point (under 1 s) and hold it for 10 s
HOLD_S = 10.0
REACHED_M = 0.5e-3  # the tip "reached the first point": within 0.5 mm


def _gains() -> Gains:
    return Gains(threshold=THRESHOLD)


def start(R: dict) -> np.ndarray:
    """q (2N,) 10 s after the approach first brought the tip within REACHED_M of the first point (the approach's
    last row if it is shorter, as in shortened test runs)."""
    L = R["sec411_approach"].log
    idx = np.flatnonzero(L["error_model"] < REACHED_M)
    k = len(L["time"]) - 1 if not idx.size else min(int(idx[0] + round(HOLD_S / DT)), len(L["time"]) - 1)
    return np.asarray(L["q_model"][k], float)


def _run(aware: bool, from_home: bool = False):
    t4 = presets.get("table4")

    def make(p, d, R):
        return sim(
            t4, TORUS, duration=d, stability_aware=aware, gains=_gains(), limits=_limits(inferred_travel(R)[0]),
            q0=None if from_home else start(R), progress=p,
        )  # fmt: skip

    return make


def runs() -> list[Run]:
    t4 = presets.get("table4")

    def approach(p, d, R):
        lim = _limits(inferred_travel(R)[0])
        return sim(
            t4, Regulation(FIRST_POINT, APPROACH_S), duration=d, stability_aware=True, gains=_gains(), limits=lim,
            progress=p,
        )  # fmt: skip

    return [
        Run("sec411_approach", approach, APPROACH_S, after=True),
        Run("sec411_unaware", _run(False), TORUS.duration, after=True),
        Run("sec411_aware", _run(True), TORUS.duration, after=True),
        Run("sec411_unaware_from_home", _run(False, from_home=True), TORUS.duration, after=True),
    ]


def episodes(S: np.ndarray, dt: float) -> list[float]:
    """Start times [s] of the episodes with S < 0."""
    neg = np.asarray(S) < 0
    starts = np.flatnonzero(neg & ~np.r_[False, neg[:-1]])
    return [float(k * dt) for k in starts]


def _numbers_of(res) -> dict:
    L = res.log
    ep = L["error_physical"] * MM
    return {
        "snaps": res.summary["snaps"],
        "snap_times_s": res.summary["snap_times_s"],
        "stability_below_zero_episodes": len(episodes(L["stability"], DT)),
        "stability_below_zero_starts_s": episodes(L["stability"], DT),
        "physical_stability_below_zero_episodes": len(episodes(L["stability_physical"], DT)),
        "min_stability": float(np.min(L["stability"])),
        "mean_physical_error_mm": float(np.mean(ep)),
        "sd_physical_error_mm": float(np.std(ep)),
        "mean_model_error_mm": float(np.mean(L["error_model"] * MM)),
    }


def numbers(R: dict) -> dict:
    a = R["sec411_approach"].log
    idx = np.flatnonzero(a["error_model"] < REACHED_M)
    return {
        "sec411": {
            "threshold": THRESHOLD,
            "travel_mm": inferred_travel(R)[0],
            "approach_reached_s": float(idx[0] * DT) if idx.size else None,
            "approach_snaps": R["sec411_approach"].summary["snaps"],
            "start_q": start(R).tolist(),
            "unaware": _numbers_of(R["sec411_unaware"]),
            "aware": _numbers_of(R["sec411_aware"]),
            "unaware_from_home": _numbers_of(R["sec411_unaware_from_home"]),
        }
    }


def plot(R: dict, path) -> str:
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for key, label, colour in (("sec411_unaware", "unaware", "#e6550d"), ("sec411_aware", "aware", "#3182bd")):
        res = R[key]
        ax[0].plot(res.log["time"], res.log["stability"], color=colour, label=f"{label}: S of the model")
        ax[1].plot(res.log["time"], res.log["error_physical"] * MM, color=colour, label=f"{label}: physical error")
        snap_lines(ax[0], res)
        snap_lines(ax[1], res)
    ax[0].axhline(0.0, color="k", lw=0.8)
    ax[0].axhline(THRESHOLD, color="k", ls="--", lw=0.8, label="S* = 0.5")
    ax[0].set_ylabel("S")
    ax[1].set_ylabel("‖target − physical tip‖ [mm]")
    ax[1].set_xlabel("time on the torus [s] (dotted red: snaps)")
    ax[0].set_title("§4.1.1 Table 4 robot, R 28, r 12 mm, N_T 2, z_off 110 mm, 50 s, after the aware approach")
    for a in ax:
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    return save(fig, path)


def rows(N: dict) -> list[str]:
    s = N["sec411"]
    un, aw, home = s["unaware"], s["aware"], s["unaware_from_home"]
    m, sd = PAPER["unaware_error_mm"]
    am, asd = PAPER["aware_error_mm"]
    return [
        f"| §4.1.1 simulated, unaware: episodes of S < 0 / snaps | {un['stability_below_zero_episodes']} / "
        f"{un['snaps']} | 2 in the paper's simulation / 1 snap on hardware | the physical robot's own S goes below "
        f"zero {un['physical_stability_below_zero_episodes']} times (see the note) |",
        f"| §4.1.1 simulated, unaware: physical tip error | {un['mean_physical_error_mm']:.1f} ± "
        f"{un['sd_physical_error_mm']:.1f} mm | {m} ± {sd} mm (hardware) | {pct(un['mean_physical_error_mm'], m)}; "
        "ours has no model error, the snap makes it |",
        f"| §4.1.1 simulated, aware: snaps / min S / physical error | {aw['snaps']} / {aw['min_stability']:.3f} / "
        f"{aw['mean_physical_error_mm']:.2f} ± {aw['sd_physical_error_mm']:.2f} mm | 0 snaps / — / {am} ± {asd} mm "
        "(hardware) | the hardware error is the model's own error (friction, clearances); ours is tracking only |",
        f"| §4.1.1 simulated, unaware from home without the approach: snaps | {home['snaps']} | — | the procedure "
        "matters: the approach puts the robot on the torus in the aware branch |",
    ]


def notes(N: dict) -> list[str]:
    s = N["sec411"]
    un = s["unaware"]
    starts = ", ".join(f"{t:.2f}" for t in un["stability_below_zero_starts_s"])
    off = ""
    if un["snaps"] and len(un["stability_below_zero_starts_s"]) > un["snaps"]:
        later = [t for t in un["stability_below_zero_starts_s"] if t > un["snap_times_s"][0] + 1e-9]
        if later and un["physical_stability_below_zero_episodes"] == 0:
            off = (
                " The paper explains its one hardware snap against two simulated S < 0 by friction (the measure is "
                "conservative). Our simulation, which has no friction, gives the same count for another reason: "
                "after the first snap the physical robot is on another branch (its own S never goes below zero), "
                f"so the model's S < 0 from {later[0]:.2f} s is not the robot's. Both explanations can hold."
            )
    return [
        f"- **§4.1.1.** Run as the paper ran it (S* = {s['threshold']}, the aware approach to (40, 0, 110) mm "
        f"reached in {s['approach_reached_s']} s and held 10 s, then the 50 s torus; travel {s['travel_mm']:g} mm). "
        f"Unaware, the model's S goes below zero {un['stability_below_zero_episodes']} times (starting at "
        f"{starts} s) and the physical robot snaps {un['snaps']} time(s)"
        + (f", at {', '.join(f'{t:.2f}' for t in un['snap_times_s'])} s." if un["snaps"] else ".")
        + off
    ]
