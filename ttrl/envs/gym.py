"""Gymnasium registration: ``gymnasium.make("ttrl/TableTennis-v0", **kwargs)``.

TorchRL's ``EnvBase.register_gym`` wraps :class:`~ttrl.envs.TableTennisEnv` in a gymnasium
env; keyword arguments of ``gymnasium.make`` go to the constructor (``cfg``, ``batch_size``,
``device``, ``seed``). The env is batched (``[N, ...]`` torch tensors, ``to_numpy=False``),
so gymnasium's passive checker, written for unbatched numpy envs, is disabled.
"""

from __future__ import annotations

ENV_ID = "ttrl/TableTennis-v0"


def register_gym(env_id: str = ENV_ID) -> None:
    """Register ``env_id`` with gymnasium once (repeated imports are no-ops)."""
    import gymnasium

    if env_id in gymnasium.registry:
        return
    from ttrl.envs.env import TableTennisEnv

    TableTennisEnv.register_gym(
        env_id, backend="gymnasium", to_numpy=False, disable_env_checker=True
    )
