"""Paper §4.2, simulated: σ_C on the Table 4 robot regulating at (50, 0, 100) mm, nominal, minimised and
maximised; and how the maximised σ_C depends on the exposed-length travel (which the paper does not give)."""

from __future__ import annotations

from ctr_core import presets
from ctr_core.joints import JointLimits
from ctr_core.trajectories import Regulation

from .common import MM, Run, pct, sim
from .plotting import plt, save, sigma_and_error

FIGURE = ("sec42_table4_compliance.png", "§4.2 simulated σ_C on the Table 4 robot")
PAPER = {"sec42_sigma_c_mm_per_n": {"nominal": 32.4, "minimised": 24.7, "maximised": 67.8}}
POINT = (50e-3, 0.0, 100e-3)
DURATION = 30.0
TRAVELS_MM = (40.0, 60.0, 80.0, 100.0)
MODES = (("nominal", "off"), ("minimised", "min"), ("maximised", "max"))


def runs() -> list[Run]:
    t4, lim4 = presets.get("table4"), presets.limits("table4")
    reg4 = Regulation(POINT, DURATION)
    out = [
        Run(
            f"sec42_{name}",
            lambda p, d, mode=mode: sim(
                t4, reg4, duration=d, stability_aware=False, compliance=mode, limits=lim4, progress=p
            ),
            DURATION,
        )
        for name, mode in MODES
    ]
    for travel in TRAVELS_MM[:-1]:  # r_max = 100 mm is the default run above
        lim = JointLimits(lim4.r_min, (travel * 1e-3,) * 3)
        out.append(
            Run(
                f"sec42_maximised_travel_{travel:g}",
                lambda p, d, lim=lim: sim(
                    t4, reg4, duration=d, stability_aware=False, compliance="max", limits=lim, progress=p
                ),
                DURATION,
            )
        )
    return out


def numbers(R: dict) -> dict:
    sec = {}
    for k, _ in MODES:
        res = R[f"sec42_{k}"]
        sec[k] = {
            "sigma_c_mm_per_n": res.summary["final_sigma_c_mm_per_n"],
            "final_error_mm": res.summary["final_model_error_mm"],
            "r_end_mm": (res.log["q_model"][-1, 3:] * MM).tolist(),
            "deflection_50g_mm": res.summary["final_sigma_c_mm_per_n"] * 0.050 * 9.81,
        }
    lim4 = presets.limits("table4")
    travel = {
        f"{t:g}": (R[f"sec42_maximised_travel_{t:g}"] if t != TRAVELS_MM[-1] else R["sec42_maximised"]).summary[
            "final_sigma_c_mm_per_n"
        ]
        for t in TRAVELS_MM
    }
    return {
        "sec42": {
            "point_mm": [v * MM for v in POINT],
            "duration_s": DURATION,
            "r_min_mm": [v * MM for v in lim4.r_min],
            "r_max_mm": [v * MM for v in lim4.r_max],
            "runs": sec,
            "maximised_vs_travel": travel,
        }
    }


def plot(R: dict, path) -> str:
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    sigma_and_error(ax[0], ax[1], {k: R[f"sec42_{k}"] for k, _ in MODES}, log_error=True)
    return save(fig, path)


def _travel_sentence(trav: dict, paper: float) -> str:
    items = sorted((float(t), v) for t, v in trav.items())
    for (t0, v0), (t1, v1) in zip(items, items[1:]):
        if (v0 - paper) * (v1 - paper) <= 0:
            return (
                f"The paper's {paper} mm/N lies between our r_max = {t0:g} mm ({v0:.1f}) and {t1:g} mm "
                f"({v1:.1f}) results."
            )
    return f"None of the travels tried brackets the paper's {paper} mm/N."


def rows(N: dict) -> list[str]:
    s42 = N["sec42"]
    out = []
    for k, _ in MODES:
        ours = s42["runs"][k]["sigma_c_mm_per_n"]
        paper = PAPER["sec42_sigma_c_mm_per_n"][k]
        out.append(
            f"| §4.2 Table 4 robot at (50, 0, 100) mm: σ_C {k} | {ours:.1f} mm/N | {paper} mm/N | "
            f"{pct(ours, paper)}; r = {', '.join(f'{v:.1f}' for v in s42['runs'][k]['r_end_mm'])} mm |"
        )
    trav = s42["maximised_vs_travel"]
    out.append(
        "| §4.2 maximised σ_C vs assumed travel r_max | "
        + ", ".join(f"{t} mm: {v:.1f}" for t, v in trav.items())
        + " mm/N | 67.8 mm/N | travel not "
        "given in the paper |"
    )
    return out


def notes(N: dict) -> list[str]:
    s42 = N["sec42"]
    return [
        f"- **§4.2.** Nominal {s42['runs']['nominal']['sigma_c_mm_per_n']:.1f} and minimised "
        f"{s42['runs']['minimised']['sigma_c_mm_per_n']:.1f} mm/N are near the paper's 32.4 and 24.7 mm/N. Our "
        f"maximised σ_C ({s42['runs']['maximised']['sigma_c_mm_per_n']:.1f} mm/N with r_max = 100 mm) sits at "
        "the travel limit of tube 1. The paper does not give the hardware robot's travel, and the row above "
        "shows that the maximised σ_C depends strongly on the travel assumed. "
        f"{_travel_sentence(s42['maximised_vs_travel'], PAPER['sec42_sigma_c_mm_per_n']['maximised'])} "
        "The nominal and minimised runs are interior optima and do not depend on it."
    ]
