"""Ball physics (section II-B): flight model, prediction, bounce, BVP, estimation, fitting.

All functions are batched over a leading dimension B, pure, and follow the dtype and
device of their inputs; the ball model is always passed in (:class:`BallModel`).
World frame and table: :mod:`ttrl.frames`.
"""

from __future__ import annotations

from ttrl.physics.bounce import racket_bounce
from ttrl.physics.bvp import solve_bvp
from ttrl.physics.estimation import BallEstimate, estimate_ball, estimate_state
from ttrl.physics.fitting import (
    BallFit,
    ObservedTrajectory,
    fit_parameters,
    synthetic_trajectories,
)
from ttrl.physics.flight import BallStates, BallTrajectory, predict, predict_at
from ttrl.physics.model import BallModel

__all__ = [
    "BallEstimate",
    "BallFit",
    "BallModel",
    "BallStates",
    "BallTrajectory",
    "ObservedTrajectory",
    "estimate_ball",
    "estimate_state",
    "fit_parameters",
    "predict",
    "predict_at",
    "racket_bounce",
    "solve_bvp",
    "synthetic_trajectories",
]
