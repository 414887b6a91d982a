"""The one config mechanism (ttrl.config): the YAML files select their group's schema, bad
values on the command line or in a mapping fail naming the key, and library code builds
its defaults without reading any YAML."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from ttrl.agents.registry import agent_kind
from ttrl.config import conf_dir, structured
from ttrl.envs.config import EnvConfig
from ttrl.kinematics import Arm
from ttrl.kinematics.config import RobotConfig
from ttrl.training.trainer import TrainSettings

SCHEMAS = {"robot": RobotConfig, "env": EnvConfig, "train": TrainSettings}


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


@pytest.mark.parametrize("group", sorted(SCHEMAS))
def test_every_file_of_a_group_selects_its_schema(group: str) -> None:
    files = sorted((conf_dir() / group).glob("*.yaml"))
    assert files
    for path in files:
        cfg = _compose([f"{group}={path.stem}"])
        assert OmegaConf.get_type(cfg, group) is SCHEMAS[group], path.name


def test_every_agent_file_selects_its_kinds_schema() -> None:
    for path in sorted((conf_dir() / "agent").glob("*.yaml")):
        cfg = _compose([f"agent={path.stem}"])
        assert OmegaConf.get_type(cfg, "agent") is agent_kind(cfg.agent.kind).schema, path.name


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("env.vision.rate=fast", "env.vision.rate"),  # not a number
        ("env.vision.fps=100", "env.vision.fps"),  # no such key
        ("robot.velocity_scale=abc", "robot.velocity_scale"),
        ("train.episodes=many", "train.episodes"),
        ("robot.nmae=1", "robot.nmae"),
        ("agent=model_based agent.timing.aware=maybe", "agent.timing.aware"),
        ("agent=pure_rl agent.action.time_rnage=[0.3,0.9]", "agent.action.time_rnage"),
    ],
)
def test_a_bad_override_fails_at_composition_naming_the_key(override: str, key: str) -> None:
    with pytest.raises(Exception, match=key.replace(".", r"\.")):
        _compose(override.split())


@pytest.mark.parametrize(
    ("cls", "cfg", "key"),
    [
        (EnvConfig, {"vision": {"fps": 100}}, r"env\.vision\.fps: unknown key"),
        (EnvConfig, {"vision": {"rate": "fast"}}, r"env\.vision\.rate"),
        (EnvConfig, {"vision": {"rate": -1.0}}, r"vision\.rate"),  # the dataclass' own check
        (RobotConfig, {"racket": {"handle": 0.1}}, r"robot\.racket\.handle: unknown key"),
        (RobotConfig, {"home_deg": "zeros"}, r"robot\.home_deg"),
        (TrainSettings, {"episodes": 105, "env_batch": 10}, r"train\.episodes"),
    ],
)
def test_structured_names_the_bad_key(cls: type, cfg: dict, key: str) -> None:
    with pytest.raises(ValueError, match=key):
        structured(cls, cfg, {EnvConfig: "env", RobotConfig: "robot"}.get(cls, "train"))


def test_structured_merges_onto_the_defaults() -> None:
    env = structured(EnvConfig, {"vision": {"noise_std": 0.01}}, "env")
    assert env.vision.noise_std == 0.01 and env.vision.rate == 63.0
    assert env == EnvConfig.from_mapping(OmegaConf.create({"vision": {"noise_std": 0.01}}))
    assert structured(EnvConfig, None, "env") == EnvConfig()


def test_defaults_need_no_yaml(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    # Library defaults come from the dataclasses: with the conf folder gone they still build.
    monkeypatch.setenv("TTRL_CONF_DIR", str(tmp_path / "missing"))
    with pytest.raises(FileNotFoundError):
        conf_dir()
    arm = Arm.default()
    limits = [math.radians(v) for v in (180.0, 180.0, 220.0, 220.0, 200.0, 200.0)]  # IV-B
    assert arm.velocity_limits.tolist() == pytest.approx(limits, rel=1e-15)
    assert EnvConfig.default().vision.n_obs == 7  # the paper's 7 observations
    assert TrainSettings().episodes == 1500
