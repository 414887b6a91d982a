"""Identify the model-based agent's ball model from observed simulated balls (II-B-3).

    python experiments/identify.py   # torch backend: conf/world_model/identified.yaml
    python experiments/identify.py env.backend=pybullet env.contact=engine name=identified_pybullet

Observes whole incoming flights with the env's vision model, fits C_d and K_table with
``ttrl.physics.fit_parameters`` and K_r from simulated racket contacts; writes the values
and how they were obtained (``ttrl.training.identification``).
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig, OmegaConf

from ttrl.config import conf_dir
from ttrl.training.store import register

register()


@hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name="identify")
def main(cfg: DictConfig) -> None:
    import torch

    from ttrl.training.identification import run_identification

    torch.set_num_threads(1)
    plain = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(plain, dict)
    plain["argv"] = sys.argv[1:]
    out = run_identification(plain)
    print(OmegaConf.to_yaml(OmegaConf.create({"ball": out["ball"]})))
    print(f"written: {out['path']}")


if __name__ == "__main__":
    main()
