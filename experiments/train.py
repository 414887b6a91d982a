"""Train an agent (Hydra entry point; config: conf/config.yaml).

    python experiments/train.py                                   # Hybrid RL, 1,500 episodes
    python experiments/train.py agent=pure_rl train.episodes=8000 seed=1
    python experiments/train.py agent=hybrid_rl train.episodes=1500 seed=0
    python experiments/train.py resume=outputs/train/hybrid_rl/<run>  # continue exactly
    python experiments/train.py train=smoke                       # a few seconds

Writes into the Hydra run directory: checkpoint.pt, tensorboard/, eval_*.json (+ the
printed table as eval_*.txt), train.log. SIGTERM/SIGINT (Ctrl-C) write a checkpoint and
stop; ``resume=<run dir>`` continues.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from ttrl.config import conf_dir
from ttrl.training.cli import prepare_argv, run_task
from ttrl.training.store import register

register()


@hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name="config")
def main(cfg: DictConfig) -> None:
    from ttrl.training.run import run_training

    run_task(run_training, cfg)


if __name__ == "__main__":
    sys.argv = prepare_argv("train")
    main()
