"""Hydra composition of ``conf/``: the config groups' schemas in Hydra's ``ConfigStore``, and
the one way to compose.

Each group's YAML files select ``base_<group>`` in their defaults list; the schema dataclass
holds every key with its default and type (:mod:`ttrl.config` says how the mechanism works).
The schemas live with the code they configure, in every stage of the pipeline, so their
registry sits here at the top of ``ttrl`` and the ground floor (``ttrl.config``) imports
nothing above it. The one place the groups and their schemas are listed: a new group is one
line here.

Every entry point calls :func:`register` before Hydra composes (``experiments/*.py``, the
``robot/`` mains through ``robot.config.register``, ``tests/conftest.py``); :func:`compose`
and :func:`load_config` call it themselves.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Sequence
from typing import Any

from omegaconf import DictConfig, OmegaConf

from ttrl.config import conf_dir, schema_node


@functools.lru_cache(maxsize=1)
def register() -> None:
    """Store every schema as ``<group>/base_<group>``, each agent kind's as
    ``agent/base_<kind>`` (idempotent)."""
    from hydra.core.config_store import ConfigStore

    from ttrl.agents.registry import agent_kind, agent_kinds
    from ttrl.envs.config import EnvConfig
    from ttrl.kinematics.config import RobotConfig
    from ttrl.training.trainer import TrainSettings

    cs = ConfigStore.instance()
    for group, schema in (
        ("robot", RobotConfig),
        ("env", EnvConfig),
        ("train", TrainSettings),
    ):
        cs.store(group=group, name=f"base_{group}", node=schema_node(schema))
    for kind in agent_kinds():  # one schema per agent kind: agent/base_<kind>
        cs.store(group="agent", name=f"base_{kind}", node=schema_node(agent_kind(kind).schema))


def compose(
    config_name: str | None = "config",
    overrides: Sequence[str] = (),
    return_hydra_config: bool = False,
) -> DictConfig:
    """Hydra's composition of ``conf/<config_name>.yaml`` (None: only the overrides) with
    ``overrides``, the schemas registered first. Inside a running Hydra app (a sweep job,
    where a second initialisation is refused) it composes with that app's Hydra."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    register()
    kwargs: dict[str, Any] = dict(
        config_name=config_name, overrides=list(overrides), return_hydra_config=return_hydra_config
    )
    if GlobalHydra.instance().is_initialized():
        return hydra_compose(**kwargs)
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return hydra_compose(**kwargs)


@functools.cache
def _composed(group: str, name: str) -> dict[str, Any]:
    folder = conf_dir()
    if not (folder / group / f"{name}.yaml").is_file():
        choices = sorted(p.stem for p in (folder / group).glob("*.yaml"))
        raise FileNotFoundError(f"no config {group}/{name}.yaml; choices: {choices}")
    cfg = compose(None, [f"+{group}={name}"])
    out = OmegaConf.to_container(cfg[group], resolve=True)
    assert isinstance(out, dict)
    return out


def load_config(group: str, name: str) -> dict[str, Any]:
    """``conf/<group>/<name>.yaml`` composed by Hydra (its schema's defaults, then the file's
    values), as a plain dict. For entry points, benchmarks and tests; library code receives
    configs."""
    return copy.deepcopy(_composed(group, name))
