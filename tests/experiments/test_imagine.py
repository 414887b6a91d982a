"""The agent's own simulation (Dyna's imagined balls, ``td3.model_rollouts``): an episode as
the agent knows it (``Episode.as_estimated``) played in ``TableTennisProblem.internal_env``
predicts the true outcome when the agent's ball is the true one and the estimate is exact;
imagined transitions carry those predictions into the replay buffer; Pure RL refuses it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from ttrl.training.evaluation import batch_seed
from ttrl.training.problem import TableTennisProblem
from ttrl.training.store import load_config
from ttrl.training.trainer import TD3Trainer, TrainSettings

# Noise-free vision: the state estimate is the flight's own up to the (1, 1, 2) fit.
EXACT = {**load_config("env", "default"), "vision": {"noise_std": 0.0}}


def _true_ball(agent: str) -> TableTennisProblem:
    """``agent`` whose world model is the simulator's ball (world_model null: the env's
    predictor, here the true ball)."""
    cfg = {**load_config("agent", agent), "world_model": None}
    return TableTennisProblem(cfg, EXACT)


def test_as_estimated_by_hand() -> None:
    problem = _true_ball("model_based")
    env = problem.make_env(3, seed=4, evaluation=True)
    env.reset()
    ep = env.base_env.episode if hasattr(env, "base_env") else env.episode
    known = ep.as_estimated()
    t = ep.obs.times
    torch.testing.assert_close(known.obs.times, t - t[:, -1:])
    assert float(known.obs.times[:, -1].abs().max()) == 0.0
    torch.testing.assert_close(known.launch.pos, ep.obs.est_pos)
    torch.testing.assert_close(known.launch.vel, ep.obs.est_vel)
    torch.testing.assert_close(known.target, ep.target)
    torch.testing.assert_close(known.q_init, ep.q_init)
    assert known.launch.spin is None and known.launch.pre_bounces is None


def test_internal_world_with_the_true_ball_predicts_the_true_outcome() -> None:
    """The ball launched from the estimate at the latest frame meets the same swings as the
    true launch: 12 balls x 8 actions (the model-based action and perturbations), return
    flags equal for >= 95 % (a stroke start one latency, 38 ms, off flips 2 of these 12
    balls' own flags: 83 %), landing points within centimetres (the fit of a drag flight is
    not exact)."""
    problem = _true_ball("model_based")
    env = problem.make_env(12, 7, evaluation=True)
    base = env.base_env if hasattr(env, "base_env") else env
    agent = problem.make_model_based(env)
    env.set_seed(batch_seed(7, 0, "validation"))
    obs = env.reset()
    act = agent(obs.clone())["action"].double()
    g = torch.Generator().manual_seed(1)
    noise = (2 * torch.rand(12, 7, 10, generator=g, dtype=torch.float64) - 1) * torch.tensor(
        [0.1] * 3 + [0.17] * 3 + [0.5] * 3 + [0.1], dtype=torch.float64
    )
    cand = torch.cat([act.unsqueeze(1), act.unsqueeze(1) + noise], 1).reshape(-1, 10)
    rows = torch.arange(12).repeat_interleave(8)

    def play(sim, episode):  # type: ignore[no-untyped-def]
        td = sim.replay(episode.index(rows))
        td["action"] = cand.float()
        info = sim.step(td)["next", "info"]
        return info["returned"].reshape(-1).numpy(), info["distance"].reshape(-1).numpy()

    from ttrl.envs import TableTennisEnv

    truth = TableTennisEnv(problem.env_settings(True), batch_size=96, seed=0, arm=problem.arm)
    got, d_got = play(truth, base.episode)
    pred, d_pred = play(problem.internal_env(96), base.episode.as_estimated())
    assert got.mean() > 0.15  # there are returns to compare (23 of 96)
    assert (pred == got).mean() >= 0.95
    both = got & pred
    err = np.abs(d_pred[both] - d_got[both])
    assert np.median(err) < 0.03 and err.max() < 0.2


def test_imagined_transitions_predict_the_played_rewards(tmp_path: Path) -> None:
    """std 0: each ball's imagined action is the played one, and with the true ball its
    predicted reward is the real one (>= 90 % within 0.5 of the 0-6.5 reward); the trainer
    adds model_rollouts imagined transitions per real ball to the buffer."""
    problem = _true_ball("hybrid_rl_mb")
    env = problem.make_env(16, seed=3)
    td = env.reset()
    td["action"] = 0.2 * torch.randn(16, 10, generator=torch.Generator().manual_seed(0))
    data = env.step(td)
    real = data["next", "reward"].reshape(-1)
    syn = problem.imagine(env, data, 2, 0.0, torch.Generator().manual_seed(0))
    assert syn.shape == (32,)
    torch.testing.assert_close(syn["action"], td["action"].repeat_interleave(2, 0))
    torch.testing.assert_close(syn["observation"], data["observation"].repeat_interleave(2, 0))
    diff = (syn["next", "reward"].reshape(-1) - real.repeat_interleave(2)).abs()
    # a hit, net or landing flag that differs moves the reward by >= 1; the distance and
    # net-height terms by tenths for centimetres
    assert (diff < 0.5).float().mean() >= 0.9
    wide = problem.imagine(env, data, 3, 0.5, torch.Generator().manual_seed(0))
    assert float(wide["action"].abs().max()) <= 1.0  # clipped to the box
    assert not torch.equal(wide["action"], td["action"].repeat_interleave(3, 0))

    cfg = load_config("agent", "hybrid_rl_mb")
    cfg["td3"] = {**cfg.get("td3", {}), "model_rollouts": 3, "buffer_size": 1000, "batch_size": 16}
    small = TableTennisProblem(cfg, load_config("env", "default"))
    s = TrainSettings(episodes=100, env_batch=50, eval_episodes=0, progress=False, threads=1)
    trainer = TD3Trainer(small, s, seed=0, run_dir=tmp_path)
    trainer.train()
    assert len(trainer.replay) == 100 * (1 + 3)


def test_model_free_agents_refuse_model_rollouts() -> None:
    cfg = load_config("agent", "pure_rl")
    cfg["td3"] = {**cfg.get("td3", {}), "model_rollouts": 4}
    with pytest.raises(ValueError, match="model_rollouts"):
        TableTennisProblem(cfg, load_config("env", "default"))
    from ttrl.training.td3 import TD3Config

    with pytest.raises(ValueError, match="model_rollout_std"):
        TD3Config(model_rollout_std=-1.0)
    with pytest.raises(ValueError, match="model_rollouts"):
        dataclasses.replace(TD3Config(), model_rollouts=-2)
