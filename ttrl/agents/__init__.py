"""Agents (section III): who chooses the 10-number hitting action.

- :mod:`ttrl.agents.model_based`: hitting point, phi_bvp and eq. (3) (III-B);
- :mod:`ttrl.agents.pure_rl`, :mod:`ttrl.agents.hybrid_rl`: the learning agents' state and
  action spaces (III-C), applied to the env by the transforms of :mod:`ttrl.agents.mapping`;
  they are trained with TD3 by :mod:`ttrl.training`.
"""

from __future__ import annotations

from ttrl.agents.hit_point import HitPoint, select_hit_point
from ttrl.agents.hybrid_rl import HybridRLConfig, HybridRLMapping
from ttrl.agents.mapping import ActionMapping, LearnedOrientation, ObservationMapping
from ttrl.agents.model_based import ModelBasedAgent, ModelBasedConfig
from ttrl.agents.pure_rl import PureRLConfig, PureRLMapping
from ttrl.agents.racket import RacketStateBounds, facing_to_rpy, solve_racket_state

__all__ = [
    "ActionMapping",
    "HitPoint",
    "HybridRLConfig",
    "HybridRLMapping",
    "LearnedOrientation",
    "ModelBasedAgent",
    "ModelBasedConfig",
    "ObservationMapping",
    "PureRLConfig",
    "PureRLMapping",
    "RacketStateBounds",
    "facing_to_rpy",
    "select_hit_point",
    "solve_racket_state",
]
