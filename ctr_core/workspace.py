"""The workspace of a tube set in the (R, z) half-plane, and how much of it instability avoidance can use.

Only the relative tip angles θ_i = ψ_iL − ψ_1L (i = 2 … N, periodic) and the exposed lengths r matter for S, σ_C
and the tip's R = √(x² + y²) and z (a common rotation turns the robot about z).  So the configuration space is
covered by a grid: ``angles`` points per relative angle over [−π, π) and ``lengths`` points per exposed length
within the joint limits (5-dimensional for three tubes).  Each configuration is solved once (S, the tip, σ_C:
docs/model.md §3, §6), and each (R, z) cell of side ``cell`` is:

- **reachable**: some configuration in the limits puts the tip in it;
- **stable**: some configuration with S ≥ S* (and no conjugate point) does;
- **connected**: some stable configuration does that is joined to home through stable configurations: grid
  neighbours (one step along one axis; the angles wrap around) both stable.  Where the stability-aware controller
  can drive the tip from home without a snap.  Home is the grid node nearest ``simulate.home``;
- with the **σ_C range** (min, max) over its connected configurations, and a **witness**: the stable configuration
  in it with the highest S, in the project's q convention (ψ_1L = 0).

A grid, so "connected" is judged at its resolution: a stable corridor narrower than a grid step is missed, and an
unstable sliver narrower than one is stepped over (README: the convergence of the areas with the grid).

:func:`traditional_scale` gives the traditional snap-free design of a tube set: every precurvature scaled by the
largest c ≤ 1 for which ``snapcheck.snap_check`` finds no unstable configuration in the joint range.
Units: SI (m, rad, m/N) throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from .joints import JointLimits, check_joints
from .kinematics import DEFAULT_STEP, SKIP_TIP, WANT_COMPLIANCE, WANT_STABILITY, kernel
from .simulate import home
from .tubes import LEN, TubeSet, as_tube_set

__all__ = ["Grid", "grid_for", "solve_block", "classify", "Workspace", "traditional_scale", "scaled"]

ANGLES = 36  # points per relative tip angle (10°)
LENGTHS = 14  # points per exposed length (README: 1 mm cells change the areas by ≤ 1.1 % at 14, up to 2.8 % at 10)
MAX_CONFIGS = 20_000_000


@dataclass(frozen=True)
class Grid:
    """The configuration grid: ``thetas`` (A,) [rad] for each relative angle, ``r_axes`` (N, L) [m]."""

    thetas: np.ndarray
    r_axes: np.ndarray

    @property
    def n(self) -> int:
        return self.r_axes.shape[0]

    @property
    def shape(self) -> tuple:
        """(A,)·(N−1) + (L,)·N: the angle axes first, then the exposed lengths."""
        return (len(self.thetas),) * (self.n - 1) + (self.r_axes.shape[1],) * self.n

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def r_combos(self) -> np.ndarray:
        """(L^N, N) [m]: every combination of exposed lengths, the last tube's fastest (C order)."""
        mesh = np.meshgrid(*self.r_axes, indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=1)

    def q_of(self, flat: int) -> np.ndarray:
        """The configuration (2N,) [ψ_1L = 0, θ_2 … θ_N, r_1 … r_N] of a flat index into :meth:`shape` order."""
        idx = np.unravel_index(int(flat), self.shape)
        n = self.n
        psi = [0.0] + [float(self.thetas[i]) for i in idx[: n - 1]]
        r = [float(self.r_axes[i, j]) for i, j in enumerate(idx[n - 1 :])]
        return np.array(psi + r)


def grid_for(tubes, limits: JointLimits, angles: int = ANGLES, lengths: int = LENGTHS) -> Grid:
    ts = as_tube_set(tubes)
    if ts.n < 2:
        raise ValueError("a workspace needs at least two tubes (one tube has one configuration per length)")
    if not (isinstance(angles, int) and angles >= 4 and isinstance(lengths, int) and lengths >= 2):
        raise ValueError("angles must be an integer >= 4 and lengths an integer >= 2")
    thetas = np.linspace(-math.pi, math.pi, angles, endpoint=False)
    r_axes = np.array([np.linspace(lo, hi, lengths) for lo, hi in zip(limits.r_min, limits.r_max)])
    g = Grid(thetas, r_axes)
    if g.size > MAX_CONFIGS:
        raise ValueError(
            f"{g.size:,} configurations ({angles} angles^{ts.n - 1} × {lengths} lengths^{ts.n}) exceed "
            f"{MAX_CONFIGS:,}: use fewer points per axis (a {ts.n}-tube robot has {2 * ts.n - 1} dimensions)"
        )
    return g


@njit(cache=True, nogil=True)
def _block(P, r_block, thetas, threshold, h_max):
    """Every angle combination at each exposed-length combination of ``r_block`` (m, N): S, σ_C (NaN unless
    S ≥ threshold), R, z, and whether the configuration is valid (the tubes can give r, a finite solve)."""
    n = P.shape[0]
    A = thetas.shape[0]
    k_ang = A ** (n - 1)
    m = r_block.shape[0]
    S = np.full((m, k_ang), np.nan, np.float32)
    sig = np.full((m, k_ang), np.nan, np.float32)
    R = np.full((m, k_ang), np.nan, np.float32)
    z = np.full((m, k_ang), np.nan, np.float32)
    ok = np.zeros((m, k_ang), np.bool_)
    lens = P[:, LEN].copy()
    q = np.zeros(2 * n)
    for a in range(m):
        for i in range(n):
            q[n + i] = r_block[a, i]
        for i in range(n):
            q[i] = 0.0
        code, _bad = check_joints(lens, q)
        if code != 0:
            continue
        steps = kernel(P, q, h_max, 0.0, np.int64(WANT_STABILITY | SKIP_TIP), np.empty(0, np.int64), 1e-6).steps
        for k in range(k_ang):
            rest = k
            for i in range(n - 1, 0, -1):  # the last tube's angle fastest (C order)
                q[i] = thetas[rest % A]
                rest //= A
            # one solve with σ_C (S and the tip come with it): cheaper than a stability solve and a second one
            # for the stable configurations once more than half are stable (bench/workspace.py)
            sol = kernel(P, q, h_max, 0.0, np.int64(WANT_COMPLIANCE), steps, 1e-6)
            if sol.code != 0:
                continue
            p = sol.tip_position
            if not (np.isfinite(sol.S) and np.isfinite(p[0]) and np.isfinite(p[1]) and np.isfinite(p[2])):
                continue
            ok[a, k] = True
            S[a, k] = sol.S if sol.min_det > 0.0 else -abs(sol.S) - 1.0  # a conjugate point: never stable
            R[a, k] = math.sqrt(p[0] * p[0] + p[1] * p[1])
            z[a, k] = p[2]
            if sol.min_det > 0.0 and sol.S >= threshold:
                sig[a, k] = sol.sigma_c
    return S, sig, R, z, ok


def solve_block(tubes, r_block, thetas, threshold: float, max_step: float = DEFAULT_STEP) -> dict:
    """One task's configurations: each exposed-length combination of ``r_block`` (m, N) [m] at every angle
    combination of ``thetas`` (A,) [rad].  Returns arrays (m, A^(N−1)): ``S``, ``sigma_c`` [m/N], ``R``, ``z``
    [m] (float32) and ``ok`` (valid configurations); σ_C only where S ≥ ``threshold``."""
    ts = as_tube_set(tubes)
    S, sig, R, z, ok = _block(
        ts.params, np.ascontiguousarray(r_block, np.float64), np.asarray(thetas, np.float64), threshold, max_step
    )
    return {"S": S, "sigma_c": sig, "R": R, "z": z, "ok": ok}


@njit(cache=True, nogil=True)
def _flood(stable, shape, periodic, start):
    """The configurations joined to ``start`` through grid neighbours that are both stable (flat C-order grid of
    ``shape``; axes with ``periodic`` wrap around)."""
    total = stable.shape[0]
    seen = np.zeros(total, np.bool_)
    if not stable[start]:
        return seen
    d = shape.shape[0]
    strides = np.ones(d, np.int64)
    for i in range(d - 2, -1, -1):
        strides[i] = strides[i + 1] * shape[i + 1]
    stack = np.empty(total, np.int64)
    top = 0
    stack[top] = start
    top += 1
    seen[start] = True
    while top > 0:
        top -= 1
        f = stack[top]
        for ax in range(d):
            c = (f // strides[ax]) % shape[ax]
            for step in (-1, 1):
                nc = c + step
                if nc < 0 or nc >= shape[ax]:
                    if not periodic[ax]:
                        continue
                    nc = nc % shape[ax]
                g = f + (nc - c) * strides[ax]
                if stable[g] and not seen[g]:
                    seen[g] = True
                    stack[top] = g
                    top += 1
    return seen


@dataclass(frozen=True)
class Workspace:
    """The (R, z) cells (nR, nz) of side ``cell`` [m] from R = 0 and z = ``z0``, and the counts behind them."""

    cell: float
    z0: float
    threshold: float
    reachable: np.ndarray  # (nR, nz) bool
    stable: np.ndarray
    connected: np.ndarray
    sigma_min: np.ndarray  # (nR, nz) [m/N] over the connected configurations (NaN: none)
    sigma_max: np.ndarray
    witness: np.ndarray  # (nR, nz, 2N) the stable configuration with the highest S (NaN: not stable)
    witness_S: np.ndarray  # (nR, nz)
    home_stable: bool  # home itself is stable (else nothing is connected)
    configurations: int  # valid configurations solved
    stable_configurations: int
    connected_configurations: int
    witness_Rz: np.ndarray | None = None  # (nR, nz, 2) [m] the witness's tip (R, z) (NaN: not stable)

    @property
    def R_centres(self) -> np.ndarray:
        return (np.arange(self.reachable.shape[0]) + 0.5) * self.cell

    @property
    def z_centres(self) -> np.ndarray:
        return self.z0 + (np.arange(self.reachable.shape[1]) + 0.5) * self.cell

    def weights(self, cls: str) -> np.ndarray:
        """(nR, nz): 1 for a cell of the class inside it, ½ for one on its edge (a 4-neighbour outside): the
        boundary runs through an edge cell, which a class's region covers half of on average.  So the areas
        converge with the cell as h² rather than h (counting edge cells whole adds half a cell per cell of
        boundary); at R = 0 the axis is no edge."""
        m = getattr(self, cls)
        pad = np.pad(m, 1, constant_values=False)
        pad[0, 1:-1] = m[0]  # R < 0 mirrors R > 0: not an edge
        inner = pad[:-2, 1:-1] & pad[2:, 1:-1] & pad[1:-1, :-2] & pad[1:-1, 2:]
        return np.where(m, np.where(inner, 1.0, 0.5), 0.0)

    def area(self, cls: str) -> float:
        """Area [m²] of a class (reachable, stable, connected) in the (R, z) half-plane (:meth:`weights`)."""
        return float(self.weights(cls).sum()) * self.cell**2

    def volume(self, cls: str) -> float:
        """Volume [m³] the class sweeps about z (Pappus: 2π R_centre per cell, :meth:`weights`)."""
        return float(np.sum(self.weights(cls) * (2 * math.pi * self.R_centres[:, None]))) * self.cell**2


@njit(cache=True, nogil=True)
def _gaps(shape, periodic, level, S, R, z, covered, cell, z0, nR, nz):
    """Where the grid leaves a gap: for each class c (1 reachable, 2 stable, 3 connected) and each cell that no
    configuration of class ≥ c falls in but the (R, z) chord of a grid edge between two configurations of class
    ≥ c crosses, the edge (f, g) and the fraction t along it of the chord's point there, from the edge with the
    highest min(S_f, S_g).  ``covered`` (3, cells): the cells a configuration of each class falls in."""
    cells = nR * nz
    d = shape.shape[0]
    strides = np.ones(d, np.int64)
    for i in range(d - 2, -1, -1):
        strides[i] = strides[i + 1] * shape[i + 1]
    best = np.full((3, cells), -np.inf)
    bf = np.full((3, cells), -1, np.int64)
    bg = np.full((3, cells), -1, np.int64)
    bt = np.zeros((3, cells))
    total = level.shape[0]
    for f in range(total):
        if level[f] == 0:
            continue
        for ax in range(d):
            c = (f // strides[ax]) % shape[ax]
            nc = c + 1
            if nc >= shape[ax]:
                if not periodic[ax]:
                    continue
                nc = 0
            g = f + (nc - c) * strides[ax]
            lv = min(level[f], level[g])
            if lv == 0:
                continue
            score = min(S[f], S[g])
            dist = math.sqrt((R[g] - R[f]) ** 2 + (z[g] - z[f]) ** 2)
            m = int(dist / (0.5 * cell)) + 1
            for k in range(1, m):
                t = k / m
                a = int((R[f] + t * (R[g] - R[f])) / cell)
                b = int((z[f] + t * (z[g] - z[f]) - z0) / cell)
                if a < 0 or a >= nR or b < 0 or b >= nz:
                    continue
                ci = a * nz + b
                for cl in range(lv):
                    if not covered[cl, ci] and score > best[cl, ci]:
                        best[cl, ci] = score
                        bf[cl, ci], bg[cl, ci], bt[cl, ci] = f, g, t
    return bf, bg, bt


@njit(cache=True, nogil=True)
def _solve_qs(P, Q, threshold, h_max):
    """S, σ_C (where S ≥ threshold), R, z and validity of each configuration Q (m, 2N)."""
    m = Q.shape[0]
    S = np.full(m, np.nan)
    sig = np.full(m, np.nan)
    R = np.full(m, np.nan)
    z = np.full(m, np.nan)
    ok = np.zeros(m, np.bool_)
    lens = P[:, LEN].copy()
    for a in range(m):
        q = Q[a].copy()
        code, _bad = check_joints(lens, q)
        if code != 0:
            continue
        sol = kernel(P, q, h_max, 0.0, np.int64(WANT_COMPLIANCE), np.empty(0, np.int64), 1e-6)
        p = sol.tip_position
        if sol.code != 0 or not (np.isfinite(sol.S) and np.isfinite(p[0]) and np.isfinite(p[2])):
            continue
        ok[a] = True
        S[a] = sol.S if sol.min_det > 0.0 else -abs(sol.S) - 1.0
        R[a] = math.sqrt(p[0] * p[0] + p[1] * p[1])
        z[a] = p[2]
        if sol.min_det > 0.0 and sol.S >= threshold:
            sig[a] = sol.sigma_c
    return S, sig, R, z, ok


def classify(
    grid: Grid, S, sigma_c, R, z, ok, threshold: float, cell: float, tubes=None, start_q=None, refine: bool = True
) -> Workspace:
    """The cells of the solved grid (``solve_block`` rows stacked in :meth:`Grid.r_combos` order).

    With ``tubes`` and ``refine``: where the grid's samples leave a cell empty that the (R, z) chord of a grid edge
    between two configurations of a class crosses, the configuration that far along the edge is solved too and
    binned by its own tip (one per empty cell and class, from the edge with the highest S).  Every cell's class
    rests on a solved configuration; one on a connected edge counts as connected when it is stable (the edge is the
    path the flood fill assumes)."""
    if not (cell > 0 and math.isfinite(cell)):
        raise ValueError(f"cell must be a positive size in metres, got {cell!r}")
    n = grid.n
    L, A = grid.r_axes.shape[1], len(grid.thetas)

    def lay(x):  # solve_block's layout is (r combos, angle combos); the grid's is (angles…, lengths…)
        x = np.asarray(x).reshape((L,) * n + (A,) * (n - 1))
        return np.moveaxis(x, list(range(n)), list(range(n - 1, 2 * n - 1))).ravel()

    S, sigma_c, R, z, ok = (lay(x) for x in (S, sigma_c, R, z, ok))
    S, sigma_c, R, z = (np.asarray(x, np.float64) for x in (S, sigma_c, R, z))
    stable = ok & (S >= threshold)
    q_home = home(n) if start_q is None else np.asarray(start_q, float)
    idx = [int(np.argmin(np.abs(_wrap(grid.thetas - q_home[i] + q_home[0])))) for i in range(1, n)]
    idx += [int(np.argmin(np.abs(grid.r_axes[i] - q_home[n + i]))) for i in range(n)]
    start = int(np.ravel_multi_index(idx, grid.shape))
    periodic = np.array([True] * (n - 1) + [False] * n)
    shape = np.array(grid.shape, np.int64)
    connected = _flood(stable, shape, periodic, start)
    zr = z[ok]
    z0 = math.floor(float(zr.min()) / cell) * cell - cell if zr.size else 0.0
    nR = int(math.ceil(float(R[ok].max()) / cell)) + 2 if zr.size else 1
    nz = int(math.ceil((float(zr.max()) - z0) / cell)) + 2 if zr.size else 1
    cells = nR * nz

    def cell_of(Rv, zv):
        return np.clip((Rv / cell).astype(np.int64), 0, nR - 1) * nz + np.clip(
            ((zv - z0) / cell).astype(np.int64), 0, nz - 1
        )

    Q = None  # the configurations of the refinement (their q), appended after the grid's
    if refine and tubes is not None and zr.size:
        level = np.where(connected, 3, np.where(stable, 2, np.where(ok, 1, 0))).astype(np.int8)
        ci0 = np.full(S.shape, 0, np.int64)
        ci0[ok] = cell_of(R[ok], z[ok])
        covered = np.zeros((3, cells), np.bool_)
        for c, mask in enumerate((ok, stable, connected)):
            covered[c, ci0[mask]] = True
        bf, bg, bt = _gaps(shape, periodic, level, S, R, z, covered, cell, z0, nR, nz)
        keep = np.unique(np.stack([bf.ravel(), bg.ravel(), np.round(bt.ravel(), 9)], 1)[bf.ravel() >= 0], axis=0)
        if len(keep):
            f, g, t = keep[:, 0].astype(np.int64), keep[:, 1].astype(np.int64), keep[:, 2]
            qf = np.array([grid.q_of(x) for x in f])
            qg = np.array([grid.q_of(x) for x in g])
            dq = qg - qf
            dq[:, :n] = _wrap(dq[:, :n])  # the short way round the periodic angles
            Q = qf + t[:, None] * dq
            cs, csig, cR, cz, cok = _solve_qs(as_tube_set(tubes).params, Q, threshold, DEFAULT_STEP)
            cstable = cok & (cs >= threshold)
            cconn = cstable & connected[f] & connected[g]
            S, sigma_c, R, z = (np.r_[a, b] for a, b in ((S, cs), (sigma_c, csig), (R, cR), (z, cz)))
            ok, stable, connected = np.r_[ok, cok], np.r_[stable, cstable], np.r_[connected, cconn]
    ci = np.full(S.shape, -1, np.int64)
    ci[ok] = cell_of(R[ok], z[ok])
    reach = np.bincount(ci[ok], minlength=cells) > 0
    stab = np.bincount(ci[stable], minlength=cells) > 0
    conn = np.bincount(ci[connected], minlength=cells) > 0
    smin = np.full(cells, np.inf)
    smax = np.full(cells, -np.inf)
    good = connected & np.isfinite(sigma_c)
    np.minimum.at(smin, ci[good], sigma_c[good])
    np.maximum.at(smax, ci[good], sigma_c[good])
    smin[~np.isfinite(smin)] = np.nan
    smax[~np.isfinite(smax)] = np.nan
    wS = np.full(cells, -np.inf)
    np.maximum.at(wS, ci[stable], S[stable])
    best = np.flatnonzero(stable & (S == wS[np.maximum(ci, 0)]))  # the stable configurations of each cell's top S
    cells_of, first = np.unique(ci[best], return_index=True)
    witness = np.full((cells, 2 * n), np.nan)
    witness_Rz = np.full((cells, 2), np.nan)
    size = grid.size
    for c, k in zip(cells_of, best[first]):
        witness[c] = grid.q_of(k) if k < size else Q[k - size]
        witness_Rz[c] = R[k], z[k]
    wS[~np.isfinite(wS)] = np.nan
    shape2 = (nR, nz)
    return Workspace(
        cell=cell,
        z0=z0,
        threshold=threshold,
        reachable=reach.reshape(shape2),
        stable=stab.reshape(shape2),
        connected=conn.reshape(shape2),
        sigma_min=smin.reshape(shape2),
        sigma_max=smax.reshape(shape2),
        witness=witness.reshape(nR, nz, 2 * n),
        witness_S=wS.reshape(shape2),
        home_stable=bool(stable[start]),
        configurations=int(ok.sum()),
        stable_configurations=int(stable.sum()),
        connected_configurations=int(connected.sum()),
        witness_Rz=witness_Rz.reshape(nR, nz, 2),
    )


def _wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def scaled(tubes, c: float) -> TubeSet:
    """The tube set with every precurvature multiplied by c."""
    ts = as_tube_set(tubes)
    return TubeSet(tuple(replace(t, curvature=t.curvature * c) for t in ts.tubes), f"{ts.name} ×{c:.3f} κ")


def traditional_scale(tubes, limits: JointLimits, tol: float = 2e-3) -> float:
    """The largest c ≤ 1 (to ``tol``) for which the tube set with precurvatures c·κ cannot snap in its joint range
    (snapcheck.snap_check finds no unstable configuration): the traditional snap-free design of the same tubes."""
    from .snapcheck import snap_check

    if not snap_check(tubes, limits).can_snap:
        return 1.0
    lo, hi = 0.0, 1.0  # lo cannot snap (straight tubes never do), hi can
    while hi - lo > tol:
        mid = (lo + hi) / 2
        if snap_check(scaled(tubes, mid), limits).can_snap:
            hi = mid
        else:
            lo = mid
    return lo
