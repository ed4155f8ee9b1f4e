"""ctr_core — mechanics and control of three-tube (any N) concentric tube robots, in SI units.

    from ctr_core import Tube, presets, solve
    tubes = presets.get("table3")
    st = solve(tubes, q)   # q = [psi_1L..psi_NL (rad), r_1..r_N (m)]

Never imports viser, fastapi or trimesh.
"""

from ._cache import configure as _configure_cache

_configure_cache()  # before any kernel is defined: ctr_core/_cache.py

from . import presets  # noqa: E402
from .kinematics import LoadedState, State, solve  # noqa: E402
from .tubes import Tube, TubeSet, as_tube_set  # noqa: E402

__all__ = ["Tube", "TubeSet", "as_tube_set", "presets", "solve", "State", "LoadedState", "warm_up"]
__version__ = "0.1.0"


WARM_PARTS = ("loop", "rest", "all")
_WARMED: set = set()  # parts already warmed in this process (compiled code stays loaded)


def warm_up(part: str = "all") -> float:
    """Compile (or load from numba's cache) the compiled entry points once; returns the seconds it took.

    Call it before a real-time loop or in each sweep worker, so no control step waits for a compiler.  It warms
    through the closed loop's own code paths, so each kernel gets the argument types the loop passes (numba
    compiles one version per signature, and a read-only array is another signature than a writable one).

    ``part``: "loop" — what a control period calls while nothing snaps (the model with its gradients, eq 6, the
    step guard, the plant following the commands, in each mode, and the display solve), so a loop can start;
    "rest" — the others: a torus that snaps and lands (the landing search), the saddle escape, the Python entry
    points (wdls_step, solve), the maps and the loaded model; "all" — both.
    """
    import time

    import numpy as np

    from .controller import MODE_COMPLIANCE, MODE_STABILITY, Gains, wdls_step
    from .kinematics import DEFAULT_STEP, WANT_BACKBONE, WANT_COMPLIANCE, kernel
    from .maps import relative_angle_map
    from .plant import land_chunk
    from .simulate import simulate
    from .trajectories import Regulation, Torus

    if part not in WARM_PARTS:
        raise ValueError(f"part must be one of {WARM_PARTS}, got {part!r}")
    t0 = time.perf_counter()
    if part in _WARMED or {"loop", "rest"} <= _WARMED:
        return 0.0
    ts = presets.get("table3")
    if part in ("loop", "all") and "loop" not in _WARMED:
        _warm_loop(ts)
        q0 = np.array([0.0, 0.0, 0.0, 0.02, 0.02, 0.02])
        kernel(ts.params, q0, DEFAULT_STEP, 0.0, WANT_COMPLIANCE | WANT_BACKBONE, np.empty(0, np.int64), 1e-6)
        _WARMED.add("loop")
    if part == "loop":
        return time.perf_counter() - t0
    simulate(ts, Torus(), duration=0.42, stability_aware=False)  # the first snap starts at 0.37 s, lands at 0.385
    simulate(ts, Regulation((0.0, 0.0, 0.06), 2.0), stability_aware=True)  # settles at home, escapes the saddle
    simulate(ts, Torus(), duration=0.05, stability_aware=True, compliance="max")
    q = np.array([0.0, 0.0, 0.0, 0.02, 0.02, 0.02])
    g = Gains().to_array()
    lim = np.array([[1e-3] * 3, [40e-3] * 3])
    empty = np.empty(0, np.int64)
    for mode in (0, MODE_STABILITY, MODE_STABILITY | MODE_COMPLIANCE):
        wdls_step(ts.params, q, np.array([0.0, -0.03, 0.04]), g, lim, mode, 2e-3, empty)
    alpha = np.array(solve(ts, q, jacobian=False, compliance=False, backbone=False).base_angles)
    land_chunk(
        ts.params,
        q[:3].copy(),
        q[3:].copy(),
        alpha,
        q[None, :3].copy(),
        np.ones(3),
        2e-3,
        0,
        1,
        np.zeros(10),
        np.zeros(10),
    )
    relative_angle_map(ts, q[3:], resolution=2, compliance=True)
    solve(ts, q, tip_force=(0.0, 0.01, 0.0))  # the loaded model (a tip load in the live app)
    _WARMED.add("rest")
    return time.perf_counter() - t0


def _warm_loop(ts) -> None:
    """A few closed-loop periods in each mode through ``simulate.control_period``, the live loop's own body (not
    ``simulate``, whose post-processing the live loop does not need before it starts)."""
    import numpy as np

    from .controller import Gains, JointLimits
    from .controller.reach import Monitor
    from .kinematics import DEFAULT_STEP
    from .plant import Plant
    from .simulate import ModelCache, control_period, home, reach_limit

    gains, limits = Gains(), JointLimits.uniform(ts.n, 1e-3, 40e-3)
    g, lim = gains.to_array(), limits.to_array()
    target = np.array([0.0, -0.01, 0.06])
    for aware, sign in ((True, 0.0), (False, 0.0), (True, 1.0)):
        q = home(ts.n, limits)
        plant = Plant(ts, q, max_step=DEFAULT_STEP)
        monitor, cache = Monitor(reach_limit(limits)), ModelCache()
        for k in range(4):
            q = control_period(
                ts.params,
                plant,
                q,
                target,
                g,
                lim,
                aware,
                sign,
                abs(gains.aC),
                k * gains.dt,
                DEFAULT_STEP,
                monitor,
                False,
                cache,
            )[0]
