"""Benchmark: the compiled kinematics kernel against a straightforward scipy.integrate.solve_ivp implementation.

    python bench/kinematics.py [--repeat N]

Prints medians for a stability-only solve (tip pose, α, S) and a full solve (shape + S + hybrid Jacobian +
compliance) of the Table 3 robot through the public ``ctr_core.solve``, the same two computations done by the
baseline below (same model, same variational equations, integrated by solve_ivp/RK45 segment by segment, r columns of
J by central differences), their ratio, the agreement between the two, and the start-up time of a fresh process
with a warm numba cache.  Runs pinned to one core.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from ctr_core import presets, solve  # noqa: E402
from ctr_core.joints import beta_from_r  # noqa: E402


# ------------------------------------------------------------------------------------------------- baseline
class Baseline:
    """The model of docs/model.md §2–5 written plainly with numpy and solve_ivp (no compilation, no tricks)."""

    def __init__(self, tubes, rtol=1e-8, atol=1e-11):
        self.n = len(tubes)
        self.kb = np.array([t.bending_stiffness for t in tubes])
        self.kt = np.array([t.torsional_stiffness for t in tubes])
        self.kap = np.array([t.curvature for t in tubes])
        self.Ls = np.array([t.straight_length for t in tubes])
        self.L = np.array([t.length for t in tubes])
        self.rtol, self.atol = rtol, atol

    def _rhs(self, s, y, present, kloc, ncol, wrench):
        n = self.n
        psi, m = y[:n], y[n : 2 * n]
        R = y[2 * n : 2 * n + 9].reshape(3, 3)
        p = y[2 * n + 9 : 2 * n + 12]
        F = np.stack([np.cos(psi) * kloc, np.sin(psi) * kloc], axis=1) * present[:, None]
        kb = self.kb * present
        K = kb.sum()
        u = (kb[:, None] * F).sum(axis=0) / K
        Ju = np.array([-u[1], u[0]])
        dy = np.zeros_like(y)
        dy[:n] = present * m / self.kt
        dy[n : 2 * n] = kb * (F @ Ju)
        uh = np.array([[0, 0, u[1]], [0, 0, -u[0]], [-u[1], u[0], 0]])
        dy[2 * n : 2 * n + 9] = (R @ uh).ravel()
        dy[2 * n + 9 : 2 * n + 12] = R[:, 2]
        if ncol:
            W = 2 * n + 6
            Z = y[2 * n + 12 :].reshape(ncol, W)
            dZ = np.zeros_like(Z)
            dpsi, dm, om = Z[:, :n], Z[:, n : 2 * n], Z[:, 2 * n : 2 * n + 3]
            JF = np.stack([-F[:, 1], F[:, 0]], axis=1)
            du = (dpsi * kb) @ JF
            if wrench:  # (Rᵀ δm_vec)_xy with δm_vec = τ + f × p for the 6 wrench columns
                dmv = np.vstack([np.cross(np.eye(3), p), np.eye(3)])
                du[n : n + 6] += (dmv @ R)[:, :2]
            du /= K
            dZ[:, :n] = present * dm / self.kt
            dZ[:, n : 2 * n] = kb * ((F @ u) * dpsi + (du[:, None, :] * np.stack([F[:, 1], -F[:, 0]], 1)).sum(-1))
            u3 = np.array([u[0], u[1], 0.0])
            dZ[:, 2 * n : 2 * n + 3] = np.cross(om, u3) + np.c_[du, np.zeros(ncol)]
            dZ[:, 2 * n + 3 :] = np.cross(om, [0.0, 0.0, 1.0]) @ R.T
            dy[2 * n + 12 :] = dZ.ravel()
        return dy

    def run(self, q, ncol=0, wrench=False):
        """Integrate tip → plate; returns the state at s = 0, β."""
        n = self.n
        beta = beta_from_r(self.L, np.asarray(q[n:], float).copy())
        d = beta + self.L
        sL = d.max()
        bps = sorted({b for b in np.r_[0.0, beta + self.Ls, d] if 0.0 <= b <= sL})
        W = 2 * n + 6
        y = np.zeros(2 * n + 12 + ncol * W)
        y[:n] = q[:n]
        y[2 * n : 2 * n + 9] = np.eye(3).ravel()
        for c in range(min(ncol, n)):
            y[2 * n + 12 + c * W + c] = 1.0
        if wrench:
            y[2 * n + 12 + (n + 5) * W + n] = 1.0
        for hi, lo in zip(bps[::-1][:-1], bps[::-1][1:]):
            mid = 0.5 * (hi + lo)
            present = ((mid > beta) & (mid < d)).astype(float)
            kloc = np.where(mid > beta + self.Ls, self.kap, 0.0)
            sol = solve_ivp(
                self._rhs,
                (hi, lo),
                y,
                method="RK45",
                rtol=self.rtol,
                atol=self.atol,
                args=(present, kloc, ncol, wrench),
            )
            y = sol.y[:, -1]
        return y, beta

    def _tip(self, y):
        n = self.n
        R0 = y[2 * n : 2 * n + 9].reshape(3, 3)
        return R0.T, -R0.T @ y[2 * n + 9 : 2 * n + 12]

    def _to_actuators(self, y, beta, cols):
        n, W = self.n, 2 * self.n + 6
        Z = y[2 * n + 12 :].reshape(-1, W)[cols]
        return (Z[:, :n] + beta * Z[:, n : 2 * n] / self.kt).T

    def stability(self, q):
        y, beta = self.run(q, ncol=self.n)
        R, p = self._tip(y)
        alpha = y[: self.n] + beta * y[self.n : 2 * self.n] / self.kt
        A = self._to_actuators(y, beta, slice(0, self.n))
        return p, alpha, np.linalg.det(A)

    def full(self, q, h=1e-7):
        n, W = self.n, 2 * self.n + 6
        y, beta = self.run(q, ncol=n + 6, wrench=True)
        R, p = self._tip(y)
        A = self._to_actuators(y, beta, slice(0, n))
        B = self._to_actuators(y, beta, slice(n, n + 6))
        Z = y[2 * n + 12 :].reshape(-1, W)
        om, dp = Z[:, 2 * n : 2 * n + 3], Z[:, 2 * n + 3 :]
        X = np.vstack([(np.cross(p, om) - dp @ R.T).T, -om.T])  # base twists of every column
        J = np.zeros((6, 2 * n))
        J[:, :n] = X[:, :n]
        for k in range(n):
            qp, qm = np.array(q, float), np.array(q, float)
            qp[n + k] += h
            qm[n + k] -= h
            J[:3, n + k] = (self._tip(self.run(qp)[0])[1] - self._tip(self.run(qm)[0])[1]) / (2 * h)
        Ct = X[:, n:] - X[:, :n] @ np.linalg.solve(A, B)
        C = Ct @ np.kron(np.eye(2), R.T)
        sigma = np.linalg.svd(C[:3, :3], compute_uv=False)[0]
        return p, np.linalg.det(A), J, C, sigma


# ------------------------------------------------------------------------------------------------- timing
def one_core() -> None:
    """Pin this process to its first allowed core (the benches' numbers are one-core medians)."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})


def median_time(fn, repeat, warm=3):
    for _ in range(warm):
        fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def cold_start_seconds():
    code = "from ctr_core import presets, solve\nsolve(presets.get('table3'), [0, 0, 0, 0.02, 0.02, 0.02])\n"
    root = os.path.join(os.path.dirname(__file__), "..")
    env = dict(os.environ, PYTHONPATH=os.path.abspath(root))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=root)
    return time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3000, help="timed repetitions of each kernel solve")
    ap.add_argument("--baseline-repeat", type=int, default=15, help="timed repetitions of each baseline solve")
    args = ap.parse_args(argv)
    one_core()
    tubes = presets.get("table3")
    q = np.array([0.4, -0.9, 1.7, 14e-3, 17e-3, 22e-3])  # a generic stable pose (no kink)
    base = Baseline(tubes)

    st_kw = dict(jacobian=False, compliance=False, backbone=False)
    t_stab = median_time(lambda: solve(tubes, q, **st_kw), args.repeat)
    t_full = median_time(lambda: solve(tubes, q), args.repeat)
    b_stab = median_time(lambda: base.stability(q), args.baseline_repeat, warm=1)
    b_full = median_time(lambda: base.full(q), args.baseline_repeat, warm=1)

    st = solve(tubes, q)
    p_b, S_b, J_b, C_b, sig_b = base.full(q)
    print(
        f"kinematics benchmark — table3 robot, q = {q.tolist()}, default RK4 step "
        f"{solve.__kwdefaults__['max_step'] * 1e3:g} mm, one core"
    )
    print(
        f"  agreement with baseline: |dp| = {np.abs(st.tip_position - p_b).max():.2e} m, "
        f"|dS| = {abs(st.stability - S_b):.2e}, |dJ_pos| = {np.abs(st.jacobian[:3] - J_b[:3]).max():.2e}, "
        f"|dC_f|/|C_f| = {np.abs(st.compliance_force - C_b[:3, :3]).max() / np.abs(C_b[:3, :3]).max():.2e}"
    )
    print(
        f"  stability solve : median {t_stab * 1e6:8.1f} us   baseline {b_stab * 1e3:8.2f} ms   "
        f"ratio {b_stab / t_stab:7.0f}x   (target <= 30 us)"
    )
    print(
        f"  full solve      : median {t_full * 1e6:8.1f} us   baseline {b_full * 1e3:8.2f} ms   "
        f"ratio {b_full / t_full:7.0f}x   (target <= 80 us, >= 300x)"
    )
    cold = cold_start_seconds()
    print(f"  fresh process, warm compile cache, import + first solve: {cold:.2f} s   (target <= 3 s)")


if __name__ == "__main__":
    main()
