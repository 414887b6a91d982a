"""Reproduce a results table of the paper from one command (Hydra multirun; config:
conf/config.yaml + an experiment with a ``table`` node, e.g. conf/experiment/table3.yaml).

    python experiments/reproduce.py +experiment=table3                  # 6 rows x 5 seeds
    python experiments/reproduce.py +experiment=table3 hydra/launcher=slurm \\
        hydra.launcher.partition=<partition>                            # the same on Slurm
    python experiments/reproduce.py +experiment=table3 seed=0,1 '+experiment@_global_=hybrid_rl_300'
    python experiments/reproduce.py +experiment=table4_sim nominal.sweep=multirun/table3/<date>
    python experiments/reproduce.py +experiment=fig6 nominal.sweep=multirun/table3/<date>

Every job trains (if its agent learns) and evaluates one row for one seed in its own folder
of the sweep directory (checkpoint, TensorBoard run, results JSON), or with a ``job`` node
fine-tunes or evaluates a nominal-trained agent (``ttrl.training.jobs``: Table IV in
simulation, Fig. 6); once all have finished,
``ttrl.training.aggregate`` writes ``table3.md`` and ``table3.csv`` into the sweep
directory (``python experiments/aggregate.py <sweep dir>`` does it again from the folders).
A job that fails writes ``error.txt`` and the sweep goes on; the command then exits 1.
"""

from __future__ import annotations

import importlib.util
import sys
import traceback
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from ttrl.config import conf_dir
from ttrl.training.aggregate import ERROR_FILE, TableCallback
from ttrl.training.store import register

register()


@hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name="config")
def main(cfg: DictConfig) -> None:
    from ttrl.training.jobs import run_job

    hc = HydraConfig.get()
    out = Path(hc.runtime.output_dir)
    task = {k: v for k, v in cfg.items() if k not in ("table", "curves", "sigma_bins")}
    try:
        run_job(task, out, hc.overrides.task)
    except Exception as err:  # one run's failure must not lose the others: recorded per run
        (out / ERROR_FILE).write_text(f"{type(err).__name__}: {err}\n")
        traceback.print_exc()


def _check_argv(argv: list[str]) -> None:
    """One error line (exit 2) for a command that cannot make a table."""
    if not any(a.lstrip("+").startswith("experiment=") for a in argv[1:]):
        print("error: name the table, e.g. +experiment=table3", file=sys.stderr)
        raise SystemExit(2)
    launcher = [a.partition("=")[2] for a in argv[1:] if a.startswith("hydra/launcher=")]
    plugin = {"slurm": "submitit", "submitit_slurm": "submitit", "submitit_local": "submitit"}
    needed = plugin.get(launcher[-1], None) if launcher else "joblib"
    if needed and importlib.util.find_spec(f"hydra_plugins.hydra_{needed}_launcher") is None:
        print(
            f"error: the sweep needs the hydra-{needed}-launcher plugin: pip install -e '.[sweep]'",
            file=sys.stderr,
        )
        raise SystemExit(2)


if __name__ == "__main__":
    _check_argv(sys.argv)
    main()
    table = TableCallback.last
    if table is None or table.failed:
        sys.exit(1)
