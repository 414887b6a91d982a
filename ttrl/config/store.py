"""The schemas of the config groups, registered in Hydra's ``ConfigStore``.

Each group's YAML files select ``base_<group>`` in their defaults list; the dataclass holds
every key with its default and type (``ttrl/config/__init__.py`` says how the mechanism
works). The one place the groups and their schemas are listed: a new group is one line here.
:func:`ttrl.config.conf_dir` calls :func:`register`, so every entry point has the schemas.
"""

from __future__ import annotations

import functools


@functools.lru_cache(maxsize=1)
def register() -> None:
    """Store every schema as ``<group>/base_<group>``, each agent kind's as
    ``agent/base_<kind>`` (idempotent)."""
    from hydra.core.config_store import ConfigStore

    # The schemas live with the code they configure; imported here, above every package.
    from ttrl.agents.registry import agent_kind, agent_kinds
    from ttrl.config import _schema
    from ttrl.envs.config import EnvConfig
    from ttrl.kinematics.config import RobotConfig
    from ttrl.training.trainer import TrainSettings

    cs = ConfigStore.instance()
    for group, schema in (
        ("robot", RobotConfig),
        ("env", EnvConfig),
        ("train", TrainSettings),
    ):
        cs.store(group=group, name=f"base_{group}", node=_schema(schema))
    for kind in agent_kinds():  # one schema per agent kind: agent/base_<kind>
        cs.store(group="agent", name=f"base_{kind}", node=_schema(agent_kind(kind).schema))
