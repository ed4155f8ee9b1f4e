"""`ctr-teleop reproduce`: rerun the paper's simulations (§3.1–3.2, §4.2 simulated σ_C) and report ours beside theirs.

Every number in the report comes from the runs made here; the paper's values are quoted only for comparison.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from ctr_core import __version__, presets
from ctr_core.controller import Gains
from ctr_core.joints import JointLimits
from ctr_core.maps import relative_angle_map
from ctr_core.plant import LANDING_RULE
from ctr_core.simulate import simulate
from ctr_core.trajectories import Regulation, Torus

from . import figures

MM = 1e3
PAPER = {
    "fig4a_snaps": 2,
    "fig4b_error_mm": 1.0,
    "regulation_error_mm": 0.01,
    "fig8_ratio": 4.0,
    "fig8_error_mm": 1.0,
    "fig9_error_mm": 0.1,
    "sec42_sigma_c_mm_per_n": {"nominal": 32.4, "minimised": 24.7, "maximised": 67.8},
}
THRESHOLDS = (0.0, 0.1, 0.2, 0.3)
FIG9_POINT = (1e-3, 1e-3, 55e-3)
SEC42_POINT = (50e-3, 0.0, 100e-3)
SEC42_DURATION = 30.0
TRAVELS_MM = (40.0, 60.0, 80.0, 100.0)


def fig9_schedule(t: float) -> str:
    """α_C > 0 (maximise) for 0–10 s, < 0 for 10–20 s, and so on (paper §3.2.2)."""
    return "max" if int(t // 10.0) % 2 == 0 else "min"


def _plan():
    """(key, callable → SimResult, steps) for every run, in order.  Every run uses the paper's joint-limit weight
    (eq 13 literally; the live app weighs only motion toward a limit, which changes Fig. 9's maximise phase)."""

    def sim(*args, **kw):
        return simulate(*args, paper_limits=True, **kw)

    t3, ts = presets.get("table3"), presets.get("table3-stiffness")
    t4 = presets.get("table4")
    lim3, lim4 = presets.limits("table3"), presets.limits("table4")
    torus = Torus()
    plan = [("fig4a_unaware", lambda p: sim(t3, torus, stability_aware=False, limits=lim3, progress=p), 2000),
            ("fig4b_aware", lambda p: sim(t3, torus, stability_aware=True, limits=lim3, progress=p), 2000),
            ("regulation_aware", lambda p: sim(t3, Regulation(tuple(torus(0.0)), 3.0), limits=lim3,
                                                    progress=p), 600)]
    for thr in THRESHOLDS[1:]:
        plan.append((f"fig7_threshold_{thr:g}",
                     lambda p, thr=thr: sim(t3, torus, gains=Gains(threshold=thr), limits=lim3, progress=p),
                     2000))
    for name, mode in (("nominal", "off"), ("maximise", "max"), ("minimise", "min")):
        plan.append((f"fig8_{name}", lambda p, mode=mode: sim(ts, torus, stability_aware=False,
                                                                   compliance=mode, limits=lim3, progress=p), 2000))
    plan.append(("fig9_switching", lambda p: sim(ts, Regulation(FIG9_POINT, 40.0), stability_aware=False,
                                                      compliance=fig9_schedule, limits=lim3, progress=p), 8000))
    reg4 = Regulation(SEC42_POINT, SEC42_DURATION)
    for name, mode in (("nominal", "off"), ("minimised", "min"), ("maximised", "max")):
        plan.append((f"sec42_{name}", lambda p, mode=mode: sim(t4, reg4, stability_aware=False,
                                                                    compliance=mode, limits=lim4, progress=p),
                     6000))
    for travel in TRAVELS_MM[:-1]:  # r_max = 100 mm is the default run above
        lim = JointLimits(lim4.r_min, (travel * 1e-3,) * 3)
        plan.append((f"sec42_maximised_travel_{travel:g}",
                     lambda p, lim=lim: sim(t4, reg4, stability_aware=False, compliance="max", limits=lim,
                                                 progress=p), 6000))
    return plan


def run_all(progress_bar: bool = True) -> dict:
    """Run every simulation of the reproduction; returns {key: SimResult}."""
    plan = _plan()
    total = sum(s for _, _, s in plan)
    bar = None
    if progress_bar:
        from tqdm import tqdm
        bar = tqdm(total=total, unit="step", desc="reproduce", dynamic_ncols=True)
    results = {}
    done = 0
    for key, run, steps in plan:
        if bar is not None:
            bar.set_postfix_str(key)
            last = [0]

            def progress(frac, steps=steps, last=last):
                k = int(frac * steps)
                bar.update(k - last[0])
                last[0] = k
        else:
            progress = None
        results[key] = run(progress)
        done += steps
        if bar is not None:
            bar.update(done - bar.n)
    if bar is not None:
        bar.close()
    return results


def _at(res, t: float, key: str):
    k = min(int(round(t / res.config["dt_s"])), len(res.log["time"]) - 1)
    return res.log[key][k]


def _numbers(R: dict, maps_info: list) -> dict:
    un, aw, reg = R["fig4a_unaware"].summary, R["fig4b_aware"].summary, R["regulation_aware"]
    out = {"version": __version__, "landing_rule": LANDING_RULE}
    out["fig4a"] = {k: un[k] for k in ("snaps", "snap_times_s", "snap_tip_jumps_mm", "min_stability",
                                        "mean_model_error_mm", "max_model_error_mm", "mean_physical_error_mm",
                                        "max_physical_error_mm", "wall_time_s")}
    t_first = un["snap_times_s"][0] if un["snaps"] else None
    if t_first is not None:
        L = R["fig4a_unaware"].log
        before = L["time"] < t_first
        out["fig4a"]["max_physical_error_before_first_snap_mm"] = float(np.max(L["error_physical"][before]) * MM)
    out["fig4b"] = {k: aw[k] for k in ("snaps", "min_stability", "approach_time_s", "mean_model_error_mm",
                                        "max_model_error_mm", "mean_physical_error_mm", "w_s_capped_steps",
                                        "wall_time_s")}
    out["regulation"] = {"point_mm": (np.asarray(reg.log["target"][0]) * MM).tolist(),
                         "final_error_mm": reg.summary["final_model_error_mm"],
                         "time_below_0.01mm_s": _first_below(reg, 1e-5)}
    L = R["fig4b_aware"].log
    low = L["stability"] < 1.0
    out["fig6"] = {"max_phi_rotation": float(np.max(L["phi_rotation"])),
                   "max_phi_translation": float(np.max(L["phi_translation"])),
                   "mean_phi_rotation_S_below_1": float(np.mean(L["phi_rotation"][low])),
                   "mean_phi_rotation_S_above_1": float(np.mean(L["phi_rotation"][~low])),
                   "mean_phi_translation_S_below_1": float(np.mean(L["phi_translation"][low])),
                   "mean_phi_translation_S_above_1": float(np.mean(L["phi_translation"][~low]))}
    fig7 = {}
    for thr in THRESHOLDS:
        res = R["fig4b_aware"] if thr == 0.0 else R[f"fig7_threshold_{thr:g}"]
        s = res.summary
        fig7[f"{thr:g}"] = {"min_stability": s["min_stability"], "holds": bool(s["min_stability"] >= thr),
                            "approach_time_s": s["approach_time_s"], "mean_model_error_mm": s["mean_model_error_mm"],
                            "snaps": s["snaps"]}
    out["fig7"] = fig7
    f8 = {k: R[f"fig8_{k}"] for k in ("nominal", "maximise", "minimise")}
    ratio = f8["maximise"].log["sigma_c"] / f8["minimise"].log["sigma_c"]
    out["fig8"] = {"final_sigma_c_mm_per_n": {k: v.summary["final_sigma_c_mm_per_n"] for k, v in f8.items()},
                   "final_ratio_max_min": float(ratio[-1]), "max_ratio_max_min": float(np.max(ratio)),
                   "mean_model_error_mm": {k: v.summary["mean_model_error_mm"] for k, v in f8.items()},
                   "snaps": {k: v.summary["snaps"] for k, v in f8.items()},
                   "min_stability": {k: v.summary["min_stability"] for k, v in f8.items()}}
    f9 = R["fig9_switching"]
    L9 = f9.log
    phases = []
    for i in range(4):
        t_end = 10.0 * (i + 1) - f9.config["dt_s"]
        phases.append({"phase": f"{10 * i}-{10 * (i + 1)} s", "goal": fig9_schedule(10.0 * i + 1),
                       "sigma_c_end_mm_per_n": float(_at(f9, t_end, "sigma_c") * MM),
                       "r_end_mm": (np.asarray(_at(f9, t_end, "q_model"))[3:] * MM).tolist()})
    after = L9["time"] >= 0.5
    above = np.flatnonzero(L9["error_model"] >= 1e-4)
    settle = float(L9["time"][above[-1] + 1]) if above.size and above[-1] + 1 < len(L9["time"]) else (
        0.0 if not above.size else None)
    out["fig9"] = {"phases": phases, "max_error_after_0.5s_mm": float(np.max(L9["error_model"][after]) * MM),
                   "mean_error_after_0.5s_mm": float(np.mean(L9["error_model"][after]) * MM),
                   "stays_below_0.1mm_from_s": settle,
                   "snaps": f9.summary["snaps"], "min_stability": f9.summary["min_stability"]}
    sec = {}
    for k in ("nominal", "minimised", "maximised"):
        res = R[f"sec42_{k}"]
        sec[k] = {"sigma_c_mm_per_n": res.summary["final_sigma_c_mm_per_n"],
                  "final_error_mm": res.summary["final_model_error_mm"],
                  "r_end_mm": (res.log["q_model"][-1, 3:] * MM).tolist(),
                  "deflection_50g_mm": res.summary["final_sigma_c_mm_per_n"] * 0.050 * 9.81}
    lim4 = presets.limits("table4")
    out["sec42"] = {"point_mm": [v * MM for v in SEC42_POINT], "duration_s": SEC42_DURATION,
                    "r_min_mm": [v * MM for v in lim4.r_min], "r_max_mm": [v * MM for v in lim4.r_max],
                    "runs": sec,
                    "maximised_vs_travel": {f"{t:g}": (R[f"sec42_maximised_travel_{t:g}"] if t != TRAVELS_MM[-1]
                                                       else R["sec42_maximised"]).summary["final_sigma_c_mm_per_n"]
                                            for t in TRAVELS_MM}}
    out["fig5"] = maps_info
    out["wall_time_s"] = {k: v.summary["wall_time_s"] for k, v in R.items()}
    return out


def _first_below(res, tol: float):
    idx = np.flatnonzero(res.log["error_model"] < tol)
    return float(res.log["time"][idx[0]]) if idx.size else None


def _travel_sentence(trav: dict, paper: float) -> str:
    items = sorted((float(t), v) for t, v in trav.items())
    for (t0, v0), (t1, v1) in zip(items, items[1:]):
        if (v0 - paper) * (v1 - paper) <= 0:
            return (f"The paper's {paper} mm/N lies between our r_max = {t0:g} mm ({v0:.1f}) and {t1:g} mm "
                    f"({v1:.1f}) results.")
    return f"None of the travels tried brackets the paper's {paper} mm/N."


def _pct(ours: float, paper: float) -> str:
    return f"{(ours - paper) / paper * 100:+.0f} %"


def _report(N: dict, wall: float) -> str:
    a, b, reg = N["fig4a"], N["fig4b"], N["regulation"]
    f7, f8, f9, s42 = N["fig7"], N["fig8"], N["fig9"], N["sec42"]
    P = PAPER
    lines = [
        "# ctr-teleop — reproduction of the paper's simulations",
        "",
        f"Generated by `ctr-teleop reproduce` (version {N['version']}) in {wall:.1f} s. Every number on the left "
        "comes from the runs made for this report (`results.json` holds them all); the paper's values are quoted "
        "for comparison only and were not used to tune anything.",
        "",
        "Setup: Table 1 and 2 gains (SI), dt = 5 ms, explicit Euler, r clamped to [1, 40] mm (Table 3 robots), "
        "RK4 step ≤ 2 mm, no curvature smoothing, the joint-limit weight of eq 13 taken literally (the live app "
        "weighs only motion toward a limit, after Chan & Dubey, so that a joint can leave a limit; that rule "
        "changes Fig. 9's maximise phase). Start at home (ψ_L = 0, r = 20 mm). "
        f"Snap landing rule: {N['landing_rule']}. A snap is in transit while its landing is searched, the robot "
        "drawn where it left its branch, which enters Fig. 4a's physical error.",
        "",
        "| result | ours | paper | note |",
        "|---|---|---|---|",
        f"| Fig. 4a unaware: snaps along the torus | {a['snaps']} (t = "
        f"{', '.join(f'{t:.3f}' for t in a['snap_times_s'])} s) | {P['fig4a_snaps']} | count depends on the "
        "landing rule |",
        f"| Fig. 4a unaware: min S (model) | {a['min_stability']:.3f} | < 0 | |",
        f"| Fig. 4a unaware: mean / max model error | {a['mean_model_error_mm']:.2f} / "
        f"{a['max_model_error_mm']:.2f} mm | small | the controller thinks it tracks |",
        f"| Fig. 4a unaware: mean / max physical error | {a['mean_physical_error_mm']:.1f} / "
        f"{a['max_physical_error_mm']:.1f} mm | jumps at the snap | tracking is lost |",
        f"| Fig. 4b aware (S* = 0): snaps | {b['snaps']} | 0 | |",
        f"| Fig. 4b aware: min S | {b['min_stability']:.3f} | ≥ 0 | W_S cap reached in {b['w_s_capped_steps']} "
        "steps |",
        f"| Fig. 4b aware: mean / max tracking error | {b['mean_model_error_mm']:.2f} / "
        f"{b['max_model_error_mm']:.2f} mm | ~1 mm | after the {b['approach_time_s']:.2f} s approach from home |",
        f"| Holding a point ({', '.join(f'{v:.0f}' for v in reg['point_mm'])} mm), error after 3 s | "
        f"{reg['final_error_mm']:.2e} mm (< 0.01 mm from t = {reg['time_below_0.01mm_s']} s) | < 0.01 mm | |",
        f"| Fig. 6: φ_s,ψL max; mean while S < 1 vs S ≥ 1 | {N['fig6']['max_phi_rotation']:.2f}; "
        f"{N['fig6']['mean_phi_rotation_S_below_1']:.2f} vs {N['fig6']['mean_phi_rotation_S_above_1']:.3f} | "
        "prominent when S is low | |",
        f"| Fig. 6: φ_s,r max; mean while S < 1 vs S ≥ 1 | {N['fig6']['max_phi_translation']:.2f}; "
        f"{N['fig6']['mean_phi_translation_S_below_1']:.2f} vs {N['fig6']['mean_phi_translation_S_above_1']:.3f} | "
        "short bursts when S is low | |",
    ]
    for thr, v in f7.items():
        lines.append(f"| Fig. 7 S* = {thr}: min S; holds | {v['min_stability']:.3f}; "
                     f"{'yes' if v['holds'] else 'NO'} | holds | approach {v['approach_time_s']:.3f} s, mean error "
                     f"{v['mean_model_error_mm']:.2f} mm |")
    fs = f8["final_sigma_c_mm_per_n"]
    lines += [
        f"| Fig. 8: σ_C at the end, nominal / max / min | {fs['nominal']:.1f} / {fs['maximise']:.1f} / "
        f"{fs['minimise']:.1f} mm/N | — | |",
        f"| Fig. 8: σ_C max/min ratio at the end (largest on the way) | {f8['final_ratio_max_min']:.2f} "
        f"({f8['max_ratio_max_min']:.2f}) | nearly 4 | {_pct(f8['final_ratio_max_min'], P['fig8_ratio'])} |",
        "| Fig. 8: mean tracking error nominal / max / min | "
        + " / ".join(f"{f8['mean_model_error_mm'][k]:.2f}" for k in ("nominal", "maximise", "minimise"))
        + " mm | ~1 mm, similar | |",
    ]
    for ph in f9["phases"]:
        lines.append(f"| Fig. 9 {ph['phase']} ({ph['goal']}imise): σ_C at the end; r | "
                     f"{ph['sigma_c_end_mm_per_n']:.1f} mm/N; "
                     f"{', '.join(f'{v:.1f}' for v in ph['r_end_mm'])} mm | switches clearly; r_3 → 0 when "
                     "maximising | |")
    lines.append(f"| Fig. 9: regulation error after 0.5 s, max (mean); stays < 0.1 mm from | "
                 f"{f9['max_error_after_0.5s_mm']:.3f} ({f9['mean_error_after_0.5s_mm']:.3f}) mm; "
                 f"t = {f9['stays_below_0.1mm_from_s']} s | < 0.1 mm from 0.5 s on | |")
    for k in ("nominal", "minimised", "maximised"):
        ours = s42["runs"][k]["sigma_c_mm_per_n"]
        paper = P["sec42_sigma_c_mm_per_n"][k]
        lines.append(f"| §4.2 Table 4 robot at (50, 0, 100) mm: σ_C {k} | {ours:.1f} mm/N | {paper} mm/N | "
                     f"{_pct(ours, paper)}; r = {', '.join(f'{v:.1f}' for v in s42['runs'][k]['r_end_mm'])} mm |")
    trav = s42["maximised_vs_travel"]
    lines.append("| §4.2 maximised σ_C vs assumed travel r_max | "
                 + ", ".join(f"{t} mm: {v:.1f}" for t, v in trav.items()) + " mm/N | 67.8 mm/N | travel not "
                 "given in the paper |")
    lines += [
        "",
        "## Where we differ, and why we think so",
        "",
        f"- **Snap count (Fig. 4a).** We see {a['snaps']} snap(s); the paper reports 2. The first snap happens when "
        "the model's S first crosses 0, as in the paper. Where the robot lands is a modelling choice the paper "
        "leaves open: it used `fsolve` from an unstated start. Our rule takes the nearest stable equilibrium "
        "ahead of the fold. A snap that lands on a barely stable branch can snap again soon after, so the count "
        "depends on this rule.",
        f"- **Fig. 8 ratio.** Ours is {f8['final_ratio_max_min']:.2f} at the end of the torus; the paper says "
        "'nearly four'. The difference likely comes from details the paper does not print: the exact compliance "
        "model (we use the variational C_f of the same Kirchhoff-rod model with no smoothing), the joint "
        "limits, and how the minimisation handles being near its optimum.",
        f"- **§4.2.** Nominal {s42['runs']['nominal']['sigma_c_mm_per_n']:.1f} and minimised "
        f"{s42['runs']['minimised']['sigma_c_mm_per_n']:.1f} mm/N are near the paper's 32.4 and 24.7 mm/N. Our "
        f"maximised σ_C ({s42['runs']['maximised']['sigma_c_mm_per_n']:.1f} mm/N with r_max = 100 mm) sits at "
        "the travel limit of tube 1. The paper does not give the hardware robot's travel, and the row above "
        "shows that the maximised σ_C depends strongly on the travel assumed. "
        f"{_travel_sentence(s42['maximised_vs_travel'], P['sec42_sigma_c_mm_per_n']['maximised'])} The nominal and minimised runs are interior optima and do not depend on it.",
        "- Rows with no comparison are the paper's qualitative claims; check them against the figures.",
        "",
        "## Figures",
        "",
        "- `fig4_stability_and_error.png`: Fig. 4 (a) unaware, (b) aware",
        "- `fig5_stability_map.png`: Fig. 5, the S map over relative tip angles at each snap's r, with before/after "
        "points",
        "- `fig6_phi_s.png`: Fig. 6, φ_s for the rotational and translational joints",
        "- `fig7_thresholds.png`: Fig. 7, S* = 0, 0.1, 0.2, 0.3",
        "- `fig8_compliance_torus.png`: Fig. 8, σ_C along the torus for α_C = 0, ±300",
        "- `fig9_compliance_switching.png`: Fig. 9, regulation at (1, 1, 55) mm with α_C switching every 10 s",
        "- `sec42_table4_compliance.png`: §4.2 simulated σ_C on the Table 4 robot",
        "",
    ]
    return "\n".join(lines)


def reproduce(out_dir, progress_bar: bool = True) -> dict:
    """Run everything, write figures, ``results.json`` and ``report.md`` into out_dir; return the numbers."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    R = run_all(progress_bar)
    un = R["fig4a_unaware"]
    t3 = presets.get("table3")
    maps, maps_info = [], []
    for ev in un.snaps[:2]:
        m = relative_angle_map(t3, ev.q_before[3:], resolution=121)
        maps.append((m, ev))
        b, a = ev.relative_angles()
        maps_info.append({"time_s": ev.time, "r_mm": (ev.q_before[3:] * MM).tolist(),
                          "before_deg": np.degrees(b).tolist(), "after_deg": np.degrees(a).tolist(),
                          "stability_after": ev.stability_after, "tip_jump_mm": ev.tip_jump * MM,
                          "stable_fraction_of_map": float(m.stable.mean())})
    figures.fig4(un, R["fig4b_aware"], out / "fig4_stability_and_error.png")
    figures.fig5(maps, un, out / "fig5_stability_map.png")
    figures.fig6(R["fig4b_aware"], out / "fig6_phi_s.png")
    figures.fig7({0.0: R["fig4b_aware"], **{t: R[f"fig7_threshold_{t:g}"] for t in THRESHOLDS[1:]}},
                 out / "fig7_thresholds.png")
    figures.fig8({k: R[f"fig8_{k}"] for k in ("nominal", "maximise", "minimise")}, out / "fig8_compliance_torus.png")
    figures.fig9(R["fig9_switching"], out / "fig9_compliance_switching.png")
    figures.sec42({k: R[f"sec42_{k}"] for k in ("nominal", "minimised", "maximised")},
                  out / "sec42_table4_compliance.png")
    N = _numbers(R, maps_info)
    wall = time.perf_counter() - t0
    N["total_wall_time_s"] = wall
    (out / "results.json").write_text(json.dumps(N, indent=2, default=_json_default))
    (out / "report.md").write_text(_report(N, wall))
    return N


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    raise TypeError(type(o))
