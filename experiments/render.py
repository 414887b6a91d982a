"""Render one evaluation episode (Hydra entry point; config: conf/render.yaml).

    python experiments/render.py checkpoint=outputs/train/hybrid_rl/<run> out=episode.png
    python experiments/render.py agent=model_based index=3 out=episode.mp4

Plays the first evaluation batch with the agent (a checkpoint's actor or the model-based
agent) and draws episode ``index``: the paper's Fig. 5 (side and top views: ball, estimate,
predicted hit point, planned racket path, landing point, time marks) or, for ``.mp4``, a
video replayed in the PyBullet world.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from ttrl.config import conf_dir
from ttrl.training.cli import prepare_argv, user_errors
from ttrl.training.store import register

register()


@hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name="render")
def main(cfg: DictConfig) -> None:
    from ttrl.training.run import run_render

    with user_errors():
        run_render(cfg)


if __name__ == "__main__":
    sys.argv = prepare_argv("render")
    main()
