"""The WDLS resolved-rates controller (paper §2.2) and the per-period rules of the live loop.

gains.py       Gains: the one table of gains, ranges, labels (Tables 1–2)
objectives.py  each objective of eq 5 as an Objective(H, c): tracking, damping, stability, compliance;
               the joint-limit weight (eqs 7–20)
gradients.py   ∇S and ∇σ_C by centred differences (§2.2.4)
wdls.py        eq 6 assembled (with the joint limits as a constraint), eqs 23–24: evaluate_model + law
priority.py    beyond the paper: tracking first, σ_C tuned in the tracking null space (MODE_PRIORITY)
guard.py       what one Euler step may do: rate limits, no step into instability, no overshoot
reach.py       settling, reach and the saddle escape over several periods
escape.py      beyond the paper: a way out of a trap, a stable joint path through home (RRT-connect)
"""

from ..joints import JointLimits
from .gains import GAIN_LABELS, GAIN_RANGES, GAIN_UNITS, OPERATOR_GAINS, Gains
from .objectives import (
    Objective,
    damping_weight,
    joint_limit_gradient,
    joint_limit_weight,
    stability_weight,
    tracking_velocity,
)
from .wdls import (
    MODE_COMPLIANCE,
    MODE_PAPER_LIMITS,
    MODE_PRIORITY,
    MODE_STABILITY,
    PRIORITIES,
    Evaluation,
    StepInfo,
    StepResult,
    evaluate_model,
    law,
    step,
    wdls_step,
)

__all__ = [
    "Gains",
    "GAIN_RANGES",
    "GAIN_LABELS",
    "GAIN_UNITS",
    "OPERATOR_GAINS",
    "JointLimits",
    "Objective",
    "Evaluation",
    "StepInfo",
    "StepResult",
    "wdls_step",
    "evaluate_model",
    "law",
    "step",
    "MODE_STABILITY",
    "MODE_COMPLIANCE",
    "MODE_PAPER_LIMITS",
    "MODE_PRIORITY",
    "PRIORITIES",
    "damping_weight",
    "joint_limit_gradient",
    "joint_limit_weight",
    "stability_weight",
    "tracking_velocity",
]
