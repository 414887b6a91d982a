"""Simulation and the TorchRL environment (section V-A).

``TableTennisEnv`` is a batched single-step TorchRL env over two simulators with the same
episode: the pure-torch backend (``backend: torch``, default, fast) and the PyBullet world
(``backend: pybullet``, the paper's simulator). Importing this package registers the
gymnasium id ``ttrl/TableTennis-v0``.
"""

from __future__ import annotations

from ttrl.envs.config import EnvConfig
from ttrl.envs.env import Episode, StepRecord, TableTennisEnv, make_env
from ttrl.envs.gym import ENV_ID, register_gym
from ttrl.envs.launch import Launch, sample_launch
from ttrl.envs.outcome import Outcome, Termination
from ttrl.envs.reward import reward_terms
from ttrl.envs.tracking import ArmMotion, track

register_gym()

__all__ = [
    "ENV_ID",
    "ArmMotion",
    "EnvConfig",
    "Episode",
    "Launch",
    "Outcome",
    "StepRecord",
    "TableTennisEnv",
    "Termination",
    "make_env",
    "register_gym",
    "reward_terms",
    "sample_launch",
    "track",
]
