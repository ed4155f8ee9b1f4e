"""ctr_core — mechanics and control of three-tube (any N) concentric tube robots, in SI units.

    from ctr_core import Tube, presets, solve
    tubes = presets.get("table3")
    st = solve(tubes, q)   # q = [psi_1L..psi_NL (rad), r_1..r_N (m)]

Never imports viser, fastapi or trimesh.
"""

from . import presets
from .kinematics import State, solve
from .tubes import Tube, TubeSet, as_tube_set

__all__ = ["Tube", "TubeSet", "as_tube_set", "presets", "solve", "State"]
__version__ = "0.1.0"
