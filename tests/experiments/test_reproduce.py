"""The whole Table III pipeline at a tiny budget: experiments/reproduce.py +experiment=table3
(the joblib launcher, 10 rows x 2 seeds), the aggregation script on its folders, and the same
sweep through submitit's local executor (the Slurm launcher's code path)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from _entry import run_entry, run_in_process

from ttrl.training.aggregate import code_version

# Few balls everywhere; the rows keep their agents and their experiment files.
TINY = [
    "+experiment=table3",
    "train.episodes=20",
    "train.env_batch=10",
    "train.log_every=10",
    "train.checkpoint_every=20",
    "train.eval_episodes=20",
    "train.eval_batch=10",
    "train.val_every=10",
    "train.val_episodes=10",
    "hydra.sweep.dir=sweep",
]
ROWS = [
    "model_based",
    "model_based_no_safety",
    "pure_rl_4k",
    "pure_rl_8k",
    "hybrid_rl_300",
    "hybrid_rl_1500",
    "hybrid_rl_mb_300",
    "hybrid_rl_mb_1500",
    "hybrid_rl_dyna_300",
    "hybrid_rl_dyna_1500",
    "hybrid_rl_mb_dyna_300",
    "hybrid_rl_mb_dyna_1500",
]


def _csv(path: Path) -> dict[str, dict[str, str]]:
    with path.open() as f:
        return {r["row"]: r for r in csv.DictReader(f)}


def test_table3_pipeline_tiny(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    proc = run_entry("reproduce", [*TINY, "seed=0,1"], tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    sweep = tmp_path / "sweep"
    table = _csv(sweep / "table3.csv")
    assert list(table) == ROWS
    for row in ROWS:
        assert table[row]["seeds"] == "0;1", row
        run = sweep / f"{row}_seed0"
        (res_file,) = run.glob("eval_*.json")
        res = json.loads(res_file.read_text())
        assert res["episodes"] == 20 and res["meta"]["eval_seed"] == 2024
        timing = json.loads((run / "timing.json").read_text())
        assert timing["wall_s"] > 0 and timing["code"] == code_version(), row
        # Every run is its own TensorBoard run with the evaluation in it.
        (events,) = (run / "tensorboard").glob("events.out.tfevents.*")
        acc = EventAccumulator(str(events))
        acc.Reload()
        assert "eval/hit_rate" in acc.Tags()["scalars"], row
        per_seed = [float(x) for x in table[row]["hit_per_seed"].split(";")]
        assert per_seed[0] == pytest.approx(100 * res["hit_rate"], abs=5e-4)
    for row in ("pure_rl_4k", "hybrid_rl_300"):
        assert (sweep / f"{row}_seed1" / "checkpoint.pt").is_file()
        (res_file,) = (sweep / f"{row}_seed1").glob("eval_*.json")
        assert json.loads(res_file.read_text())["meta"]["train_episodes"] == 20
    assert table["model_based"]["paper_return"] == "71.8"
    md = (sweep / "table3.md").read_text()
    assert "Wall time of the sweep" in md and "| Hybrid RL | 1,500 | 2 |" in md
    assert "not in the paper |" in md  # the rows beyond the paper
    # Fig. 4 from the same runs: validation points at 10 and 20 episodes, both seeds.
    with (sweep / "fig4.csv").open() as f:
        curve = [(r["row"], r["episodes"], r["hit_n"]) for r in csv.DictReader(f)]
    assert curve == [
        (row, e, "2") for row in ("hybrid_rl_1500", "pure_rl_8k") for e in ("10", "20")
    ]
    assert (sweep / "fig4.png").stat().st_size > 10_000
    # The aggregation script, from the folders alone, writes the same table.
    out = tmp_path / "again"
    proc = run_entry("aggregate", [str(sweep), "--out", str(out)], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert _csv(out / "table3.csv") == table


def test_table3_through_submitit_local(tmp_path: Path) -> None:
    """hydra/launcher=submitit_local: the Slurm launcher's submission and result path,
    one evaluation-only row."""
    args = [*TINY, "seed=3", "+experiment@_global_=model_based", "hydra/launcher=submitit_local"]
    proc = run_in_process("reproduce", args, tmp_path)  # its own process: the test above
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = _csv(tmp_path / "sweep" / "table3.csv")
    assert table["model_based"]["seeds"] == "3" and table["hybrid_rl_300"]["n_seeds"] == "0"
    assert (tmp_path / "sweep" / ".submitit").is_dir()  # went through submitit's executor


def test_reproduce_bad_commands(tmp_path: Path) -> None:
    # The scripts' own processes run in test_table3_pipeline_tiny; these, in this one.
    proc = run_in_process("reproduce", [], tmp_path)
    assert proc.returncode == 2 and "+experiment=table3" in proc.stderr
    proc = run_in_process("aggregate", [str(tmp_path / "nothing")], tmp_path)
    assert proc.returncode == 2 and "not found" in proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_slurm_launcher_config_composes() -> None:
    """The shipped Slurm launcher composes with the table (no cluster needed to check)."""
    from _entry import ROOT
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(
            config_name="config",
            overrides=["+experiment=table3", "hydra/launcher=slurm"],
            return_hydra_config=True,
        )
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher") and launcher.cpus_per_task == 1
    assert cfg.train.threads == 1 and cfg.train.eval_episodes == 1000
    assert cfg.hydra.sweeper.params["seed"] == "range(5)"
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        fig = compose(
            config_name="config", overrides=["+experiment=fig4"], return_hydra_config=True
        )
    assert fig.table is None and fig.curves.name == "fig4" and fig.train.val_every == 100
    assert fig.hydra.sweeper.params["+experiment@_global_"] == "hybrid_rl_1500,pure_rl_8k"
