"""The Python face of the model: :func:`solve` validates its inputs, calls the compiled kernel and wraps the
result in a :class:`State` with named, read-only, lazily sliced fields."""

from __future__ import annotations

import numbers

import numpy as np

from ..joints import BAD_SHAPE, OK, pose_error
from ..tubes import as_tube_set
from .integrate import s_tip
from .kernel import _HEADER, WANT_BACKBONE, WANT_COMPLIANCE, WANT_JACOBIAN, WANT_STABILITY, kernel_packed
from .loaded import LOAD_BUDGET, LOAD_MAX_ITER, LOAD_TOL, loaded_equilibrium

DEFAULT_STEP = 2e-3  # [m] largest RK4 step; tests/test_kinematics.py bounds its error against a fine-step solve
MAX_TIP_FORCE = 100.0  # N: far beyond what any CTR carries (1 N bends the Table 3 robot by millimetres)
MAX_TIP_MOMENT = 10.0  # N·m
_EMPTY_STEPS = np.empty(0, dtype=np.int64)


def _layout(n: int, k: int, nseg: int) -> dict:
    """Offsets and shapes of the fields in the flat buffer written by :func:`kernel_packed`."""
    fields = (
        ("tip_position", (3,)),
        ("tip_rotation", (3, 3)),
        ("base_angles", (n,)),
        ("beta", (n,)),
        ("dalpha_dpsi", (n, n)),
        ("dalpha_dbeta", (n, n)),
        ("_jacobian", (6, 2 * n)),
        ("_compliance", (6, 6)),
        ("compliance_material", (6, 6)),
        ("backbone_s", (k,)),
        ("backbone", (k, 3)),
        ("backbone_rotations", (k, 3, 3)),
        ("_steps", (nseg,)),
    )
    out, off = {}, _HEADER
    for name, shape in fields:
        size = int(np.prod(shape))
        out[name] = (off, off + size, shape)
        off += size
    return out


_LAYOUTS: dict = {}


class _Field:
    """A lazily sliced, read-only view into State._buf."""

    def __set_name__(self, owner, name):
        self.name = name

    def __get__(self, st, owner=None):
        if st is None:
            return self
        key = (st._n, st._k, st._nseg)
        lay = _LAYOUTS.get(key)
        if lay is None:
            lay = _LAYOUTS[key] = _layout(*key)
        a, b, shape = lay[self.name]
        v = st._buf[a:b].reshape(shape)
        v.flags.writeable = False
        return v


class State:
    """The solved robot at one joint vector (all SI; base frame at the front plate, z along insertion).

    Attributes:
        q: (2N,) joints [rad, m].  beta: (N,) actuator positions β [m].  base_angles: (N,) actuator angles α [rad].
        tip_position: (3,) [m].  tip_rotation: (3,3) tip Bishop frame in the base frame.
        stability: S = det(∂α/∂ψ_L) (raw, un-normalised; > 0 stable, < 0 unstable).
        stable: True when S > 0 and det Ψ(s) > 0 at every integration node (the conjugate-point check), which
            also catches an even number of conjugate points with S > 0.
        min_det: the smallest det Ψ(s) seen along the robot (≤ S).
        dalpha_dpsi: (N,N) A = ∂α/∂ψ_L.  dalpha_dbeta: (N,N) ∂α/∂β at fixed ψ_L (with the Jacobian, sharp model).
        jacobian: (6,2N) hybrid Jacobian: rows [ṗ_tip (m/s); ω_tip (rad/s)] in the base frame, columns q.
        compliance: (6,6) tip compliance C in the base frame at fixed actuators: wrench (f [N]; τ [N·m] about the
            tip point) → twist (δp [m]; δθ [rad], Bishop frame).  C_f = compliance[:3,:3] [m/N].
        compliance_material: (6,6) tip-frame compliance measuring the rotation of tube 1's material frame
            (symmetric positive definite at a stable pose).
        sigma_c: σ_C, the largest singular value of C_f [m/N].
        backbone: (n,3) centreline points [m] from the plate (s = 0) to the tip; backbone_s (n,) their arc lengths
            [m]; backbone_rotations (n,3,3) Bishop frames in the base frame.
        steps: (nseg,) RK4 step counts per segment (pass back as ``steps=`` to reuse them).
    """

    __slots__ = ("tubes", "q", "_buf", "_n", "_k", "_nseg", "_what")

    tip_position = _Field()
    tip_rotation = _Field()
    base_angles = _Field()
    beta = _Field()
    dalpha_dpsi = _Field()
    dalpha_dbeta = _Field()
    _jacobian = _Field()
    _compliance = _Field()
    compliance_material = _Field()
    backbone_s = _Field()
    backbone = _Field()
    backbone_rotations = _Field()
    _steps = _Field()

    @property
    def stability(self) -> float:
        return float(self._buf[0])

    @property
    def min_det(self) -> float:
        return float(self._buf[1])

    @property
    def sigma_c(self) -> float:
        return float(self._buf[2])

    @property
    def stable(self) -> bool:
        return bool(self._buf[1] > 0.0 and self._buf[0] > 0.0)

    @property
    def steps(self) -> np.ndarray:
        return self._steps.astype(np.int64)

    @property
    def jacobian(self) -> np.ndarray:
        if not self._what & WANT_JACOBIAN:
            raise AttributeError("the Jacobian was not requested (solve(..., jacobian=True))")
        return self._jacobian

    @property
    def compliance(self) -> np.ndarray:
        if not self._what & WANT_COMPLIANCE:
            raise AttributeError("the compliance was not requested (solve(..., compliance=True))")
        return self._compliance

    @property
    def compliance_force(self) -> np.ndarray:
        """C_f (3,3) [m/N], base frame."""
        return self.compliance[:3, :3]

    @property
    def r(self) -> np.ndarray:
        return self.q[self._n :]

    def __repr__(self) -> str:
        p = self.tip_position * 1e3
        return (
            f"State(tip=({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) mm, S={self.stability:.6g}"
            + (f", sigma_C={self.sigma_c * 1e3:.4g} mm/N" if self._what & WANT_COMPLIANCE else "")
            + ")"
        )


MAX_STEP_RANGE = (1e-5, 1.0)  # m: a finer step than 10 µm only costs time (1e-9 m took 37 s), never accuracy
SMOOTHING_RANGE = (0.0, 0.05)  # m


def solve(
    tubes,
    q,
    *,
    jacobian: bool = True,
    compliance: bool = True,
    backbone: bool = True,
    stability: bool = True,
    max_step: float = DEFAULT_STEP,
    smoothing: float = 0.0,
    steps=None,
    fd_step: float = 1e-6,
    tip_force=None,
    tip_moment=None,
    load_from_tip: float = 0.0,
) -> State | LoadedState:
    """Solve the CTR model at joints q: unloaded, or under a tip load with the actuators held.

    Args:
        tubes: a TubeSet (e.g. ``presets.get("table3")``) or any sequence of Tube, innermost first.
        q: (2N,) [ψ_1L … ψ_NL (rad), r_1 … r_N (m)] (paper eq. 1).
        jacobian, compliance, backbone, stability: what to compute (ask for less to go faster; a stability-only
            solve is ``solve(t, q, jacobian=False, compliance=False, backbone=False)``).
        max_step: largest RK4 step [m].  smoothing: curvature smoothing width [m] (0 = sharp, the exact model).
        steps: RK4 step counts per segment from an earlier State.steps (for finite differences of one smooth map).
        fd_step: central-difference step for J's r columns [m], used only when smoothing > 0.
        tip_force, tip_moment: (3,) a load on the tip [N] and a moment about the tip [N·m], base frame.  With
            either given, the result is a :class:`LoadedState`: the exact nonlinear equilibrium under that load
            with the actuators (α, β) where they are for the unloaded robot at q (docs/model.md §5.1; sharp model).
        load_from_tip: where the load acts [m of arc length back from the tip along the backbone, i.e. on the
            inner tube], in [0, the exposed length]; the moment is then about that point.  0: on the tip.
    Raises:
        ValueError: invalid tubes, q of the wrong shape or non-finite, r the tube lengths cannot give, a load that
            is not 3 finite numbers within ±MAX_TIP_FORCE N (±MAX_TIP_MOMENT N·m), or no loaded equilibrium found
            near the unloaded robot (the load is too large for it, or it snaps under the load).
    """
    if tip_force is not None or tip_moment is not None:
        return _solve_loaded(
            tubes, q, tip_force, tip_moment, load_from_tip, max_step, smoothing, jacobian, compliance, backbone
        )
    ts = as_tube_set(tubes)
    qa = np.array(q, dtype=np.float64)  # a copy: a read-only or strided q would be another signature to compile
    n = ts.n
    if qa.shape != (2 * n,):
        raise ValueError(pose_error(BAD_SHAPE, -1, n, qa))
    for name, v, (lo, hi) in (("max_step", max_step, MAX_STEP_RANGE), ("smoothing", smoothing, SMOOTHING_RANGE)):
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not (lo <= v <= hi):
            raise ValueError(f"{name} must be a number of metres in [{lo:g}, {hi:g}], got {v!r}")
    if not (isinstance(fd_step, numbers.Real) and 1e-9 <= fd_step <= 1e-3):
        raise ValueError(f"fd_step must be a number of metres in [1e-09, 0.001], got {fd_step!r}")
    what = (
        (WANT_JACOBIAN if jacobian else 0)
        | (WANT_COMPLIANCE if compliance else 0)
        | (WANT_BACKBONE if backbone else 0)
        | (WANT_STABILITY if stability else 0)
    )
    st_in = _EMPTY_STEPS if steps is None else np.asarray(steps, dtype=np.int64)
    code, bad, buf = kernel_packed(ts.params, qa, max_step, smoothing, what, st_in, fd_step)
    if code != OK:
        raise ValueError(pose_error(code, bad, n, qa))
    if not np.all(np.isfinite(buf[_HEADER : _HEADER + 12])):  # the tip pose: never hand back a silent NaN
        raise ValueError(
            f"the model gave a non-finite tip at q = {qa.tolist()} for this tube set (max_step = {max_step:g} m is "
            "too coarse for its curvatures?)"
        )
    st = State()
    st.tubes = ts
    st.q = qa
    st._what = what
    st._buf = buf
    st._n = n
    st._k = int(buf[3])
    st._nseg = int(buf[4])
    return st


def _load_vector(v, what: str, limit: float, unit: str) -> np.ndarray:
    if v is None:
        return np.zeros(3)
    try:
        a = np.array(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be 3 numbers [{unit}], got {v!r}") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be 3 finite numbers [{unit}], got {np.asarray(v).tolist()!r}")
    if np.max(np.abs(a)) > limit:
        raise ValueError(f"{what} {a.tolist()} {unit} is beyond ±{limit:g} {unit} per axis")
    return a


class LoadedState:
    """The robot in equilibrium under a tip load, its actuators held where the unloaded robot at q has them.

    Attributes (SI, base frame):
        unloaded: the unloaded :class:`State` at q (with the Jacobian/compliance asked for).
        tip_force (3,) [N], tip_moment (3,) [N·m about its point]: the load.  load_from_tip [m]: where it acts,
            as arc length back from the tip (0: the tip).
        q: (2N,) the loaded robot's joints [ψ_L (rad), r (m)]: its tip angles change under load, r does not.
        base_angles (N,) [rad], beta (N,) [m]: the actuators, held (α equal to the unloaded robot's).
        tip_position (3,) [m], tip_rotation (3,3): the loaded tip.  tip_wrench (6,): the load in the loaded tip frame.
        deflection (3,) [m]: loaded tip − unloaded tip (both from the same integration, so a zero load gives 0).
        linear_deflection (3,) [m]: the first-order prediction C_f·f + C_fτ·τ of the unloaded tip compliance
            (for a load away from the tip this is the paper's estimate σ_C·m g in kind, not the load's own one).
        backbone (k,3) [m], backbone_s (k,) [m], backbone_rotations (k,3,3): the loaded centreline, plate → tip.
        iterations: Newton iterations taken.
    """

    __slots__ = (
        "tubes",
        "unloaded",
        "tip_force",
        "tip_moment",
        "load_from_tip",
        "q",
        "base_angles",
        "beta",
        "tip_position",
        "tip_rotation",
        "tip_wrench",
        "deflection",
        "backbone",
        "backbone_s",
        "backbone_rotations",
        "iterations",
    )

    @property
    def linear_deflection(self) -> np.ndarray:
        C = self.unloaded.compliance
        return C[:3, :3] @ self.tip_force + C[:3, 3:] @ self.tip_moment

    @property
    def r(self) -> np.ndarray:
        return self.q[self.tubes.n :]

    def __repr__(self) -> str:
        d = self.deflection * 1e3
        return f"LoadedState(f={self.tip_force.tolist()} N, deflection=({d[0]:.3f}, {d[1]:.3f}, {d[2]:.3f}) mm)"


def _solve_loaded(tubes, q, tip_force, tip_moment, load_from_tip, max_step, smoothing, jacobian, compliance, backbone):
    if smoothing != 0.0:
        raise ValueError("a tip load is solved with the sharp model only (smoothing = 0)")
    f = _load_vector(tip_force, "tip_force", MAX_TIP_FORCE, "N")
    tau = _load_vector(tip_moment, "tip_moment", MAX_TIP_MOMENT, "N·m")
    un = solve(tubes, q, jacobian=jacobian, compliance=compliance, backbone=backbone, max_step=max_step)
    ts, n = un.tubes, un.tubes.n
    qa = un.q
    a = load_from_tip
    exposed = max(float(s_tip(ts.params, np.asarray(un.beta, dtype=np.float64))), 0.0)
    if isinstance(a, bool) or not isinstance(a, numbers.Real) or not (0.0 <= a <= exposed):
        raise ValueError(
            f"load_from_tip must be a number of metres in [0, {exposed:g}] (the exposed length), got {a!r}"
        )
    conv, it, x, alpha0, tip0, R_tip, p_tip, node_s, node_p, node_R = loaded_equilibrium(
        ts.params, qa[:n].copy(), qa[n:].copy(), f, tau, float(a), max_step, np.empty(0), LOAD_TOL, LOAD_MAX_ITER,
        LOAD_BUDGET,
    )  # fmt: skip
    where = "tip load" if a == 0 else f"load {a * 1e3:g} mm from the tip"
    if not conv:
        raise ValueError(
            f"no equilibrium under the {where} f = {f.tolist()} N, τ = {tau.tolist()} N·m was found near the "
            f"unloaded robot at q = {qa.tolist()} ({it} Newton iterations): the load is too large for this pose, "
            "or the robot snaps under it"
        )
    out = LoadedState()
    out.tubes = ts
    out.unloaded = un
    out.tip_force, out.tip_moment = f, tau
    out.load_from_tip = float(a)
    out.q = np.concatenate([x[:n], qa[n:]])
    out.base_angles = alpha0
    out.beta = np.array(un.beta)
    out.tip_position, out.tip_rotation = p_tip, R_tip
    out.tip_wrench = x[n:].copy()
    out.deflection = p_tip - tip0
    out.backbone, out.backbone_s, out.backbone_rotations = node_p, node_s, node_R
    out.iterations = int(it)
    for a in (out.q, out.base_angles, out.tip_position, out.tip_rotation, out.deflection, out.backbone):
        a.flags.writeable = False
    return out
