"""Evaluate an agent by the paper's protocol (Hydra entry point; config: conf/evaluate.yaml).

    python experiments/evaluate.py checkpoint=outputs/train/hybrid_rl/<run> episodes=1000
    python experiments/evaluate.py agent=model_based
    python experiments/evaluate.py agent=model_based_no_safety env.backend=pybullet

Prints hit rate, return rate and mean distance (returned balls) with 95 % confidence
intervals and writes them as JSON next to the checkpoint.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from ttrl.config import conf_dir
from ttrl.training.cli import prepare_argv, user_errors
from ttrl.training.store import register

register()


@hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name="evaluate")
def main(cfg: DictConfig) -> None:
    from ttrl.training.run import run_evaluation

    with user_errors():
        run_evaluation(cfg)


if __name__ == "__main__":
    sys.argv = prepare_argv("evaluate")
    main()
