"""Paper Fig. 8 (§3.2.1): σ_C along the torus on the Table 3 stiffness robot for α_C = 0 and ±300
(stability-unaware), and the ratio of the maximised to the minimised σ_C.

The paper's "nearly four" has no stated definition: the text says the controller can command "a robot
configuration that is nearly four times more compliant ... than the least compliant case", the caption that the
robot "becomes nearly four times more compliant by the end of the trajectory", and §3.2.1 adds that 0.5 N "could
generate a deflection of up to 20 mm" in maximum compliance mode and "as small as 5 mm" in minimum.  We report
each reading of it from the same runs (pointwise at the end, pointwise largest, the most compliant configuration
of the maximise run over the least compliant of the minimise run) and how the unstated run length and the
preset's travel move it (a second lap; r_max 30 and 50 mm instead of the simulations' 40 mm).
"""

from __future__ import annotations

import numpy as np

from ctr_core import presets, solve
from ctr_core.joints import JointLimits
from ctr_core.trajectories import Torus

from .common import MM, Run, pct, sim
from .plotting import plt, save, sigma_and_error

FIGURE = ("fig8_compliance_torus.png", "Fig. 8, σ_C along the torus for α_C = 0, ±300")
PAPER = {"fig8_ratio": 4.0, "fig8_error_mm": 1.0, "deflection_0.5N_mm": {"maximise": 20.0, "minimise": 5.0}}
MODES = (("nominal", "off"), ("maximise", "max"), ("minimise", "min"))
FORCE_N = 0.5  # §3.2.1's example force
VARIANTS = {  # what the paper leaves unstated, each as (key suffix, limits r_max [mm], laps)
    "two laps": ("_2laps", 40.0, 2),
    "r_max 30 mm": ("_rmax30", 30.0, 1),
    "r_max 50 mm": ("_rmax50", 50.0, 1),
}


def runs() -> list[Run]:
    ts, lim3, torus = presets.get("table3-stiffness"), presets.limits("table3"), Torus()
    out = [
        Run(
            f"fig8_{name}",
            lambda p, d, mode=mode: sim(
                ts, torus, duration=d, stability_aware=False, compliance=mode, limits=lim3, progress=p
            ),
            10.0,
        )
        for name, mode in MODES
    ]
    for suffix, r_max, laps in VARIANTS.values():
        lim = JointLimits(lim3.r_min, (r_max * 1e-3,) * 3)
        for name, mode in MODES[1:]:
            out.append(
                Run(
                    f"fig8_{name}{suffix}",
                    lambda p, d, mode=mode, lim=lim: sim(
                        ts, _laps, duration=d, stability_aware=False, compliance=mode, limits=lim, progress=p
                    ),
                    torus.duration * laps,
                )
            )
    return out


def _laps(t: float) -> np.ndarray:
    """The torus again and again (Torus itself holds its last point after its 10 s)."""
    torus = Torus()
    return torus(t % torus.duration)


def ratios(mx, mn) -> dict:
    """The readings of "nearly four" from a maximise and a minimise run."""
    a, b = mx.log["sigma_c"], mn.log["sigma_c"]
    r = a / b
    return {
        "final": float(r[-1]),
        "largest_pointwise": float(np.max(r)),
        "most_over_least": float(np.max(a) / np.min(b)),
        "sigma_c_most_mm_per_n": float(np.max(a) * MM),
        "sigma_c_least_mm_per_n": float(np.min(b) * MM),
    }


def _exact_half_newton(res, pick) -> dict:
    """σ_C · 0.5 N and the exact deflection under 0.5 N along the most compliant direction at the row ``pick``
    chooses (argmax / argmin of σ_C) of a run."""
    ts = presets.get("table3-stiffness")
    k = int(pick(res.log["sigma_c"]))
    q = np.asarray(res.log["q_model"][k], float)
    st = solve(ts, q)
    _U, s, Vt = np.linalg.svd(st.compliance_force)
    out = {"time_s": float(res.log["time"][k]), "linear_mm": float(s[0] * FORCE_N * MM)}
    try:
        out["exact_mm"] = float(np.linalg.norm(solve(ts, q, tip_force=FORCE_N * Vt[0]).deflection) * MM)
    except ValueError:
        out["exact_mm"] = None  # it snaps under 0.5 N
    return out


def numbers(R: dict) -> dict:
    f8 = {k: R[f"fig8_{k}"] for k, _ in MODES}
    main = ratios(f8["maximise"], f8["minimise"])
    variants = {}
    for label, (suffix, _r, _l) in VARIANTS.items():
        variants[label] = ratios(R[f"fig8_maximise{suffix}"], R[f"fig8_minimise{suffix}"])
    return {
        "fig8": {
            "final_sigma_c_mm_per_n": {k: v.summary["final_sigma_c_mm_per_n"] for k, v in f8.items()},
            "final_ratio_max_min": main["final"],
            "max_ratio_max_min": main["largest_pointwise"],
            "ratio_most_over_least": main["most_over_least"],
            "ratios": main,
            "ratios_if": variants,
            "half_newton": {
                "maximise": _exact_half_newton(f8["maximise"], np.argmax),
                "minimise": _exact_half_newton(f8["minimise"], np.argmin),
            },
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
    ax[1].plot(runs_["maximise"].log["time"], ratio, color="k", label="pointwise max/min")
    most = ratios(runs_["maximise"], runs_["minimise"])["most_over_least"]
    ax[1].axhline(most, color="#e6550d", ls="--", label=f"most over least compliant: {most:.2f}")
    ax[1].set_ylabel("σ_C max / σ_C min")
    ax[1].legend(fontsize=8)
    ax[1].grid(alpha=0.3)
    return save(fig, path)


def rows(N: dict) -> list[str]:
    f8 = N["fig8"]
    fs = f8["final_sigma_c_mm_per_n"]
    r = f8["ratios"]
    h = f8["half_newton"]
    var = "; ".join(f"{label}: {v['final']:.2f} / {v['most_over_least']:.2f}" for label, v in f8["ratios_if"].items())
    return [
        f"| Fig. 8: σ_C at the end, nominal / max / min | {fs['nominal']:.1f} / {fs['maximise']:.1f} / "
        f"{fs['minimise']:.1f} mm/N | — | |",
        f"| Fig. 8: most compliant configuration of the maximise run over the least compliant of the minimise run "
        f"| {r['most_over_least']:.2f} ({r['sigma_c_most_mm_per_n']:.1f} / {r['sigma_c_least_mm_per_n']:.1f} mm/N) "
        f"| nearly 4 | {pct(r['most_over_least'], PAPER['fig8_ratio'])}; the text's reading ('a configuration "
        "… than the least compliant case') |",
        f"| Fig. 8: pointwise σ_C max/min ratio at the end (largest on the way) | {r['final']:.2f} "
        f"({r['largest_pointwise']:.2f}) | nearly 4 | {pct(r['final'], PAPER['fig8_ratio'])}; the caption's "
        "reading ('by the end of the trajectory') |",
        f"| Fig. 8 if: pointwise at the end / most over least | {var} | — | the run length and travel are not "
        "stated; the simulations' r_max is 40 mm |",
        f"| §3.2.1: 0.5 N at the most / least compliant configuration: σ_C·0.5 N (exact) | "
        f"{h['maximise']['linear_mm']:.1f} ({_mm(h['maximise']['exact_mm'])}) / {h['minimise']['linear_mm']:.1f} "
        f"({_mm(h['minimise']['exact_mm'])}) mm | up to 20 / as small as 5 mm | the paper's figures are σ_C·0.5 N |",
        "| Fig. 8: mean tracking error nominal / max / min | "
        + " / ".join(f"{f8['mean_model_error_mm'][k]:.2f}" for k in ("nominal", "maximise", "minimise"))
        + " mm | ~1 mm, similar | |",
    ]


def _mm(v) -> str:
    return "snaps" if v is None else f"{v:.1f}"


def notes(N: dict) -> list[str]:
    f8 = N["fig8"]
    r = f8["ratios"]
    two = f8["ratios_if"]["two laps"]
    return [
        f"- **Fig. 8 ratio.** 'Nearly four' is the ratio of the most compliant configuration the maximise run "
        f"reaches to the least compliant one the minimise run reaches: ours {r['most_over_least']:.2f}, from "
        f"{r['sigma_c_most_mm_per_n']:.1f} and {r['sigma_c_least_mm_per_n']:.1f} mm/N, which are also §3.2.1's "
        f"'up to 20 mm' and 'as small as 5 mm' at 0.5 N (ours {f8['half_newton']['maximise']['linear_mm']:.1f} and "
        f"{f8['half_newton']['minimise']['linear_mm']:.1f} mm). Read pointwise at the end of the torus, as the "
        f"caption can be read, it is {r['final']:.2f}. The pointwise ratio depends on the unstated run length "
        f"(a second lap: {two['final']:.2f} at its end) and strongly on the travel (r_max 30 / 50 mm: "
        f"{f8['ratios_if']['r_max 30 mm']['final']:.2f} / {f8['ratios_if']['r_max 50 mm']['final']:.2f})."
    ]
