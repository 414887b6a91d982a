"""conf/env/perturbed.yaml, the second world of Table IV in simulation: its ball is the real
balls' and its predictor the nominal one, its launches are a human's (about 4 m/s, V-B)."""

from __future__ import annotations

import torch

from ttrl.envs.config import EnvConfig
from ttrl.envs.launch import sample_launch
from ttrl.training.store import load_config


def test_perturbed_world_keeps_the_nominal_predictor_and_is_slower() -> None:
    world = EnvConfig.from_mapping(load_config("env", "perturbed"))
    nominal = EnvConfig.default()
    # The agents' prediction stays the nominal world's ball; the true ball is another one.
    assert world.predictor_model() == nominal.ball_model()
    assert world.ball_model() != nominal.ball_model()
    assert world.ball_model().drag < nominal.ball_model().drag
    # The motors are derated, the planner's arm is not (robot config untouched).
    assert world.actuator.velocity_scale == 0.9 and nominal.actuator.velocity_scale == 1.0
    # V-B: "the average initial ball velocity was estimated to be about 4 m/s"; the nominal
    # launches are the paper's simulation ones (mean 5.3 m/s, V-A-2).
    gen = torch.Generator().manual_seed(3)
    slow = sample_launch(400, world.launch, world.ball_model(), gen).speed
    fast = sample_launch(400, nominal.launch, nominal.ball_model(), gen).speed
    assert 3.7 <= float(slow.mean()) <= 4.4
    assert 5.0 <= float(fast.mean()) <= 5.6
    assert float(slow.max()) < float(fast.mean())
