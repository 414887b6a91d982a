"""Every composed config a user runs, as plain resolved dicts (the Hydra node left out):
``python tests/config/_composed.py OUT.json`` writes them; tests/config/test_composed.py
compares today's against the file written at commit 2986575 (the frozen Table III sweep)."""

from __future__ import annotations

import dataclasses
import json
import sys
from typing import Any

import torch
from omegaconf import OmegaConf

from ttrl.config import conf_dir
from ttrl.training.store import compose


def _cases() -> dict[str, tuple[str, list[str]]]:
    conf = conf_dir()
    cases: dict[str, tuple[str, list[str]]] = {"config": ("config", [])}
    for p in sorted((conf / "experiment").glob("*.yaml")):
        cases[f"experiment={p.stem}"] = ("config", [f"+experiment={p.stem}"])
    for p in sorted((conf / "agent").glob("*.yaml")):
        cases[f"agent={p.stem}"] = ("config", [f"agent={p.stem}"])
        cases[f"evaluate agent={p.stem}"] = ("evaluate", [f"agent={p.stem}"])
    for p in sorted((conf / "env").glob("*.yaml")):
        cases[f"env={p.stem}"] = ("config", [f"env={p.stem}"])
    for p in sorted((conf / "train").glob("*.yaml")):
        cases[f"train={p.stem}"] = ("config", [f"train={p.stem}"])
    for name in ("evaluate", "identify", "render"):
        cases[name] = (name, [])
    return cases


def composed(name: str, overrides: list[str]) -> dict[str, Any]:
    """``name`` composed with ``overrides``: a plain resolved dict without ``hydra``."""
    cfg = compose(name, overrides)
    out = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(out, dict)
    out.pop("hydra", None)
    return out


def _plain(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, torch.Tensor):
        return x.tolist()
    return x


def built(cfg: dict[str, Any]) -> dict[str, Any]:
    """The objects a run builds from ``cfg``: env, agent, TD3 and train settings, the arm."""
    from ttrl.training.problem import TableTennisProblem
    from ttrl.training.trainer import TrainSettings

    out: dict[str, Any] = {}
    if "train" in cfg:
        out["train"] = _plain(TrainSettings.from_mapping(cfg["train"]))
    if "agent" not in cfg:
        return out
    p = TableTennisProblem(cfg["agent"], cfg["env"], cfg.get("robot"))
    out["env"] = _plain(p.env_config)
    out["td3"] = _plain(p.td3)
    out["agent"] = _plain(p.model_based_config if p.mapping is None else p.mapping.config)
    arm = p.arm
    out["arm"] = {
        "dh": [_plain(r) for r in arm.dh],
        "position_limits": arm.position_limits.tolist(),
        "velocity_limits": arm.velocity_limits.tolist(),
        "home": arm.home.tolist(),
        "base": [t.tolist() for t in arm.base_pose],
        "racket_offset": arm.racket_offset.tolist(),
        "racket": [arm.racket_radius, arm.racket_thickness, arm.link_radius],
        "joint_names": list(arm.joint_names),
    }
    return out


def all_composed() -> dict[str, dict[str, Any]]:
    out = {}
    for key, (name, ov) in _cases().items():
        cfg = composed(name, ov)
        out[key] = {"composed": cfg, "built": built(cfg)}
    return out


if __name__ == "__main__":
    data = all_composed()
    with open(sys.argv[1], "w") as f:  # one case a line: a changed case shows in a diff
        f.write("{\n")
        f.write(",\n".join(f"{json.dumps(k)}: {json.dumps(data[k], sort_keys=True)}" for k in data))
        f.write("\n}\n")
