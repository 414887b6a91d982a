"""HitPointTransform: the hybrid/model-based agents' ``pred_*`` observation, computed on the
agent side, equals what the env computed itself before (the same formula: select_hit_point
on the unrounded state estimate from the arm's home, with the env's predictor, planner and
hit_point settings), on reset and on step."""

from __future__ import annotations

import torch
from torchrl.envs import TransformedEnv

from ttrl.agents.hit_point import select_hit_point
from ttrl.agents.registry import agent_kind, agent_kinds
from ttrl.agents.scripted import scripted_action
from ttrl.agents.transforms import HitPointTransform
from ttrl.envs import TableTennisEnv


def _old_prediction(env: TableTennisEnv) -> dict[str, torch.Tensor]:
    """The env's former ``pred_*`` observation (envs/env.py before the transform existed)."""
    ep, hp = env.episode, env.config.hit_point
    q_init = env.arm.home.expand(ep.obs.est_pos.shape[0], -1).clone()
    hit = select_hit_point(
        ep.obs.est_pos, ep.obs.est_vel, env.arm, q_init, env.predictor_model,
        env.planner_config, horizon=hp["horizon"], dt=hp["dt"],
    )  # fmt: skip
    f32 = torch.float32
    return {
        "pred_hit_pos": hit.pos.to(f32),
        "pred_hit_time": (hit.time - env.config.vision.latency).to(f32).unsqueeze(-1),
        "pred_ball_vel": hit.ball_vel.to(f32),
        "pred_valid": hit.valid.unsqueeze(-1),
    }


def test_prediction_equals_the_env_side_formula() -> None:
    # A predictor different from the true ball and a planner override: the transform must
    # take the env's settings, not defaults.
    cfg = {"predictor_ball": {"drag": 0.11}, "planner": {"min_hit_height": 0.3}}
    base = TableTennisEnv(cfg, batch_size=48, seed=11)
    env = TransformedEnv(base, HitPointTransform.from_env(base))
    td = env.reset()
    ref = _old_prediction(base)
    assert bool(ref["pred_valid"].any()) and not bool(ref["pred_valid"].all())  # both kinds
    for key, val in ref.items():
        assert td[key].dtype == val.dtype and torch.equal(td[key], val), key
    td["action"] = scripted_action(td, env.arm, env.ball_model)
    out = env.step(td)["next"]
    for key, val in ref.items():  # the step's observation: the same episode, the same values
        assert torch.equal(out[key], val), key
    # A new reset gives new balls and their own prediction (the cache follows the input).
    td2 = env.reset()
    ref2 = _old_prediction(base)
    assert not torch.equal(ref2["pred_hit_pos"], ref["pred_hit_pos"])
    for key, val in ref2.items():
        assert torch.equal(td2[key], val), key


def test_registry_names_the_kinds_and_rejects_others() -> None:
    import pytest

    assert agent_kinds() == ("model_based", "pure_rl", "hybrid_rl")
    assert agent_kind("hybrid_rl").hit_point and agent_kind("hybrid_rl").learning
    # The model-based agent predicts the ball itself from the state estimate.
    assert not agent_kind("model_based").hit_point and not agent_kind("model_based").learning
    assert not agent_kind("pure_rl").hit_point
    with pytest.raises(ValueError, match="agent.kind"):
        agent_kind("sac")
