"""The CTR model (docs/model.md): one compiled tip→base pass gives the tip pose, Gilbert's stability
measure S, the hybrid Jacobian and the tip compliance together.

    rhs.py        the model's right-hand side along s, and its breakpoints           (docs/model.md §2)
    integrate.py  the RK4 pass from the tip to the plate with the variational columns (§2.7, §3.2, §4, §5.2)
    kernel.py     one solve at q → a named :class:`Solution` (compiled)               (§2.3, §2.5, §3–§5)
    linalg.py     small determinants, solves, σ_max
    loaded.py     the model under a tip load: exact equilibrium at held actuators    (§5.1)
    state.py      :func:`solve` → :class:`State` (or :class:`LoadedState`), the Python API
"""

from .kernel import (
    SKIP_TIP,
    WANT_BACKBONE,
    WANT_COMPLIANCE,
    WANT_JACOBIAN,
    WANT_STABILITY,
    Solution,
    batch_solve,
    kernel,
)
from .state import DEFAULT_STEP, LoadedState, State, solve

__all__ = [
    "solve",
    "State",
    "LoadedState",
    "DEFAULT_STEP",
    "kernel",
    "batch_solve",
    "Solution",
    "WANT_JACOBIAN",
    "WANT_COMPLIANCE",
    "WANT_BACKBONE",
    "WANT_STABILITY",
    "SKIP_TIP",
]
