"""Safe swing planning (section III-D): HitAction -> SwingPlan.

``plan_swing(arm, q_init, action, config)`` turns any 10-number hitting action
into a quintic joint trajectory that respects joint position and velocity
limits (time scaling) and table/base clearance, or refuses the row with a
:class:`PlanStatus` reason and keeps the arm still.
"""

from __future__ import annotations

from ttrl.planning.box_lsq import solve_box_lsq
from ttrl.planning.config import PlannerConfig
from ttrl.planning.quintic import quintic_coefficients
from ttrl.planning.swing import HitAction, PlanStatus, SwingPlan, plan_swing

__all__ = [
    "HitAction",
    "PlanStatus",
    "PlannerConfig",
    "SwingPlan",
    "plan_swing",
    "quintic_coefficients",
    "solve_box_lsq",
]
