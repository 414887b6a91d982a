"""The one config mechanism: Hydra structured configs.

Defaults and validation live in config dataclasses, each beside the code it configures (the
*schema* of a config group); :mod:`ttrl.training.store` (the top of the pipeline, since
the schemas come from every stage) registers them in Hydra's ``ConfigStore`` as
``<group>/base_<group>``, and the YAML files under ``conf/`` select a schema in their
defaults list and override values::

    # conf/env/ideal.yaml
    defaults:
      - base_env        # ttrl.envs.EnvConfig: every key, its default, its type
      - _self_
    actuator:
      enabled: false

Hydra validates at composition (an unknown key or a value of the wrong type fails naming
``group.key``); the dataclass' ``__post_init__`` checks the values (ranges, choices) and
raises ``ValueError`` naming the key. Library code receives config objects (or a mapping it
turns into one with :func:`structured`) and never reads YAML: composing ``conf/``
(``ttrl.training.store.compose`` / ``load_config``) is for entry points, benchmarks and
tests. This package is the ground floor: it imports no other ``ttrl`` package.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any, TypeVar

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

T = TypeVar("T")


def conf_dir() -> Path:
    """The ``conf/`` folder: ``$TTRL_CONF_DIR`` if set, else the one beside the package.

    Finding it registers nothing: an entry point that composes it calls
    :func:`ttrl.training.store.register` first (the schemas its YAML files select).
    """
    env = os.environ.get("TTRL_CONF_DIR")
    path = Path(env) if env else Path(__file__).resolve().parent.parent.parent / "conf"
    if not path.is_dir():
        raise FileNotFoundError(
            f"ttrl config folder not found at {path}; install ttrl from a clone "
            "(pip install -e .) or set TTRL_CONF_DIR"
        )
    return path


@functools.cache
def schema_node(cls: type) -> DictConfig:
    """The structured node of ``cls`` (built once: it calls the default factories; merging
    onto it copies it). Writable even for a frozen dataclass: the YAML files and the
    command line override its values; the frozen instance comes out of ``to_object``."""
    node = OmegaConf.structured(cls)
    OmegaConf.set_readonly(node, False)
    return node


def structured(cls: type[T], cfg: Any, name: str) -> T:
    """An instance of config dataclass ``cls`` from ``cfg``: an instance (returned as it is),
    None (the defaults), or a (partial) mapping / ``DictConfig`` merged onto the defaults.

    Raises ``ValueError`` naming the key (``<name>.<key>``) for an unknown key, a value of the
    wrong type, or a value the dataclass rejects.
    """
    if isinstance(cfg, cls):
        return cfg
    if cfg is None:
        cfg = {}
    if not isinstance(cfg, DictConfig | dict) and not hasattr(cfg, "items"):
        raise ValueError(f"{name} config must be a mapping, got {type(cfg).__name__}")
    try:
        node = OmegaConf.merge(schema_node(cls), cfg)
        out = OmegaConf.to_object(node)
    except ConfigKeyError as err:
        key = f"{name}.{err.full_key}" if err.full_key else name
        parent = err.parent_node if hasattr(err, "parent_node") else None
        known = sorted(parent.keys()) if isinstance(parent, DictConfig) else None
        hint = f"; known: {known}" if known else ""
        raise ValueError(f"{key}: unknown key{hint}") from None
    except OmegaConfBaseException as err:
        key = f"{name}.{err.full_key}" if getattr(err, "full_key", None) else name
        msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(f"{key}: {msg}") from None
    assert isinstance(out, cls)
    return out


def check_keys(name: str, cfg: Any, known: set[str]) -> None:
    """Raise ``ValueError`` naming ``name`` if mapping ``cfg`` has keys outside ``known``
    (a typo in a config must not be silently ignored)."""
    unknown = set(cfg) - known
    if unknown:
        raise ValueError(f"{name}: unknown keys {sorted(unknown)}; known: {sorted(known)}")
