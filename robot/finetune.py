"""Fine-tune a trained agent on the robot or its twin (Table IV; config:
conf/robot_finetune.yaml) with the simulator's fine-tuning code (ttrl.training.finetune).

    python -m robot.finetune checkpoint=outputs/train/hybrid_rl/<run> episodes=200
    python -m robot.finetune checkpoint=<run> episodes=200 hardware=twin
    python -m robot.finetune checkpoint=<run> episodes=200 run_dir=<the crashed run>  # resume
"""

from __future__ import annotations

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from robot.config import register
from ttrl.config import conf_dir
from ttrl.training.cli import user_errors

register()


@hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name="robot_finetune")
def main(cfg: DictConfig) -> None:
    from robot.runs import run_robot_finetune

    with user_errors():
        print(run_robot_finetune(cfg, HydraConfig.get().runtime.output_dir))


if __name__ == "__main__":
    sys.exit(main())
