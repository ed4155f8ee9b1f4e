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


def warm_up(part: str = "all", jobs: int | None = None) -> float:
    """Compile (or load from numba's cache) the compiled entry points once; returns the seconds it took.

    Call it before a real-time loop or in each sweep worker, so no control step waits for a compiler.  It warms
    the families of ``ctr_core/warm.py`` through the programs' own code paths; on an empty cache they compile in
    up to ``jobs`` worker processes in parallel (default: two, or one on a one-core machine) and are then loaded.

    ``part``: "loop" — what a control period calls while nothing snaps (the model with its gradients, eq 6, the
    step guard, the plant following the commands, in each mode, and the display solve); "rest" — the others: the
    landing search after a snap, the reach judgement and saddle escape, the loaded model, the Python entry points
    (solve, wdls_step, simulate) and the maps; "all" — both.
    """
    import time

    from .warm import CORE_FAMILIES, Compiler

    if part not in WARM_PARTS:
        raise ValueError(f"part must be one of {WARM_PARTS}, got {part!r}")
    t0 = time.perf_counter()
    fams = [f for f in CORE_FAMILIES if part == "all" or (f.name == "loop") == (part == "loop")]
    Compiler(fams, jobs).run()
    return time.perf_counter() - t0
