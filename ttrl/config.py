"""Where the project's YAML configs live and how library code reads them.

Hydra entry points in ``experiments/`` compose ``conf/``; library code that
needs a default (``Arm.default()``, the planner's defaults) reads the same
files through :func:`load_config`, so each number exists in one place.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf


def conf_dir() -> Path:
    """The ``conf/`` folder: ``$TTRL_CONF_DIR`` if set, else the one beside the package."""
    env = os.environ.get("TTRL_CONF_DIR")
    path = Path(env) if env else Path(__file__).resolve().parent.parent / "conf"
    if not path.is_dir():
        raise FileNotFoundError(
            f"ttrl config folder not found at {path}; install ttrl from a clone "
            "(pip install -e .) or set TTRL_CONF_DIR"
        )
    return path


def load_config(group: str, name: str) -> dict[str, Any]:
    """``conf/<group>/<name>.yaml`` as a plain dict (interpolations resolved)."""
    path = conf_dir() / group / f"{name}.yaml"
    if not path.is_file():
        choices = sorted(p.stem for p in (conf_dir() / group).glob("*.yaml"))
        raise FileNotFoundError(f"no config {group}/{name}.yaml; choices: {choices}")
    raw = OmegaConf.load(path)
    # A defaults list of configs of the same group (as Hydra composes it): each merged in
    # order, this file's own keys at ``_self_`` (last when absent).
    defaults = raw.pop("defaults", None) if isinstance(raw, DictConfig) else None
    if defaults is not None:
        parts, own = [], False
        for entry in defaults:
            if entry == "_self_":
                parts.append(raw)
                own = True
            elif isinstance(entry, str):
                parts.append(OmegaConf.create(load_config(group, entry)))
            else:
                raise ValueError(
                    f"{group}/{name}.yaml: defaults entries must be config names, got {entry!r}"
                )
        if not own:
            parts.append(raw)
        raw = OmegaConf.merge(*parts)
    cfg = OmegaConf.to_container(raw, resolve=True)
    assert isinstance(cfg, dict)
    return cfg


def check_keys(name: str, cfg: Any, known: set[str]) -> None:
    """Raise ``ValueError`` naming ``name`` if mapping ``cfg`` has keys outside ``known``
    (a typo in a config must not be silently ignored)."""
    unknown = set(cfg) - known
    if unknown:
        raise ValueError(f"{name}: unknown keys {sorted(unknown)}; known: {sorted(known)}")
