"""Joint space of an N-tube robot (paper eqs 1–2).

q = [ψ_1L … ψ_NL, r_1 … r_N]: tube tip angles [rad] (measured from the tip Bishop frame) and exposed lengths
[m].  Eq. 2: r_i = d_i − d_{i+1} for i < N and r_N = d_N, with d_i = β_i + L_i the distal end of tube i.
Its inverse is β_i = Σ_{k≥i} r_k − L_i, so ∂β/∂r = T with T_ik = 1 for i ≤ k (upper-triangular ones).

A pose is geometrically possible when every r_i ≥ 0 (no tube ends inside the next one) and every β_i ≤ 0
(each tube is gripped behind the front plate at s = 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["JointLimits", "beta_from_r", "r_from_beta", "beta_jacobian", "check_joints", "pose_error"]

# Error codes shared with the compiled kernels (0 = fine); ``pose_error`` turns them into messages.
OK, BAD_SHAPE, NONFINITE, NEGATIVE_R, TOO_SHORT, PSI_RANGE, R_RANGE = 0, 1, 2, 3, 4, 5, 6
PSI_MAX = 1e4  # rad: |ψ_iL| beyond this loses the angle's precision in cos/sin (1e300 rad gives a wrong S)
R_MAX = 100.0  # m: no exposed length is anywhere near this


@njit(cache=True)
def beta_from_r(lengths, r):
    """β (N,) [m] from exposed lengths r (N,) [m] and tube lengths L (N,) [m] (inverse of eq. 2)."""
    n = r.shape[0]
    beta = np.empty(n)
    acc = 0.0
    for i in range(n - 1, -1, -1):
        acc += r[i]
        beta[i] = acc - lengths[i]
    return beta


@njit(cache=True)
def r_from_beta(lengths, beta):
    """Exposed lengths r (N,) [m] from actuator positions β (N,) [m] (eq. 2)."""
    n = beta.shape[0]
    r = np.empty(n)
    for i in range(n):
        d = beta[i] + lengths[i]
        r[i] = d - (beta[i + 1] + lengths[i + 1]) if i < n - 1 else d
    return r


def beta_jacobian(n: int) -> np.ndarray:
    """T = ∂β/∂r (n, n): T_ik = 1 for i ≤ k, else 0."""
    return np.triu(np.ones((n, n)))


@njit(cache=True)
def check_joints(lengths, q):
    """Error code (see module constants) and the index of the offending entry for q (2N,) [rad, m]."""
    n = lengths.shape[0]
    if q.shape[0] != 2 * n:
        return BAD_SHAPE, -1
    for i in range(2 * n):
        if not np.isfinite(q[i]):
            return NONFINITE, i
    for i in range(n):
        if abs(q[i]) > PSI_MAX:
            return PSI_RANGE, i
    for i in range(n):
        if q[n + i] < 0.0:
            return NEGATIVE_R, i
        if q[n + i] > R_MAX:
            return R_RANGE, i
    beta = beta_from_r(lengths, q[n:])
    for i in range(n):
        if beta[i] > 1e-12:
            return TOO_SHORT, i
    return OK, -1


def pose_error(code: int, index: int, n: int, q) -> str:
    """Human-readable message for an error code of :func:`check_joints`."""
    q = np.asarray(q, dtype=float).ravel()
    if code == BAD_SHAPE:
        return f"q must have shape ({2 * n},) = [psi_1L..psi_{n}L, r_1..r_{n}] for {n} tubes, got {q.shape}"
    if code == NONFINITE:
        name = f"psi_{index + 1}L" if index < n else f"r_{index - n + 1}"
        return f"q[{index}] ({name}) is not finite: {q[index]!r}"
    if code == NEGATIVE_R:
        where = f"inside tube {index + 2}" if index < n - 1 else "behind the front plate"
        return f"r_{index + 1} = {q[n + index]!r} m is negative: tube {index + 1} would end {where}"
    if code == PSI_RANGE:
        return f"psi_{index + 1}L = {q[index]!r} rad is beyond ±{PSI_MAX:g} rad (wrap it: the angle would lose its precision)"
    if code == R_RANGE:
        return f"r_{index + 1} = {q[n + index]!r} m is beyond {R_MAX:g} m"
    if code == TOO_SHORT:
        r = q[n:]
        return (
            f"exposed lengths r = {r.tolist()} m need tube {index + 1} to extend past the front plate: "
            f"its actuator position beta_{index + 1} would be > 0 (tube too short)"
        )
    return f"invalid joints (code {code})"


@dataclass(frozen=True)
class JointLimits:
    """Exposed-length limits r_min ≤ r ≤ r_max per tube [m] (paper §2.2.3); tip angles are unlimited."""

    r_min: tuple[float, ...]
    r_max: tuple[float, ...]

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.r_min, float), np.asarray(self.r_max, float)
        if lo.shape != hi.shape or lo.ndim != 1:
            raise ValueError("r_min and r_max need one value per tube")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(lo < 0) or np.any(hi <= lo):
            raise ValueError(f"joint limits need 0 <= r_min < r_max, got r_min={lo.tolist()} r_max={hi.tolist()}")
        object.__setattr__(self, "r_min", tuple(lo.tolist()))
        object.__setattr__(self, "r_max", tuple(hi.tolist()))

    @classmethod
    def uniform(cls, n: int, r_min: float, r_max: float) -> JointLimits:
        return cls((r_min,) * n, (r_max,) * n)

    def to_array(self) -> np.ndarray:
        """(2, N): row 0 r_min, row 1 r_max [m]."""
        return np.array([self.r_min, self.r_max], dtype=np.float64)
