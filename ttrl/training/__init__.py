"""Training and evaluation of the agents (section III-C, V-A) with TorchRL's TD3.

- :mod:`ttrl.training.td3`: TD3 factories (actor, critics, exploration, loss, replay, collector);
- :mod:`ttrl.training.trainer`: the training loop, checkpoints and exact resume;
- :mod:`ttrl.training.evaluation`: the evaluation protocol and its confidence intervals;
- :mod:`ttrl.training.problem`: configs -> envs and agents;
- :mod:`ttrl.training.run`: what ``experiments/train.py`` and ``evaluate.py`` run;
- :mod:`ttrl.training.cli`: command-line checks (kept import-light so bad commands fail fast).

Names below are imported lazily, so ``import ttrl.training.cli`` does not load TorchRL.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CheckpointError": "ttrl.training.checkpoint",
    "load_checkpoint": "ttrl.training.checkpoint",
    "save_checkpoint": "ttrl.training.checkpoint",
    "EvalResult": "ttrl.training.evaluation",
    "summarise": "ttrl.training.evaluation",
    "t_interval": "ttrl.training.evaluation",
    "wilson_interval": "ttrl.training.evaluation",
    "TD3Config": "ttrl.training.td3",
    "TD3Trainer": "ttrl.training.trainer",
    "TrainSettings": "ttrl.training.trainer",
    "TableTennisProblem": "ttrl.training.problem",
    "BanditProblem": "ttrl.training.problem",
    "run_training": "ttrl.training.run",
    "run_evaluation": "ttrl.training.run",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'ttrl.training' has no attribute {name!r}")
