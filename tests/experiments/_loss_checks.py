"""Assertions shared by the TD3 loss tests."""

from __future__ import annotations

import torch


def assert_only_critics_get_gradients(loss) -> None:
    """After ``backward()`` of a value loss: every critic parameter has a non-zero gradient
    and no actor parameter has one (the value loss does not train the actor)."""
    critic_params = loss.qvalue_network_params.flatten_keys()
    grads = [p.grad for p in critic_params.values() if isinstance(p, torch.nn.Parameter)]
    assert grads and all(g is not None and float(g.abs().sum()) > 0 for g in grads)
    actor_params = loss.actor_network_params.flatten_keys().values()
    assert all(getattr(p, "grad", None) is None for p in actor_params)


def fit_critics(loss, cfg, batch, steps: int = 400) -> None:
    """``steps`` Adam steps of the critics alone on the value loss of one fixed ``batch``."""
    from ttrl.training.td3 import make_optimizers

    _, critic_opt = make_optimizers(loss, cfg)
    for _ in range(steps):
        q_loss, _ = loss.value_loss(batch)
        critic_opt.zero_grad()
        q_loss.backward()
        critic_opt.step()
