"""A tiny synthetic contextual bandit with the table-tennis env's shape of problem.

Single-step, batched: the context is ``observation [N, d]`` uniform in [-1, 1]; the best
action is ``a* = tanh(W c)`` for a fixed random ``W``; the reward is
``-mean((a - a*)^2)``. A uniformly random policy scores ``-(1/3 + E[a*^2])`` on average,
the optimum 0. Used to check the TD3 machinery learns (tests, smoke runs).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase


class ContextualBanditEnv(EnvBase):
    """Batched single-step contextual bandit (TorchRL ``EnvBase``).

    Args:
        obs_dim: context size d.
        act_dim: action size k (actions in [-1, 1]^k).
        batch_size: N episodes per step.
        seed: seed of the env's generator (contexts) and of ``W`` (the task).
        task_seed: seed of ``W`` alone; defaults to 0 so that all envs share one task.
    """

    batch_locked = True

    def __init__(
        self,
        obs_dim: int = 4,
        act_dim: int = 3,
        batch_size: int = 16,
        seed: int | None = None,
        task_seed: int = 0,
    ) -> None:
        if obs_dim < 1 or act_dim < 1 or batch_size < 1:
            raise ValueError("obs_dim, act_dim and batch_size must be >= 1")
        super().__init__(device="cpu", batch_size=torch.Size([batch_size]))
        g = torch.Generator().manual_seed(task_seed)
        self.weight = torch.randn(act_dim, obs_dim, generator=g) / obs_dim**0.5 * 1.5
        self._gen = torch.Generator().manual_seed(0 if seed is None else int(seed))
        b = self.batch_size
        self.observation_spec = Composite(observation=Unbounded(shape=(*b, obs_dim)), shape=b)
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(*b, act_dim))
        self.reward_spec = Unbounded(shape=(*b, 1))
        self._ctx = torch.zeros(*b, obs_dim)

    def best_action(self, ctx: torch.Tensor) -> torch.Tensor:
        """``a* = tanh(W c)`` for contexts ``[N, d]``."""
        return torch.tanh(ctx @ self.weight.T)

    def random_policy_reward(self, n: int = 100_000) -> float:
        """Expected reward of uniform random actions (Monte Carlo, fixed seed)."""
        g = torch.Generator().manual_seed(1)
        ctx = torch.rand(n, self.weight.shape[1], generator=g) * 2 - 1
        a = torch.rand(n, self.weight.shape[0], generator=g) * 2 - 1
        return float(-((a - self.best_action(ctx)) ** 2).mean())

    def _set_seed(self, seed: int | None) -> None:
        self._gen.manual_seed(0 if seed is None else int(seed))

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self._ctx = torch.rand(self._ctx.shape, generator=self._gen) * 2 - 1
        return TensorDict({"observation": self._ctx.clone()}, batch_size=self.batch_size)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = tensordict.get("action")
        reward = -((a - self.best_action(self._ctx)) ** 2).mean(-1, keepdim=True)
        done = torch.ones(*self.batch_size, 1, dtype=torch.bool)
        return TensorDict(
            {
                "observation": self._ctx.clone(),
                "reward": reward,
                "done": done,
                "terminated": done.clone(),
            },
            batch_size=self.batch_size,
        )
