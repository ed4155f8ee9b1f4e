"""Paper §4.2's hardware experiment, simulated: a 50 g mass hung on the Table 4 robot's tip at the nominal,
minimised and maximised σ_C configurations (the final poses of sec42.py's runs), solved exactly with the loaded
model (``solve(..., tip_force=...)``, ctr_core/kinematics/loaded.py) with the actuators held, as the motors were.

Two load directions: the most compliant one (the right singular vector of C_f for σ_C, the paper's prediction
σ_C · m g assumes it), and gravity.  The paper puts gravity along the base frame's y axis ("vertically in the
world frame"); its sign is not given, so both signs are solved and −y is reported in the table.
"""

from __future__ import annotations

import numpy as np

from ctr_core import presets, solve

from .common import MM
from .plotting import plt, save
from .sec42 import MODES, TRAVELS_MM

FIGURE = (
    "sec42_hanging_mass.png",
    "§4.2 50 g on the tip: exact deflection beside the paper's prediction and measurement",
)
MASS_KG = 0.050
G = 9.81  # m/s²
PAPER = {  # mm: predicted σ_C · m g, and measured (mean, standard deviation over 5)
    "predicted_mm": {"nominal": 15.9, "minimised": 12.1, "maximised": 33.3},
    "measured_mm": {"nominal": (13.5, 1.2), "minimised": (11.8, 0.4), "maximised": (27.8, 2.0)},
}
GRAVITY = {"-y": np.array([0.0, -1.0, 0.0]), "+y": np.array([0.0, 1.0, 0.0])}


def runs() -> list:
    return []  # the poses are the final ones of sec42.py's runs


def _deflection(tubes, q, f) -> dict:
    """The exact deflection [mm] under the tip force f [N] at q, or why there is none."""
    try:
        ld = solve(tubes, q, tip_force=f)
    except ValueError as exc:
        return {"deflection_mm": None, "vector_mm": None, "why": str(exc)}
    d = np.asarray(ld.deflection) * MM
    return {"deflection_mm": float(np.linalg.norm(d)), "vector_mm": d.tolist(), "newton_iterations": ld.iterations}


_CACHE: dict = {}


def numbers(R: dict) -> dict:
    key = tuple(np.asarray(R[f"sec42_{name}"].log["q_model"][-1], float).tobytes() for name, _ in MODES)
    if key not in _CACHE:  # plot() and numbers() both need them: the loaded solves run once
        _CACHE.clear()
        _CACHE[key] = _numbers(R)
    return _CACHE[key]


def _travel_key(R: dict) -> tuple[str, float]:
    """The shorter-travel maximise run (sec42.py) whose final σ_C is nearest the paper's 67.8 mm/N."""
    best = None
    for t in TRAVELS_MM[:-1]:
        key = f"sec42_maximised_travel_{t:g}"
        if key in R:
            sc = R[key].summary["final_sigma_c_mm_per_n"]
            if best is None or abs(sc - 67.8) < abs(best[2] - 67.8):
                best = (key, t, sc)
    return (best[0], best[1]) if best else (None, None)


def _numbers(R: dict) -> dict:
    t4 = presets.get("table4")
    weight = MASS_KG * G
    out = {}
    tkey, travel = _travel_key(R)
    poses = [(name, f"sec42_{name}") for name, _ in MODES] + ([("maximised, shorter travel", tkey)] if tkey else [])
    for name, run_key in poses:
        q = np.asarray(R[run_key].log["q_model"][-1], float)
        st = solve(t4, q)
        U, s, Vt = np.linalg.svd(st.compliance_force)
        v = Vt[0] * (1.0 if Vt[0] @ GRAVITY["-y"] >= 0 else -1.0)  # the most compliant force direction
        row = {
            "sigma_c_mm_per_n": float(s[0] * MM),
            "most_compliant_direction": v.tolist(),
            "angle_to_y_deg": float(np.degrees(np.arccos(min(1.0, abs(v[1]))))),
            "linear_mm": float(s[0] * weight * MM),
            "run": run_key,
            "most_compliant": _deflection(t4, q, weight * v),
        }
        for key, gdir in GRAVITY.items():
            row[f"gravity{key}"] = _deflection(t4, q, weight * gdir)
            row[f"gravity{key}"]["linear_mm"] = float(np.linalg.norm(st.compliance_force @ (weight * gdir)) * MM)
        out[name] = row
    return {
        "sec42_load": {
            "mass_kg": MASS_KG,
            "g_m_per_s2": G,
            "force_n": weight,
            "configurations": out,
            "shorter_travel_r_max_mm": travel,
        }
    }


def _mm(v) -> str:
    return "snaps" if v is None else f"{v:.1f}"


def rows(N: dict) -> list[str]:
    c = N["sec42_load"]["configurations"]
    out = []
    for name, _ in MODES:
        r = c[name]
        pred = PAPER["predicted_mm"][name]
        mean, sd = PAPER["measured_mm"][name]
        out.append(
            f"| §4.2 50 g on the tip, {name}: exact deflection along the most compliant direction / along gravity "
            f"(−y) | {_mm(r['most_compliant']['deflection_mm'])} / {_mm(r['gravity-y']['deflection_mm'])} mm "
            f"| predicted {pred} mm, measured {mean} ± {sd} mm | linear σ_C·mg = {r['linear_mm']:.1f} mm; "
            f"σ_C direction {r['angle_to_y_deg']:.0f}° from y; gravity +y: {_mm(r['gravity+y']['deflection_mm'])} mm |"
        )
    r = c.get("maximised, shorter travel")
    if r is not None:
        t = N["sec42_load"]["shorter_travel_r_max_mm"]
        mean, sd = PAPER["measured_mm"]["maximised"]
        out.append(
            f"| §4.2 50 g, maximised with r_max = {t:g} mm (σ_C {r['sigma_c_mm_per_n']:.1f} mm/N, the travel run "
            f"nearest the paper's 67.8): most compliant / gravity (−y) | {_mm(r['most_compliant']['deflection_mm'])} "
            f"/ {_mm(r['gravity-y']['deflection_mm'])} mm | predicted 33.3 mm, measured {mean} ± {sd} mm | linear "
            f"σ_C·mg = {r['linear_mm']:.1f} mm |"
        )
    return out


def notes(N: dict) -> list[str]:
    c = N["sec42_load"]["configurations"]
    names = [k for k, _ in MODES]
    exact = {k: c[k]["most_compliant"]["deflection_mm"] for k in names}
    lin = {k: c[k]["linear_mm"] for k in names}
    parts = []
    for k in names:
        if exact[k] is None:
            parts.append(f"{k}: the robot snaps under the load")
        else:
            parts.append(f"{k} {exact[k]:.1f} mm against the linear {lin[k]:.1f} mm ({exact[k] / lin[k] - 1:+.0%})")
    measured = [PAPER["measured_mm"][k][0] for k in names]
    order = "cannot be compared (a configuration snaps)"
    if all(exact[k] is not None for k in names):
        same = list(np.argsort([exact[k] for k in names])) == list(np.argsort(measured))
        order = "is the same as in the measurement" if same else "differs from the measurement's"
    gaps = ", ".join(
        f"{(m - PAPER['predicted_mm'][k]) / PAPER['predicted_mm'][k]:+.0%}" for k, m in zip(names, measured)
    )
    return [
        "- **§4.2 hanging mass.** The exact loaded equilibrium (actuators held, force at the tip) against the "
        f"linear σ_C·mg of the same pose: {'; '.join(parts)}. The paper measured {gaps} against its own "
        f"predictions. The order of our three exact deflections {order}. Our maximised configuration (r_max = "
        "100 mm) is not the paper's: its σ_C depends on the travel assumed (the §4.2 σ_C rows), and the row "
        "with the shorter travel whose σ_C is nearest the paper's is the fairer comparison. In the experiment "
        "the mass hung about 4 mm from the tip."
    ]


def plot(R: dict, path) -> str:
    N = numbers(R)["sec42_load"]["configurations"]
    names = list(N)  # nominal, minimised, maximised (r_max = 100 mm) and the shorter-travel maximised pose
    paper_of = {k: k if k in PAPER["predicted_mm"] else "maximised" for k in names}
    x = np.arange(len(names))
    w = 0.16
    fig, ax = plt.subplots(figsize=(8, 4.5))

    def val(v):
        return np.nan if v is None else v

    series = [
        ("paper: predicted σ_C·mg", [PAPER["predicted_mm"][paper_of[k]] for k in names], None, "#bbbbbb"),
        (
            "paper: measured (mean ± sd)",
            [PAPER["measured_mm"][paper_of[k]][0] for k in names],
            [PAPER["measured_mm"][paper_of[k]][1] for k in names],
            "#555555",
        ),
        ("ours: linear σ_C·mg", [N[k]["linear_mm"] for k in names], None, "#9ecae1"),
        (
            "ours: exact, most compliant direction",
            [val(N[k]["most_compliant"]["deflection_mm"]) for k in names],
            None,
            "#3182bd",
        ),
        ("ours: exact, gravity −y", [val(N[k]["gravity-y"]["deflection_mm"]) for k in names], None, "#e6550d"),
    ]
    for j, (label, ys, err, colour) in enumerate(series):
        ax.bar(x + (j - 2) * w, ys, w, yerr=err, capsize=3, label=label, color=colour)
    travel = numbers(R)["sec42_load"]["shorter_travel_r_max_mm"]
    labels = [f"maximised\nr_max = {travel:g} mm" if k not in PAPER["predicted_mm"] else k for k in names]
    ax.set_xticks(x, labels)
    ax.set_ylabel("tip deflection under 50 g [mm]")
    ax.set_title("§4.2 Table 4 robot at (50, 0, 100) mm, actuators held")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(axis="y", alpha=0.3)
    return save(fig, path)
