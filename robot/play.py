"""Cooperative play on the robot or its twin (config: conf/robot_play.yaml).

python -m robot.play hardware=twin episodes=20                  # the model-based agent
python -m robot.play hardware=serial checkpoint=outputs/train/hybrid_rl/<run>
python -m robot.play hardware=serial dry_run=true               # plan and check, motors off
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


@hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name="robot_play")
def main(cfg: DictConfig) -> None:
    from robot.runs import run_play

    with user_errors():
        print(run_play(cfg, HydraConfig.get().runtime.output_dir))


if __name__ == "__main__":
    sys.exit(main())
