"""Gymnasium interface: ``gymnasium.make("ttrl/TableTennis-v0", cfg=..., device=...)``.

:class:`TableTennisGymEnv` is one (unbatched) :class:`~ttrl.envs.TableTennisEnv` episode at a
time in gymnasium's conventions: numpy observations (a ``Dict`` space of the TorchRL
observation spec's leaves, the ``info`` entry left out), a ``Box`` action (the 10-number
hitting action), and the episode's outcome in ``info`` (plain Python numbers, the plan
reason and termination by name). Every episode is one step: ``terminated`` is always true.
Batched training uses ``TableTennisEnv`` directly (TorchRL, ``[N, ...]`` tensors).

``import ttrl`` registers the id (:func:`ttrl.register_gym`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from ttrl import GYM_ENV_ID as ENV_ID
from ttrl import register_gym
from ttrl.envs.outcome import Termination
from ttrl.planning import PlanStatus

__all__ = ["ENV_ID", "TableTennisGymEnv", "register_gym"]

# Codes in ``TableTennisEnv``'s info that gymnasium's ``info`` gives by name.
_NAMED: dict[str, Any] = {"plan_reason": PlanStatus, "termination": Termination}


def _space(spec: Any) -> spaces.Space[Any]:
    import torch
    from torchrl.data import Binary

    shape = tuple(spec.shape[1:])  # the batch dimension of the batch-1 env dropped
    if isinstance(spec, Binary):
        return spaces.MultiBinary(shape)
    dtype = np.float64 if spec.dtype == torch.float64 else np.float32
    return spaces.Box(-np.inf, np.inf, shape=shape, dtype=dtype)


class TableTennisGymEnv(gymnasium.Env[dict[str, np.ndarray], np.ndarray]):
    """One table-tennis episode (launch, observation, one stroke) per ``reset``/``step``.

    Args:
        cfg: as :class:`~ttrl.envs.TableTennisEnv` (an ``EnvConfig``, a partial mapping of
            its fields, or None for ``conf/env/default.yaml``).
        device: the torch device of the simulation.
        render_mode: None (no rendering in this interface; see ``ttrl.envs.render``).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        cfg: Mapping[str, Any] | Any = None,
        device: str = "cpu",
        render_mode: str | None = None,
    ) -> None:
        from ttrl.envs.env import TableTennisEnv

        if render_mode is not None:
            raise ValueError(f"render_mode: this env renders nothing, got {render_mode!r}")
        self.render_mode = render_mode
        self.env = TableTennisEnv(cfg, batch_size=1, device=device, seed=0)
        obs = self.env.observation_spec
        self._keys = [k for k in obs.keys() if k != "info"]
        self.observation_space = spaces.Dict({k: _space(obs[k]) for k in self._keys})
        a = self.env.action_spec
        self.action_space = spaces.Box(
            low=a.space.low[0].cpu().numpy(),
            high=a.space.high[0].cpu().numpy(),
            shape=(a.shape[-1],),
            dtype=np.float32,
        )
        self._td: Any = None

    def _obs(self, td: Any) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        for k in self._keys:
            x = td.get(k)[0].detach().cpu().numpy()
            space = self.observation_space[k]
            out[k] = x.astype(space.dtype, copy=True)
        return out

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """A new ball; the simulation is seeded from gymnasium's ``np_random`` (``seed``
        resets it)."""
        super().reset(seed=seed)
        self.env.set_seed(int(self.np_random.integers(0, 2**62)))
        self._td = self.env.reset()
        return self._obs(self._td), {}

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Plan, execute and simulate the stroke ``action`` [10]; returns the observation,
        reward, ``terminated=True``, ``truncated=False`` and the outcome as ``info``."""
        import torch

        if self._td is None:
            raise RuntimeError("step() before reset()")
        a = np.asarray(action, dtype=np.float32)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action: expected shape {self.action_space.shape}, got {a.shape}")
        td = self._td.clone()
        td.set("action", torch.as_tensor(a, device=self.env.device).unsqueeze(0))
        nxt = self.env.step(td).get("next")
        raw = nxt.get("info")
        info: dict[str, Any] = {}
        terms: dict[str, float] = {}
        for k in raw.keys():
            v = raw.get(k)[0].detach().cpu()
            if k in _NAMED:
                info[k] = _NAMED[k](int(v.reshape(-1)[0])).name
            elif v.numel() != 1:
                info[k] = v.numpy().astype(np.float64)
            elif v.dtype == torch.bool:
                info[k] = bool(v)
            elif str(k).startswith("r_"):
                terms[k] = float(v)
            else:
                info[k] = float(v)
        info["reward_terms"] = terms
        reward = float(nxt.get("reward")[0, 0])
        return self._obs(nxt), reward, True, False, info

    def close(self) -> None:
        self.env.close(raise_if_closed=False)
