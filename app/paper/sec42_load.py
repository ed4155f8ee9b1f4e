"""Paper §4.2's hardware experiment, simulated: a 50 g mass hung on the Table 4 robot at the nominal, minimised
and maximised σ_C configurations (the final poses of sec42.py's runs), solved exactly with the loaded model
(``solve(..., tip_force=..., load_from_tip=...)``, ctr_core/kinematics/loaded.py) with the actuators held, as the
motors were.

Where the mass hung: "we hung a 50 g mass approximately 4 mm from the tip of the inner tube", so the force acts
4 mm of arc back from the tip; the tip load is solved too, beside it.  Which way it pulled: "vertically in the
world frame", which the paper's Fig. 14 puts along the base frame's y axis without a sign, so both signs are solved
and −y is the headline.  The paper's own prediction is linear, σ_C · m g along the most compliant direction; we
report it from our σ_C beside the exact deflections.  The configurations are those at the inferred travel
(sec42.py), with the default-travel ones kept, labelled.
"""

from __future__ import annotations

import numpy as np

from ctr_core import presets, solve

from .common import MM
from .plotting import plt, save
from .sec42 import MODES, inferred_travel

FIGURE = (
    "sec42_hanging_mass.png",
    "§4.2 50 g hung 4 mm from the tip: exact deflection beside the paper's prediction and measurement",
)
MASS_KG = 0.050
G = 9.81  # m/s²
LOAD_POINT_MM = 4.0  # "approximately 4 mm from the tip of the inner tube"
PAPER = {  # mm: predicted σ_C · m g, and measured (mean, standard deviation over 5)
    "predicted_mm": {"nominal": 15.9, "minimised": 12.1, "maximised": 33.3},
    "measured_mm": {"nominal": (13.5, 1.2), "minimised": (11.8, 0.4), "maximised": (27.8, 2.0)},
}
GRAVITY = {"-y": np.array([0.0, -1.0, 0.0]), "+y": np.array([0.0, 1.0, 0.0])}
GROUPS = (("at_inferred_travel", "_inferred"), ("at_default_travel", ""))


def runs() -> list:
    return []  # the poses are the final ones of sec42.py's runs


def _deflection(tubes, q, f, at_mm: float) -> dict:
    """The exact tip deflection [mm] under the force f [N] at_mm from the tip, at q; or why there is none."""
    try:
        ld = solve(tubes, q, tip_force=f, load_from_tip=at_mm / MM)
    except ValueError as exc:
        return {"deflection_mm": None, "vector_mm": None, "why": str(exc)}
    d = np.asarray(ld.deflection) * MM
    return {"deflection_mm": float(np.linalg.norm(d)), "vector_mm": d.tolist(), "newton_iterations": ld.iterations}


def _configuration(t4, q, run_key: str) -> dict:
    weight = MASS_KG * G
    st = solve(t4, q)
    _U, s, Vt = np.linalg.svd(st.compliance_force)
    v = Vt[0] * (1.0 if Vt[0] @ GRAVITY["-y"] >= 0 else -1.0)  # the most compliant force direction
    row = {
        "run": run_key,
        "sigma_c_mm_per_n": float(s[0] * MM),
        "most_compliant_direction": v.tolist(),
        "angle_to_y_deg": float(np.degrees(np.arccos(min(1.0, abs(v[1]))))),
        "linear_mm": float(s[0] * weight * MM),  # the paper's prediction σ_C · m g, from our σ_C
    }
    for where, at in (("at_tip", 0.0), ("at_load_point", LOAD_POINT_MM)):
        row[where] = {"most_compliant": _deflection(t4, q, weight * v, at)}
        for key, gdir in GRAVITY.items():
            row[where][f"gravity{key}"] = _deflection(t4, q, weight * gdir, at)
    row["deflection_mm"] = row["at_load_point"]["gravity-y"]["deflection_mm"]  # the headline: 4 mm back, −y
    return row


_CACHE: dict = {}


def numbers(R: dict) -> dict:
    key = tuple(
        np.asarray(R[f"sec42_{name}{suffix}"].log["q_model"][-1], float).tobytes()
        for name, _ in MODES
        for _g, suffix in GROUPS
    )
    if key not in _CACHE:  # plot() and numbers() both need them: the loaded solves run once
        _CACHE.clear()
        _CACHE[key] = _numbers(R)
    return _CACHE[key]


def _numbers(R: dict) -> dict:
    t4 = presets.get("table4")
    out = {
        "mass_kg": MASS_KG,
        "g_m_per_s2": G,
        "force_n": MASS_KG * G,
        "load_point_mm_from_tip": LOAD_POINT_MM,
    }
    for group, suffix in GROUPS:
        out[group] = {
            name: _configuration(t4, np.asarray(R[f"sec42_{name}{suffix}"].log["q_model"][-1], float), f"sec42_{name}")
            for name, _ in MODES
        }
    return {"sec42_load": out}


def _mm(v) -> str:
    return "snaps" if v is None else f"{v:.1f}"


def _vs_measured(v, name: str) -> str:
    if v is None:
        return "—"
    mean, sd = PAPER["measured_mm"][name]
    return f"{(v - mean) / mean * 100:+.0f} % ({(v - mean) / sd:+.1f} sd)"


def rows(N: dict) -> list[str]:
    L = N["sec42_load"]
    travel = N.get("sec42", {}).get("inferred_travel_mm")
    out = []
    for name, _ in MODES:
        r = L["at_inferred_travel"][name]
        mean, sd = PAPER["measured_mm"][name]
        ex = r["at_load_point"]["gravity-y"]["deflection_mm"]
        out.append(
            f"| §4.2 50 g hung {LOAD_POINT_MM:g} mm from the tip, {name}, r_max = {travel} mm (inferred): exact tip "
            f"deflection, gravity −y / +y | {_mm(ex)} / {_mm(r['at_load_point']['gravity+y']['deflection_mm'])} mm "
            f"| measured {mean} ± {sd} mm (predicted {PAPER['predicted_mm'][name]}) | {_vs_measured(ex, name)} "
            f"against the measurement; on the tip instead: {_mm(r['at_tip']['gravity-y']['deflection_mm'])} mm; "
            f"linear σ_C·mg = {r['linear_mm']:.1f} mm (the paper's method, our σ_C) |"
        )
    for name, _ in MODES:
        r = L["at_default_travel"][name]
        mean, sd = PAPER["measured_mm"][name]
        ex = r["at_load_point"]["gravity-y"]["deflection_mm"]
        out.append(
            f"| §4.2 50 g {LOAD_POINT_MM:g} mm from the tip, {name}, default travel (assumed 100 mm): exact, −y | "
            f"{_mm(ex)} mm | measured {mean} ± {sd} mm | {_vs_measured(ex, name)}; linear σ_C·mg = "
            f"{r['linear_mm']:.1f} mm |"
        )
    return out


def notes(N: dict) -> list[str]:
    L = N["sec42_load"]["at_inferred_travel"]
    names = [k for k, _ in MODES]
    parts = []
    for k in names:
        ex = L[k]["at_load_point"]["gravity-y"]["deflection_mm"]
        mean, sd = PAPER["measured_mm"][k]
        pred = PAPER["predicted_mm"][k]
        within = "within" if ex is not None and abs(ex - mean) <= sd else "outside"
        parts.append(
            f"{k} {_mm(ex)} mm against {mean} ± {sd} mm measured ({within} one standard deviation; the paper's "
            f"linear prediction {pred} mm, ours {L[k]['linear_mm']:.1f})"
        )
    mx = L["maximised"]
    tip, back = mx["at_tip"]["gravity-y"]["deflection_mm"], mx["at_load_point"]["gravity-y"]["deflection_mm"]
    why = ""
    if tip is not None and back is not None:
        why = (
            f" In the maximised configuration the linear σ_C·mg is {mx['linear_mm']:.1f} mm; the exact equilibrium "
            f"with the load on the tip is {tip:.1f} mm ({tip / mx['linear_mm'] - 1:+.0%}: at 0.49 N the soft robot "
            f"is already past the linear range), and with the load {LOAD_POINT_MM:g} mm back {back:.1f} mm "
            f"(a further {back / tip - 1:+.0%}: the shorter lever arm)."
        )
    return [
        f"- **§4.2 hanging mass.** The exact loaded equilibrium, actuators held, with the 50 g hung "
        f"{LOAD_POINT_MM:g} mm from the tip as the paper hung it, along −y, at the inferred travel: "
        f"{'; '.join(parts)}. The paper's linear prediction overstates the soft configuration's deflection most "
        f"(33.3 mm against 27.8 measured).{why} This goes beyond the paper, which compares its linear "
        "predictions with the measurements and does not explain the gap: the exact model accounts for it."
    ]


def plot(R: dict, path) -> str:
    L = numbers(R)["sec42_load"]["at_inferred_travel"]
    names = [k for k, _ in MODES]
    x = np.arange(len(names))
    w = 0.16
    fig, ax = plt.subplots(figsize=(8, 4.5))

    def val(v):
        return np.nan if v is None else v

    series = [
        ("paper: predicted σ_C·mg", [PAPER["predicted_mm"][k] for k in names], None, "#bbbbbb"),
        (
            "paper: measured (mean ± sd)",
            [PAPER["measured_mm"][k][0] for k in names],
            [PAPER["measured_mm"][k][1] for k in names],
            "#555555",
        ),
        ("ours: linear σ_C·mg", [L[k]["linear_mm"] for k in names], None, "#9ecae1"),
        (
            "ours: exact, on the tip, −y",
            [val(L[k]["at_tip"]["gravity-y"]["deflection_mm"]) for k in names],
            None,
            "#3182bd",
        ),
        (
            f"ours: exact, {LOAD_POINT_MM:g} mm from the tip, −y",
            [val(L[k]["at_load_point"]["gravity-y"]["deflection_mm"]) for k in names],
            None,
            "#e6550d",
        ),
    ]
    for j, (label, ys, err, colour) in enumerate(series):
        ax.bar(x + (j - 2) * w, ys, w, yerr=err, capsize=3, label=label, color=colour)
    ax.set_xticks(x, names)
    ax.set_ylabel("tip deflection under 50 g [mm]")
    travel = inferred_travel(R)[0]
    ax.set_title(f"§4.2 Table 4 robot at (50, 0, 100) mm, actuators held, r_max = {travel:g} mm (inferred)")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(axis="y", alpha=0.3)
    return save(fig, path)
