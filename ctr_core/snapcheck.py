"""Can a tube set snap at all in its joint range?  A design check for the tube-set editor (app/live/view/viewer.py) and
``POST /api/robot/check``.

Snapping needs enough coupled precurvature: the longer the tubes' curved parts overlap, the lower S goes as the
tubes are rotated against each other (docs/model.md §3.3).  Where in the joint range that is depends on the
design (for the Table 4 robot it is not at the longest exposed lengths), so the check:

- evaluates S over the relative tip angles (θ_2 for two tubes, the (θ_2, θ_3) map for three, every pair of
  relative angles with the others at 0 for more; ctr_core/maps.py) on a grid of exposed lengths r within the
  limits (R_POINTS per tube for up to three tubes, R_SAMPLES seeded random r for more), then on a finer angle
  grid at the worst r found, and reports the minimum: S ≤ 0 anywhere means the set snaps in its joint range;
- for two tubes, the closed form of docs/model.md §3.3 at that r: the coupled length L of the curved overlap, its
  critical length L_c (λ tan λ = L/ℓ_eff with λ = √c L, ℓ_eff the transmission), and S(θ_L = π);
- and the same at the longest exposed lengths (r = r_max, shortened together if the tubes cannot give it).

A grid search, not a proof: a snapping region narrower than the grid can be missed.  Units: SI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .joints import JointLimits, beta_from_r, check_joints
from .maps import relative_angle_map
from .tubes import LEN, as_tube_set

RESOLUTION = {2: 361, 3: 61}  # grid points per relative angle at the worst r; 31 for each pair of more tubes
PAIR_RESOLUTION = 31
COARSE = {2: 73, 3: 21}  # … over the r grid; 11 for each pair of more tubes
COARSE_PAIR = 11
R_POINTS = 5  # exposed lengths per tube on the grid (up to three tubes)
R_SAMPLES = 40  # random exposed lengths for more tubes


@dataclass(frozen=True)
class AtR:
    """S over the relative tip angles at one set of exposed lengths."""

    r: np.ndarray  # (N,) the exposed lengths [m]
    min_stability: float  # min S over the relative angles there
    angles_at_min: np.ndarray  # (N−1,) the relative tip angles θ_2 … θ_N of that minimum [rad]
    unstable_fraction: float  # of the relative-angle samples with S ≤ 0 (or a conjugate point)
    two_tube: dict | None  # the §3.3 closed form (two tubes): L, L_c, λ, S(π), ℓ_eff [m]

    @property
    def can_snap(self) -> bool:
        return self.unstable_fraction > 0 or self.min_stability <= 0

    def text(self, where: str) -> str:
        r = ", ".join(f"{v * 1e3:.1f}" for v in self.r)
        ang = ", ".join(f"{math.degrees(a):.0f}°" for a in self.angles_at_min)
        out = f"{where} r = ({r}) mm: min S = {self.min_stability:.3f} at θ = ({ang})"
        out += f", {self.unstable_fraction:.0%} of the relative angles unstable." if self.can_snap else ", stable."
        t = self.two_tube
        if t is None:
            return out
        if t["coupled_length_m"] <= 0:
            return out + " Two tubes: their curved parts do not overlap above the plate (no coupling)."
        return out + (
            f" Two tubes (closed form): coupled curved length L = {t['coupled_length_m'] * 1e3:.1f} mm, critical "
            f"L_c = {t['critical_length_m'] * 1e3:.1f} mm (transmission ℓ_eff = {t['l_eff_m'] * 1e3:.1f} mm), "
            f"S(θ = 180°) = {t['stability_at_pi']:.3f}: " + ("snaps." if t["snaps"] else "snap-free.")
        )


@dataclass(frozen=True)
class SnapCheck:
    worst: AtR  # at the exposed lengths where S went lowest
    longest: AtR  # at the longest exposed lengths
    r_checked: int  # exposed-length combinations evaluated
    can_snap: bool  # some pose checked is unstable

    def summary(self) -> str:
        """A paragraph for the editor (mm, degrees)."""
        head = (
            "**It can snap** in its joint range."
            if self.can_snap
            else f"**Snap-free** at all {self.r_checked} exposed-length combinations checked."
        )
        return f"{head} {self.worst.text('Lowest S at')} {self.longest.text('At the longest exposed lengths')}"


def _min_over_angles(ts, r, res_n: dict, res_pair: int) -> AtR | None:
    """S over the relative angles at r (None if the tubes cannot give r)."""
    n = ts.n
    if n == 2:
        pairs = [(2,)]
    elif n == 3:
        pairs = [(2, 3)]
    else:
        pairs = [(j, k) for j in range(2, n + 1) for k in range(j + 1, n + 1)]
    best, best_angles, unstable, count = math.inf, np.zeros(n - 1), 0, 0
    for pair in pairs:
        try:
            m = relative_angle_map(ts, r, resolution=res_n.get(n, res_pair), pair=pair)
        except ValueError:
            return None
        S = np.where(np.isfinite(m.stability), m.stability, np.inf)
        k = np.unravel_index(int(np.argmin(S)), S.shape)
        if S[k] < best:
            best = float(S[k])
            best_angles = np.zeros(n - 1)
            best_angles[pair[0] - 2] = m.theta2[k[0]]
            if len(pair) == 2:
                best_angles[pair[1] - 2] = m.theta3[k[1]]
        unstable += int(np.sum(~m.stable))
        count += m.stable.size
    r = np.asarray(r, dtype=np.float64).copy()
    return AtR(r, best, best_angles, unstable / count, two_tube_closed_form(ts, r) if n == 2 else None)


def longest_exposure(tubes, limits: JointLimits) -> np.ndarray:
    """r (N,) [m]: the limits' r_max, all scaled down together until the tubes can give it (tube lengths)."""
    ts = as_tube_set(tubes)
    r = np.asarray(limits.r_max, dtype=np.float64).copy()
    lens = ts.params[:, LEN].copy()
    for _ in range(200):
        code, _bad = check_joints(lens, np.r_[np.zeros(ts.n), r])
        if code == 0:
            return r
        r *= 0.98
    raise ValueError("no exposed lengths within the limits fit these tubes")


def two_tube_closed_form(tubes, r) -> dict:
    """docs/model.md §3.3 for two tubes at exposed lengths r (2,) [m]."""
    ts = as_tube_set(tubes)
    t1, t2 = ts.tubes
    k1b, k2b = t1.bending_stiffness, t2.bending_stiffness
    k1t, k2t = t1.torsional_stiffness, t2.torsional_stiffness
    c = t1.curvature * t2.curvature * (k1b * k2b / (k1b + k2b)) * (1 / k1t + 1 / k2t)
    beta = beta_from_r(ts.params[:, LEN].copy(), np.asarray(r, dtype=np.float64))
    starts = [beta[i] + ts.tubes[i].straight_length for i in range(2)]
    ends = [beta[i] + ts.tubes[i].length for i in range(2)]
    s_a = max(0.0, *starts)
    L = max(min(ends) - s_a, 0.0)
    ell = [s_a - beta[0], s_a - beta[1]]
    l_eff = (ell[0] * k2t + ell[1] * k1t) / (k1t + k2t)
    rc = math.sqrt(c) if c > 0 else 0.0
    lam = rc * L
    if rc == 0.0:
        Lc = math.inf
    elif l_eff > 0:
        Lc = math.atan(1.0 / (rc * l_eff)) / rc
    else:
        Lc = math.pi / (2 * rc)
    S_pi = math.cos(lam) - ((l_eff / L) * lam * math.sin(lam) if L > 0 else 0.0)
    return {
        "c_per_m2": c,
        "coupled_length_m": L,
        "critical_length_m": Lc,
        "lambda": lam,
        "l_eff_m": l_eff,
        "stability_at_pi": S_pi,
        "snaps": bool(L > Lc),
    }


def snap_check(tubes, limits: JointLimits) -> SnapCheck:
    """See the module docstring."""
    ts = as_tube_set(tubes)
    n = ts.n
    if n < 2:
        raise ValueError("one tube cannot snap (nothing to rotate against)")
    lo, hi = np.asarray(limits.r_min, float), np.asarray(limits.r_max, float)
    if n <= 3:
        axes = [np.linspace(lo[i], hi[i], R_POINTS) for i in range(n)]
        grid = np.array(np.meshgrid(*axes, indexing="ij")).reshape(n, -1).T
    else:
        grid = np.random.default_rng(0).uniform(lo, hi, size=(R_SAMPLES, n))
    longest = longest_exposure(ts, limits)
    worst_r, worst_s, checked = longest, math.inf, 0
    for r in np.vstack([grid, longest[None, :]]):
        a = _min_over_angles(ts, r, COARSE, COARSE_PAIR)
        if a is None:
            continue
        checked += 1
        if a.min_stability < worst_s:
            worst_r, worst_s = r, a.min_stability
    worst = _min_over_angles(ts, worst_r, RESOLUTION, PAIR_RESOLUTION)
    at_longest = _min_over_angles(ts, longest, RESOLUTION, PAIR_RESOLUTION)
    return SnapCheck(worst, at_longest, checked, worst.can_snap or at_longest.can_snap or worst_s <= 0)
