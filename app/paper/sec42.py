"""Paper §4.2, simulated: σ_C on the Table 4 robot regulating at (50, 0, 100) mm, nominal, minimised and
maximised; how the maximised σ_C depends on the exposed-length travel (which the paper does not give), and the
travel inferred from it.

The paper's hardware travel is unstated: "For the robotic experiments, we define the maximum limits based on the
robot actuation unit travel limits" (§2.2.3), with r_1,min = 10 mm (§4.1).  The maximised run ends on that limit,
so its σ_C is a function of the travel.  We sweep equal travel on every tube in 0.5 mm steps and take as the
inferred travel the one at which the maximised σ_C meets the paper's 67.8 mm/N (linear interpolation between the
two sweep runs that bracket it), then run all three modes there.  The default travel (100 mm, the preset's
assumption) is kept beside it, labelled.
"""

from __future__ import annotations

from ctr_core import presets
from ctr_core.joints import JointLimits
from ctr_core.trajectories import Regulation

from .common import MM, Run, pct, sim
from .plotting import plt, save, sigma_and_error

FIGURE = ("sec42_table4_compliance.png", "§4.2 simulated σ_C on the Table 4 robot, and σ_C against the travel")
PAPER = {"sec42_sigma_c_mm_per_n": {"nominal": 32.4, "minimised": 24.7, "maximised": 67.8}}
PAPER_TRAVEL = (
    '"For the robotic experiments, we define the maximum limits based on the robot actuation unit travel limits" '
    "(§2.2.3; the travel itself is not given)"
)
POINT = (50e-3, 0.0, 100e-3)
DURATION = 30.0
DEFAULT_TRAVEL_MM = 100.0  # the table4 preset's r_max (an assumption; ctr_core/presets.py)
SWEEP_MM = (40.0,) + tuple(45.0 + 0.5 * k for k in range(31))  # 40, then 45 … 60 in 0.5 mm
MODES = (("nominal", "off"), ("minimised", "min"), ("maximised", "max"))


def _limits(travel_mm: float) -> JointLimits:
    """Table 4's r_min (r_1,min = 10 mm, the paper's) and an equal r_max on every tube [mm → m]."""
    return JointLimits(presets.limits("table4").r_min, (travel_mm * 1e-3,) * 3)


def _run(mode: str, limits: JointLimits):
    t4 = presets.get("table4")
    return lambda p, d: sim(
        t4, Regulation(POINT, DURATION), duration=d, stability_aware=False, compliance=mode, limits=limits, progress=p
    )


def sweep(R: dict) -> dict[float, float]:
    """Maximised final σ_C [mm/N] by travel [mm] (the default-travel run included)."""
    out = {t: R[f"sec42_maximised_travel_{t:g}"].summary["final_sigma_c_mm_per_n"] for t in SWEEP_MM}
    out[DEFAULT_TRAVEL_MM] = R["sec42_maximised"].summary["final_sigma_c_mm_per_n"]
    return dict(sorted(out.items()))


def inferred_travel(R: dict) -> tuple[float, str]:
    """The travel [mm] at which the maximised σ_C meets the paper's, and how it was found: interpolated between
    the first bracketing pair of sweep runs, else (no pair brackets it, e.g. shortened test runs) the nearest run."""
    paper = PAPER["sec42_sigma_c_mm_per_n"]["maximised"]
    items = [(t, v) for t, v in sweep(R).items() if t in SWEEP_MM]
    for (t0, v0), (t1, v1) in zip(items, items[1:]):
        if (v0 - paper) * (v1 - paper) <= 0 and v1 != v0:
            t = t0 + (paper - v0) / (v1 - v0) * (t1 - t0)
            return round(t, 2), f"interpolated between the {t0:g} mm ({v0:.1f} mm/N) and {t1:g} mm ({v1:.1f}) runs"
    t, v = min(items, key=lambda tv: abs(tv[1] - paper))
    return t, f"no sweep pair brackets {paper} mm/N: the nearest run ({t:g} mm, {v:.1f} mm/N)"


def runs() -> list[Run]:
    default = _limits(DEFAULT_TRAVEL_MM)
    out = [Run(f"sec42_{name}", _run(mode, default), DURATION) for name, mode in MODES]
    out += [Run(f"sec42_maximised_travel_{t:g}", _run("max", _limits(t)), DURATION) for t in SWEEP_MM]
    out += [
        Run(
            f"sec42_{name}_inferred",
            lambda p, d, R, mode=mode: _run(mode, _limits(inferred_travel(R)[0]))(p, d),
            DURATION,
            after=True,
        )
        for name, mode in MODES
    ]
    return out


def _mode_numbers(res) -> dict:
    return {
        "sigma_c_mm_per_n": res.summary["final_sigma_c_mm_per_n"],
        "final_error_mm": res.summary["final_model_error_mm"],
        "r_end_mm": (res.log["q_model"][-1, 3:] * MM).tolist(),
        "r_max_mm": res.config["r_max_mm"],
    }


def numbers(R: dict) -> dict:
    lim4 = presets.limits("table4")
    travel, how = inferred_travel(R)
    return {
        "sec42": {
            "point_mm": [v * MM for v in POINT],
            "duration_s": DURATION,
            "r_min_mm": [v * MM for v in lim4.r_min],
            "default_travel_mm": DEFAULT_TRAVEL_MM,
            "runs": {k: _mode_numbers(R[f"sec42_{k}"]) for k, _ in MODES},  # at the default travel
            "maximised_vs_travel": {f"{t:g}": v for t, v in sweep(R).items()},
            "inferred_travel_mm": travel,
            "inferred_travel_how": how,
            "paper_on_travel": PAPER_TRAVEL,
            "at_inferred_travel": {k: _mode_numbers(R[f"sec42_{k}_inferred"]) for k, _ in MODES},
        }
    }


def plot(R: dict, path) -> str:
    fig, ax = plt.subplots(3, 1, figsize=(8, 9))
    sigma_and_error(ax[0], ax[1], {k: R[f"sec42_{k}_inferred"] for k, _ in MODES}, log_error=True)
    travel, _ = inferred_travel(R)
    ax[0].set_title(f"at the inferred travel r_max = {travel:g} mm", fontsize=9)
    sw = {t: v for t, v in sweep(R).items() if t in SWEEP_MM}
    ax[2].plot(list(sw), list(sw.values()), "o-", ms=3, color="#3182bd", label="ours: maximised σ_C at the end")
    ax[2].axhline(PAPER["sec42_sigma_c_mm_per_n"]["maximised"], color="#555555", ls="--", label="paper: 67.8 mm/N")
    ax[2].axvline(travel, color="#e6550d", ls=":", label=f"inferred travel {travel:g} mm")
    ax[2].set_xlabel("travel r_max on every tube [mm] (r_1,min = 10 mm)")
    ax[2].set_ylabel("σ_C [mm/N]")
    ax[2].grid(alpha=0.3)
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    return save(fig, path)


def rows(N: dict) -> list[str]:
    s42 = N["sec42"]
    travel = s42["inferred_travel_mm"]
    out = [
        f"| §4.2 inferred hardware travel r_max (equal on every tube) | {travel:g} mm | not given | the travel at "
        f"which our maximised σ_C meets the paper's 67.8 mm/N, {s42['inferred_travel_how']}: an inference |"
    ]
    for k, _ in MODES:
        paper = PAPER["sec42_sigma_c_mm_per_n"][k]
        at = s42["at_inferred_travel"][k]
        out.append(
            f"| §4.2 Table 4 robot at (50, 0, 100) mm, r_max = {travel:g} mm (inferred): σ_C {k} | "
            f"{at['sigma_c_mm_per_n']:.1f} mm/N | {paper} mm/N | {pct(at['sigma_c_mm_per_n'], paper)}"
            + ("; the travel was chosen to meet it" if k == "maximised" else "; travel inferred from the maximised")
            + f"; r = {', '.join(f'{v:.1f}' for v in at['r_end_mm'])} mm |"
        )
    for k, _ in MODES:
        ours = s42["runs"][k]["sigma_c_mm_per_n"]
        paper = PAPER["sec42_sigma_c_mm_per_n"][k]
        out.append(
            f"| §4.2 same, default travel r_max = {s42['default_travel_mm']:g} mm (assumed): σ_C {k} | {ours:.1f} "
            f"mm/N | {paper} mm/N | {pct(ours, paper)}; r = "
            f"{', '.join(f'{v:.1f}' for v in s42['runs'][k]['r_end_mm'])} mm |"
        )
    trav = s42["maximised_vs_travel"]
    pick = [t for t in trav if float(t) % 2.5 == 0]  # the sweep is 0.5 mm; the row shows every 2.5 mm
    out.append(
        "| §4.2 maximised σ_C vs travel r_max (sweep in 0.5 mm, every 2.5 mm shown; all in results.json) | "
        + ", ".join(f"{t} mm: {trav[t]:.1f}" for t in pick)
        + " mm/N | 67.8 mm/N | travel not given in the paper |"
    )
    return out


def notes(N: dict) -> list[str]:
    s42 = N["sec42"]
    at = s42["at_inferred_travel"]
    d = s42["runs"]
    return [
        f"- **§4.2 travel.** The paper never states its hardware travel ({s42['paper_on_travel']}), and the "
        "maximised run ends on it (tube 1 at r_max), so its σ_C is a function of the travel: "
        f"{d['maximised']['sigma_c_mm_per_n']:.1f} mm/N at the preset's assumed {s42['default_travel_mm']:g} mm. "
        f"We infer the travel as {s42['inferred_travel_mm']:g} mm ({s42['inferred_travel_how']}); there the "
        f"nominal and minimised runs give {at['nominal']['sigma_c_mm_per_n']:.1f} and "
        f"{at['minimised']['sigma_c_mm_per_n']:.1f} mm/N against the paper's 32.4 and 24.7: both are interior "
        "optima (no tube at a limit) and do not depend on the travel, so they are an independent check of the "
        "model, while the maximised value is matched by construction."
    ]
