"""ctr_core — mechanics and control of three-tube (any N) concentric tube robots, in SI units.

    from ctr_core import Tube, presets, solve
    tubes = presets.get("table3")
    st = solve(tubes, q)   # q = [psi_1L..psi_NL (rad), r_1..r_N (m)]

Never imports viser, fastapi or trimesh.
"""

from . import presets
from .kinematics import State, solve
from .tubes import Tube, TubeSet, as_tube_set

__all__ = ["Tube", "TubeSet", "as_tube_set", "presets", "solve", "State", "warm_up"]
__version__ = "0.1.0"


def warm_up() -> float:
    """Compile (or load from numba's cache) every compiled entry point once; returns the seconds it took.

    Call it before a real-time loop or in each sweep worker, so no control step waits for a compiler.
    """
    import time

    import numpy as np

    from .controller import MODE_COMPLIANCE, MODE_STABILITY, Gains, evaluate_model, law, wdls_step
    from .maps import relative_angle_map
    from .guard import advance, error_hessian, half_sq_error, stability_at
    from .plant import bracket, follow, grid_alpha, land, land_chunk, newton_alpha, refine

    t0 = time.perf_counter()
    ts = presets.get("table3")
    q = np.array([0.0, 0.0, 0.0, 0.02, 0.02, 0.02])
    g = Gains().to_array()
    lim = np.array([[1e-3] * 3, [40e-3] * 3])
    empty = np.empty(0, np.int64)
    for mode in (0, MODE_STABILITY, MODE_STABILITY | MODE_COMPLIANCE):
        wdls_step(ts.params, q, np.array([0.0, -0.03, 0.04]), g, lim, mode, 2e-3, empty)
    st = solve(ts, q)
    newton_alpha(ts.params, q[:3], q[3:], st.base_angles, 2e-3)
    follow(ts.params, q[:3], q[3:], st.base_angles, q[3:], st.base_angles, 2e-3)
    land(ts.params, q[:3], q[3:], st.base_angles, q[None, :3], np.ones(3), 2e-3)
    land_chunk(ts.params, q[:3], q[3:], st.base_angles, q[None, :3], np.ones(3), 2e-3, 0, 1, np.zeros(10),
               np.zeros(10))
    grid = np.full((289, 3), np.nan)
    grid_alpha(ts.params, q[:3], q[3:], 2e-3, 0, 289, grid)
    starts = bracket(q[:3], grid, st.base_angles)
    refine(ts.params, np.vstack([starts, q[None, :3]]), q[3:], st.base_angles, q[None, :3], q[:3], np.ones(3),
           2e-3, 0, 1, np.zeros(10), np.zeros(10))
    p = np.array([0.0, -0.03, 0.04])
    for mode, aware in ((0, False), (MODE_STABILITY, True), (MODE_STABILITY | MODE_COMPLIANCE, True)):
        ev = evaluate_model(ts.params, q, g, mode, 2e-3, empty)
        qd = law(ev, q, p, g, lim, mode)[0]
        advance(ts.params, q, ev, qd, p, g, lim, mode, 2e-3, aware)
    error_hessian(ts.params, q, p, 0.05, 2e-3)
    half_sq_error(ts.params, q, p, 2e-3)
    stability_at(ts.params, q, 2e-3)
    relative_angle_map(ts, q[3:], resolution=2, compliance=True)
    from .simulate import _fill_sigma_c
    _fill_sigma_c(ts.params, q[None, :].copy(), np.full(1, np.nan), 2e-3)
    return time.perf_counter() - t0
