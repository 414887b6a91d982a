"""Critic options beyond the paper's TD3. The histogram critic (``td3.critic_head: hl_gauss``):
its target histogram against scipy's normal distribution, its value against a hand-computed
mean, a fit of a known multimodal reward, the reward bounds that set its range. The ensemble
actor (``td3.actor_critic``): its loss against each critic evaluated alone. Clear errors for
bad settings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from _loss_checks import assert_only_critics_get_gradients, fit_critics
from scipy.stats import norm
from tensordict import TensorDict

from ttrl.envs.config import RewardConfig
from ttrl.envs.reward import reward_bounds
from ttrl.training.problem import BanditProblem
from ttrl.training.td3 import (
    EnsembleTD3Loss,
    HistogramValue,
    TD3Config,
    hl_gauss_probs,
    init_lazy,
    make_actor,
    make_critic,
    make_loss,
)
from ttrl.training.trainer import TD3Trainer, TrainSettings


def test_target_histogram_is_the_normal_mass_per_bin() -> None:
    edges = np.linspace(-0.5, 6.5, 15)
    sigma = 0.4
    targets = np.array([-0.45, 0.0, 1.73, 4.2, 6.5])
    got = hl_gauss_probs(torch.tensor(targets), torch.tensor(edges), sigma).numpy()
    cdf = norm.cdf((edges[None, :] - targets[:, None]) / sigma)
    want = np.diff(cdf, axis=1) / (cdf[:, -1:] - cdf[:, :1])
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got.sum(1), 1.0, atol=1e-12)
    # Well inside the range its mean at the bin centres is the target (a symmetric spread).
    centres = 0.5 * (edges[1:] + edges[:-1])
    assert abs((got[2] * centres).sum() - 1.73) < 0.01


def test_value_is_the_histogram_mean() -> None:
    edges = torch.linspace(-1.0, 3.0, 5)  # centres -0.5, 0.5, 1.5, 2.5
    logits = torch.tensor([[0.0, 1.0, 2.0, -1.0], [3.0, 0.0, 0.0, 0.0]])
    head = HistogramValue(lambda a, o: logits, edges)  # type: ignore[arg-type]
    value, out = head(torch.zeros(2, 1), torch.zeros(2, 1))
    p = np.exp(logits.numpy()) / np.exp(logits.numpy()).sum(1, keepdims=True)
    np.testing.assert_allclose(value.squeeze(-1).numpy(), p @ [-0.5, 0.5, 1.5, 2.5], rtol=1e-6)
    assert out is logits


def test_critic_fits_a_multimodal_reward() -> None:
    """One-step transitions with reward 0 / 2 / 5 by the sign pattern of two action entries
    (a miss / a hit / a return, say): after training the critics' values match the reward."""
    torch.manual_seed(0)
    cfg = TD3Config(hidden=(64, 64), critic_head="hl_gauss", value_bins=51, critic_lr=3e-3)
    actor, critic = make_actor(2, 2, cfg), make_critic(2, 2, cfg, value_range=[-1.0, 6.0])
    n = 512
    obs = torch.randn(n, 2)
    act = torch.rand(n, 2) * 2 - 1
    reward = torch.where(act[:, 0] > 0, 2.0, 0.0) + torch.where(
        (act[:, 0] > 0) & (act[:, 1] > 0), 3.0, 0.0
    )
    batch = TensorDict(
        {
            "observation": obs,
            "action": act,
            "next": {
                "observation": obs,
                "reward": reward.unsqueeze(-1),
                "done": torch.ones(n, 1, dtype=torch.bool),
                "terminated": torch.ones(n, 1, dtype=torch.bool),
            },
        },
        batch_size=[n],
    )
    init_lazy([actor, critic], batch)
    loss, _ = make_loss(actor, critic, 2, cfg)
    assert isinstance(loss, EnsembleTD3Loss)
    fit_critics(loss, cfg, batch)
    with loss.qvalue_network_params[0].to_module(critic):
        pred = critic(batch.select("observation", "action").clone())["state_action_value"]
    err = (pred.squeeze(-1) - reward).abs()
    err = err.detach()
    assert float(err.median()) < 0.2
    # away from the two boundaries every class is told apart
    inner = (act.abs() > 0.2).all(-1)
    assert float(err[inner].max()) < 1.0


def test_reward_bounds_by_hand() -> None:
    assert reward_bounds(RewardConfig()) == pytest.approx((-0.5, 6.5))
    cfg = RewardConfig(w_hit=2.0, w_net=0.5, w_height=1.5, w_land=1.0, w_distance=0.0)
    assert reward_bounds(cfg) == pytest.approx((-1.5, 5.0))


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"critic_head": "hist"}, "td3.critic_head"),
        ({"value_bins": 1}, "td3.value_bins"),
        ({"value_range": [2.0, 1.0]}, "td3.value_range"),
        ({"value_range": [0.0]}, "td3.value_range"),
        ({"value_sigma": 0.0}, "td3.value_sigma"),
        ({"critics": 0}, "td3.critics"),
        ({"actor_critic": "min"}, "td3.actor_critic"),
    ],
)
def test_bad_settings_name_the_key(overrides: dict, key: str) -> None:
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        TD3Config.from_mapping(overrides)


def test_a_problem_without_bounds_needs_a_range(tmp_path: Path, one_batch: TrainSettings) -> None:
    cfg = TD3Config(hidden=(8,), critic_head="hl_gauss")
    with pytest.raises(ValueError, match=r"td3\.value_range"):
        make_critic(2, 2, cfg)

    class NoBounds(BanditProblem):
        value_range = None  # type: ignore[assignment]

    settings = one_batch
    with pytest.raises(ValueError, match=r"td3\.value_range"):
        TD3Trainer(NoBounds(cfg), settings, seed=0, run_dir=tmp_path)
    # with no value_range set, the problem's own bounds (the bandit's [-4, 0]) become the edges
    trainer = TD3Trainer(BanditProblem(cfg), settings, seed=0, run_dir=tmp_path)
    assert trainer.critic.module.edges[[0, -1]].tolist() == [-4.0, 0.0]


@pytest.mark.parametrize("actor_critic", ["first", "mean"])
def test_actor_climbs_the_first_critic_or_the_ensemble_mean(actor_critic: str) -> None:
    """The actor loss against each critic evaluated on its own (the functional parameters
    loaded one by one): minus the first critic's value (TD3) or minus the mean of all five."""
    torch.manual_seed(1)
    cfg = TD3Config(hidden=(16, 16), critics=5, actor_critic=actor_critic)
    actor, critic = make_actor(3, 2, cfg), make_critic(3, 2, cfg)
    td = TensorDict({"observation": torch.randn(32, 3)}, batch_size=[32])
    init_lazy([actor, critic], td.clone().set("action", torch.zeros(32, 2)))
    loss, _ = make_loss(actor, critic, 2, cfg)
    got, _ = loss.actor_loss(td.clone())
    with torch.no_grad():
        with loss.actor_network_params.to_module(actor):
            act = actor(td.clone())
        values = []
        for i in range(5):
            with loss.qvalue_network_params[i].to_module(critic):
                values.append(critic(act.clone())["state_action_value"].squeeze(-1))
    q = torch.stack(values)  # [5, 32]
    assert float(q.std(0).mean()) > 1e-3  # the five critics differ
    want = -q[0].mean() if actor_critic == "first" else -q.mean()
    assert float(got) == pytest.approx(float(want), rel=1e-5, abs=1e-7)
    # and its gradient reaches the actor only
    got.backward()
    params = loss.actor_network_params.flatten_keys()
    grads = {k: p.grad for k, p in params.items() if isinstance(p, torch.nn.Parameter)}
    assert grads and all(g is not None and torch.isfinite(g).all() for g in grads.values())
    critic_params = loss.qvalue_network_params.flatten_keys().values()
    assert all(getattr(p, "grad", None) is None for p in critic_params)


def test_histogram_value_loss_is_the_cross_entropy_against_the_smoothed_target() -> None:
    """One-step transitions (done): the value loss against a hand cross-entropy, each critic
    run on its own and the target histogram from scipy's normal; its gradient reaches every
    critic and not the actor."""
    torch.manual_seed(2)
    cfg = TD3Config(hidden=(16, 16), critics=3, critic_head="hl_gauss", value_bins=21)
    lo, hi = -1.0, 3.0
    actor, critic = make_actor(3, 2, cfg), make_critic(3, 2, cfg, value_range=[lo, hi])
    n = 24
    reward = torch.rand(n, 1) * 4.0 - 1.0
    done = torch.ones(n, 1, dtype=torch.bool)
    td = TensorDict(
        {
            "observation": torch.randn(n, 3),
            "action": torch.rand(n, 2) * 2 - 1,
            "next": {
                "observation": torch.randn(n, 3),
                "reward": reward,
                "done": done,
                "terminated": done.clone(),
            },
        },
        batch_size=[n],
    )
    init_lazy([actor, critic], td.clone())
    loss, _ = make_loss(actor, critic, 2, cfg)
    got, _ = loss.value_loss(td.clone())
    edges = np.linspace(lo, hi, cfg.value_bins + 1)
    sigma = cfg.value_sigma * (edges[1] - edges[0])
    cdf = norm.cdf((edges[None, :] - reward.numpy()) / sigma)
    probs = np.diff(cdf, axis=1) / (cdf[:, -1:] - cdf[:, :1])  # [n, bins]
    want = 0.0
    with torch.no_grad():
        for i in range(cfg.critics):
            with loss.qvalue_network_params[i].to_module(critic):
                logits = critic(td.clone())["state_action_logits"].double().numpy()
            logp = logits - np.log(np.exp(logits).sum(1, keepdims=True))
            want += -(probs * logp).sum(1).mean()
    assert float(got) == pytest.approx(want, rel=1e-5)
    got.backward()
    assert_only_critics_get_gradients(loss)
