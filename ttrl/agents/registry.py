"""The agent kinds by name (``agent.kind`` in ``conf/agent/*.yaml``): what each needs and how
its parts are built from its config.

A new agent kind registers an :class:`AgentKind` here; ``ttrl.training.problem`` looks it up
instead of branching on the name.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from ttrl.agents.config import HybridRLSettings, ModelBasedSettings, PureRLSettings
from ttrl.agents.hybrid_rl import HybridRLConfig, HybridRLMapping
from ttrl.agents.model_based import ModelBasedConfig
from ttrl.agents.pure_rl import PureRLConfig, PureRLMapping

# (agent config, the arm's home racket rpy [rad], whether the observation includes the
# target) -> the kind's settings: a ModelBasedConfig, or the learning agents' mapping.
Builder = Callable[[Mapping[str, Any], tuple[float, float, float], bool], Any]


@dataclass(frozen=True)
class AgentKind:
    """One agent kind.

    Attributes:
        name: the ``agent.kind`` value.
        learning: trained with TD3 (the built part is an observation/action mapping).
        hit_point: reads the model-based hitting point (``pred_*``, added to the env's
            observation by :class:`ttrl.agents.transforms.HitPointTransform`).
        build: the builder of the kind's settings from its config.
        schema: the kind's config dataclass (defaults, types), registered in Hydra's
            ConfigStore as ``agent/base_<name>`` (:mod:`ttrl.training.store`); the kind's YAML
            files select it.
    """

    name: str
    learning: bool
    hit_point: bool
    build: Builder
    schema: type


_KINDS: dict[str, AgentKind] = {}


def register_agent(kind: AgentKind) -> None:
    """Add ``kind`` (a name taken twice is an error)."""
    if kind.name in _KINDS:
        raise ValueError(f"agent kind {kind.name!r} is already registered")
    _KINDS[kind.name] = kind


def agent_kind(name: Any) -> AgentKind:
    """The registered kind ``name``; ``ValueError`` naming ``agent.kind`` otherwise."""
    if not isinstance(name, str) or name not in _KINDS:
        raise ValueError(f"agent.kind: expected one of {list(_KINDS)}, got {name!r}")
    return _KINDS[name]


def agent_kinds() -> tuple[str, ...]:
    """The registered kind names, in registration order."""
    return tuple(_KINDS)


register_agent(
    AgentKind(
        "model_based",
        learning=False,
        hit_point=False,  # it predicts the ball itself, from the state estimate
        build=lambda cfg, home_rpy, _: ModelBasedConfig.from_mapping(cfg, home_rpy),
        schema=ModelBasedSettings,
    )
)
register_agent(
    AgentKind(
        "pure_rl",
        learning=True,
        hit_point=False,
        build=lambda cfg, home_rpy, _: PureRLMapping(PureRLConfig.from_mapping(cfg, home_rpy)),
        schema=PureRLSettings,
    )
)
register_agent(
    AgentKind(
        "hybrid_rl",
        learning=True,
        hit_point=True,
        build=lambda cfg, home_rpy, target: HybridRLMapping(
            HybridRLConfig.from_mapping(cfg, target, home_rpy)
        ),
        schema=HybridRLSettings,
    )
)
