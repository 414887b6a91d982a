"""The per-term critic (``td3.critic_head: terms``): the reward's term bounds by hand, each
head's value and the loss against a hand binary cross-entropy (each critic run on its own),
a fit of known event rewards, clear errors (no terms, a bootstrapped or an incomplete
transition), and a training run whose buffer keeps terms that add up to the reward for real,
relabelled and imagined transitions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from _loss_checks import assert_only_critics_get_gradients, fit_critics
from tensordict import TensorDict

from ttrl.envs.config import RewardConfig
from ttrl.envs.reward import TERMS, reward_bounds, term_bounds
from ttrl.training.problem import BanditProblem, TableTennisProblem
from ttrl.training.store import load_config
from ttrl.training.td3 import (
    RewardTerms,
    TD3Config,
    init_lazy,
    make_actor,
    make_critic,
    make_loss,
    value_scale,
)
from ttrl.training.trainer import TD3Trainer, TrainSettings

BOUNDS = {"r_a": (0.0, 2.0), "r_b": (-1.0, 1.0)}


def _batch(n: int, reward_a: torch.Tensor, reward_b: torch.Tensor, act: torch.Tensor) -> TensorDict:
    done = torch.ones(n, 1, dtype=torch.bool)
    obs = torch.randn(n, 3, generator=torch.Generator().manual_seed(5))
    return TensorDict(
        {
            "observation": obs,
            "action": act,
            "next": {
                "observation": obs.clone(),
                "reward": (reward_a + reward_b).unsqueeze(-1),
                "done": done,
                "terminated": done.clone(),
                "info": {"r_a": reward_a.unsqueeze(-1), "r_b": reward_b.unsqueeze(-1)},
            },
        },
        batch_size=[n],
    )


def test_term_bounds_by_hand() -> None:
    cfg = RewardConfig(w_hit=2.0, w_net=0.5, w_height=1.5, w_land=1.0, w_distance=0.25)
    assert term_bounds(cfg) == {
        "r_hit": (0.0, 2.0),
        "r_net": (0.0, 0.5),
        "r_height": (-1.5, 1.5),
        "r_land": (0.0, 1.0),
        "r_distance": (0.0, 0.25),
    }
    assert tuple(term_bounds(cfg)) == TERMS
    assert reward_bounds(cfg) == pytest.approx((-1.5, 5.25))


def test_value_and_loss_are_the_heads_sum_and_cross_entropy() -> None:
    torch.manual_seed(3)
    cfg = TD3Config(hidden=(16, 16), critics=3, critic_head="terms")
    actor, critic = make_actor(3, 2, cfg), make_critic(3, 2, cfg, value_terms=BOUNDS)
    n = 20
    g = torch.Generator().manual_seed(0)
    r_a = 2.0 * (torch.rand(n, generator=g) > 0.5).float()  # an event: 0 or w = 2
    r_b = torch.rand(n, generator=g) * 2.0 - 1.0  # a score in [-1, 1]
    td = _batch(n, r_a, r_b, torch.rand(n, 2, generator=g) * 2 - 1)
    init_lazy([actor, critic], td.clone())
    loss, _ = make_loss(actor, critic, 2, cfg)
    got, meta = loss.value_loss(td.clone())
    p = np.stack([r_a.numpy() / 2.0, (r_b.numpy() + 1.0) / 2.0], 1)  # [n, 2] in [0, 1]
    want, values = 0.0, []
    with torch.no_grad():
        for i in range(cfg.critics):
            with loss.qvalue_network_params[i].to_module(critic):
                out = critic(td.clone())
            z = out["state_action_logits"].double().numpy()
            s = 1.0 / (1.0 + np.exp(-z))
            want += -(p * np.log(s) + (1 - p) * np.log(1 - s)).sum(1).mean()
            values.append((0.0 + 2.0 * s[:, 0]) + (-1.0 + 2.0 * s[:, 1]))
            np.testing.assert_allclose(out["state_action_value"].squeeze(-1), values[-1], rtol=1e-5)
    assert float(got.detach()) == pytest.approx(want, rel=1e-5)
    np.testing.assert_allclose(meta["pred_value"][0].numpy(), values[0], rtol=1e-5)
    np.testing.assert_allclose(meta["target_value"].numpy(), (r_a + r_b).numpy(), rtol=1e-6)
    got.backward()
    assert_only_critics_get_gradients(loss)


def test_value_scale_is_what_the_heads_mean() -> None:
    """A checkpoint keeps the term bounds (``value_scale``), a scalar critic has none."""
    terms = make_critic(3, 2, TD3Config(hidden=(8,), critic_head="terms"), value_terms=BOUNDS)
    assert value_scale(terms) == {"terms": {"r_a": [0.0, 2.0], "r_b": [-1.0, 1.0]}}
    assert value_scale(make_critic(3, 2, TD3Config(hidden=(8,)))) is None


def test_critic_fits_event_rewards() -> None:
    """Term a: 2 where action[0] > 0 (an event); term b: action[1] in [-1, 1] (a score):
    after training the value is their sum away from the event's boundary."""
    torch.manual_seed(0)
    cfg = TD3Config(hidden=(64, 64), critic_head="terms", critic_lr=3e-3)
    actor, critic = make_actor(3, 2, cfg), make_critic(3, 2, cfg, value_terms=BOUNDS)
    n = 512
    act = torch.rand(n, 2, generator=torch.Generator().manual_seed(1)) * 2 - 1
    r_a, r_b = 2.0 * (act[:, 0] > 0).float(), act[:, 1].clone()
    td = _batch(n, r_a, r_b, act)
    init_lazy([actor, critic], td.clone())
    loss, _ = make_loss(actor, critic, 2, cfg)
    fit_critics(loss, cfg, td)
    with torch.no_grad(), loss.qvalue_network_params[0].to_module(critic):
        pred = critic(td.select("observation", "action").clone())["state_action_value"]
    err = (pred.squeeze(-1) - (r_a + r_b)).abs()
    inner = act[:, 0].abs() > 0.2
    assert float(err[inner].median()) < 0.1
    assert float(err[inner].max()) < 0.6


def test_bad_input_names_the_option(tmp_path: Path, one_batch: TrainSettings) -> None:
    cfg = TD3Config(hidden=(8,), critic_head="terms")
    with pytest.raises(ValueError, match=r"td3\.critic_head"):
        make_critic(3, 2, cfg)  # no terms given
    with pytest.raises(ValueError, match=r"td3\.critic_head.*low < high"):
        RewardTerms({"r_a": (1.0, 1.0)})
    settings = one_batch
    with pytest.raises(ValueError, match=r"td3\.critic_head"):
        TD3Trainer(BanditProblem(cfg), settings, seed=0, run_dir=tmp_path)  # no reward terms
    actor, critic = make_actor(3, 2, cfg), make_critic(3, 2, cfg, value_terms=BOUNDS)
    td = _batch(4, torch.zeros(4), torch.zeros(4), torch.zeros(4, 2))
    init_lazy([actor, critic], td.clone())
    loss, _ = make_loss(actor, critic, 2, cfg)
    boot = td.clone()
    boot["next", "terminated"][1] = False  # a transition with a next value to bootstrap
    with pytest.raises(ValueError, match=r"td3\.critic_head: terms needs one-step"):
        loss.value_loss(boot)
    part = td.clone()
    del part["next", "info", "r_b"]
    with pytest.raises(ValueError, match=r"lack next/info \['r_b'\]"):
        loss.value_loss(part)


def test_trained_buffer_keeps_terms_that_add_up_to_the_reward(tmp_path: Path) -> None:
    """Hybrid RL with relabelled and imagined transitions: every stored transition's five
    terms add up to its reward (the relabelled distance term, the imagined predictions)."""
    cfg = load_config("agent", "hybrid_rl")
    cfg["td3"] = {
        **cfg.get("td3", {}),
        "critic_head": "terms",
        "relabel_targets": 1,
        "model_rollouts": 2,
        "buffer_size": 1000,
        "batch_size": 16,
    }
    problem = TableTennisProblem(cfg, load_config("env", "default"))
    s = TrainSettings(episodes=50, env_batch=50, eval_episodes=0, progress=False, threads=1)
    trainer = TD3Trainer(problem, s, seed=0, run_dir=tmp_path)
    trainer.train()
    stored = trainer.replay[: len(trainer.replay)]
    assert len(stored) > 50 * 3  # real, imagined and their relabelled copies
    info = stored["next", "info"]
    total = sum(info[k].reshape(-1) for k in TERMS)
    torch.testing.assert_close(total, stored["next", "reward"].reshape(-1), atol=1e-5, rtol=0)
    assert trainer.updates > 0
