"""EnvConfig: the schema of the env group holds the defaults (conf/env/default.yaml selects it
unchanged), partial overrides merge, bad settings fail by name."""

from __future__ import annotations

import dataclasses
import math

import pytest

from ttrl.envs.config import EnvConfig
from ttrl.training.store import load_config


def test_the_default_world_is_the_dataclass_defaults() -> None:
    assert EnvConfig.from_mapping(load_config("env", "default")) == EnvConfig()


def test_every_composed_key_is_a_field() -> None:
    raw = load_config("env", "default")
    fields = {f.name for f in dataclasses.fields(EnvConfig)}
    assert set(raw) == fields


def test_partial_override_merges_on_defaults() -> None:
    cfg = EnvConfig.from_mapping(
        {
            "backend": "pybullet",
            "vision": {"noise_std": 0.01},
            "launch": {"bounce_time": [0.45, 0.5]},
        }
    )
    assert cfg.backend == "pybullet"
    assert cfg.vision.noise_std == 0.01
    assert cfg.vision.rate == 63.0  # untouched default
    assert cfg.launch.bounce_time == (0.45, 0.5)


def test_action_bounds_are_si_and_radians() -> None:
    low, high = EnvConfig().action.bounds()
    assert len(low) == len(high) == 10
    assert math.isclose(high[3], math.pi) and math.isclose(low[5], -math.pi)
    assert (low[9], high[9]) == (0.05, 1.5)


@pytest.mark.parametrize(
    ("override", "name"),
    [
        ({"backend": "mujoco"}, "backend"),
        ({"contact": "engine"}, "contact"),  # engine needs the pybullet backend
        ({"target": "left"}, "target"),
        ({"vision": {"dropout": 1.0}}, "vision.dropout"),
        ({"vision": {"n_obs": 2}}, "vision.n_obs"),
        ({"launch": {"bounce_x": [0.1, 0.5]}}, "launch.bounce_x"),
        ({"launch": {"bounce_time": [0.6, 0.4]}}, "launch.bounce_time"),
        ({"tracking": {"time_constant": -1.0}}, "tracking.time_constant"),
        ({"sim": {"coarse_dt": 0.0105}}, "sim.coarse_dt"),
        ({"action": {"out_of_spec": "ignore"}}, "action.out_of_spec"),
        ({"ball": {"drag": -1.0}}, "ball"),
        ({"ball": {"spin": 1.0}}, "ball"),
        ({"planner": {"reach": 1.0}}, "planner"),
        ({"vision": {"fps": 100}}, "fps"),
        ({"colour": "red"}, "colour"),
    ],
)
def test_bad_settings_raise_naming_the_field(override: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        EnvConfig.from_mapping(override)


def test_hydra_dictconfig_is_accepted() -> None:
    from omegaconf import OmegaConf

    cfg = EnvConfig.from_mapping(OmegaConf.create({"target": "center", "sim": {"dt": 0.0005}}))
    assert cfg.target == "center" and cfg.sim.dt == 0.0005
