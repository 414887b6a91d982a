"""Agents (section III): who chooses the 10-number hitting action.

- :mod:`ttrl.agents.model_based`: hitting point, phi_bvp and eq. (3) (III-B);
- :mod:`ttrl.agents.pure_rl`, :mod:`ttrl.agents.hybrid_rl`: the learning agents' state and
  action spaces (III-C), applied to the env by the transforms of :mod:`ttrl.agents.mapping`;
  they are trained with TD3 by :mod:`ttrl.training`;
- :mod:`ttrl.agents.transforms`: the model-based hitting point as an observation transform
  (the ``pred_*`` keys of the model-based and hybrid agents);
- :mod:`ttrl.agents.registry`: the agent kinds by name.
"""

from __future__ import annotations

from ttrl.agents.hit_point import HitPoint, select_hit_point
from ttrl.agents.hybrid_rl import HybridRLConfig, HybridRLMapping
from ttrl.agents.mapping import ActionMapping, LearnedOrientation, ObservationMapping
from ttrl.agents.model_based import ModelBasedAgent, ModelBasedConfig
from ttrl.agents.pure_rl import PureRLConfig, PureRLMapping
from ttrl.agents.racket import RacketStateBounds, facing_to_rpy, solve_racket_state
from ttrl.agents.registry import AgentKind, agent_kind, agent_kinds, register_agent
from ttrl.agents.transforms import HitPointTransform

__all__ = [
    "ActionMapping",
    "AgentKind",
    "HitPointTransform",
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
    "agent_kind",
    "agent_kinds",
    "facing_to_rpy",
    "register_agent",
    "select_hit_point",
    "solve_racket_state",
]
