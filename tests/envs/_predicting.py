"""The env as the model-based agents see it: with the hitting point (``pred_*``) of
:class:`ttrl.agents.transforms.HitPointTransform` in its observation."""

from __future__ import annotations

from typing import Any

from torchrl.envs import TransformedEnv

from ttrl.agents.transforms import HitPointTransform
from ttrl.envs import TableTennisEnv


def predicting(*args: Any, **kwargs: Any) -> TransformedEnv:
    """``TableTennisEnv(*args, **kwargs)`` with the hitting-point transform (attributes such
    as ``arm``, ``config``, ``episode``, ``last_step`` reach the base env)."""
    base = TableTennisEnv(*args, **kwargs)
    return TransformedEnv(base, HitPointTransform.from_env(base))
