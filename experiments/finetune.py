"""Fine-tune a trained agent in another world (Hydra entry point; config: conf/finetune.yaml).

    python experiments/finetune.py checkpoint=outputs/train/hybrid_rl/<run> env=perturbed \\
        episodes=200
    python experiments/finetune.py checkpoint=<run> env=perturbed episodes=0   # evaluate it there
    python experiments/finetune.py resume=outputs/finetune/<run>               # continue exactly

Continues TD3 from the checkpoint's actor, critics, optimisers and noise scale (its replay
buffer with ``keep_replay=true``) on balls of the given world, then evaluates there. Writes
checkpoint.pt (the parent recorded), tensorboard/ (its own run) and eval_*.json into the
run directory. SIGTERM/SIGINT write a checkpoint and stop; ``resume=<run dir>`` continues.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from ttrl.config import conf_dir
from ttrl.training.cli import prepare_argv, run_task
from ttrl.training.store import register

register()


@hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name="finetune")
def main(cfg: DictConfig) -> None:
    from ttrl.training.finetune import run_finetune

    run_task(run_finetune, cfg)


if __name__ == "__main__":
    sys.argv = prepare_argv("finetune")
    main()
