"""experiments/tune_rl.py's --grid file and experiments/tune_finetune.py: the settings a grid
file gives, the fine-tune validation of a trained run on validation balls (seed 100 + k, the
parent's own actor at 0 balls), and clear errors for the evaluation seed or a missing
parent."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pytest
from _entry import EXPERIMENTS, run_in_process

sys.path.insert(0, str(EXPERIMENTS))
import tune_rl  # noqa: E402  (a script of experiments/, importable from there)


def test_grid_lines_become_settings_after_the_command_lines_overrides(tmp_path: Path) -> None:
    grid = tmp_path / "grid.txt"
    grid.write_text("a=1 b=2   # two\n\n# only a comment\n.\n  c=3\n")
    parser = argparse.ArgumentParser()
    got = tune_rl.read_grid(parser, grid, ["x=0"])
    assert got == [["x=0", "a=1", "b=2"], ["x=0"], ["x=0", "c=3"]]
    assert tune_rl.read_grid(parser, None, ["x=0"]) == [["x=0"]]
    (tmp_path / "empty.txt").write_text("# nothing\n\n")
    with pytest.raises(SystemExit):
        tune_rl.read_grid(parser, tmp_path / "empty.txt", [])


def test_finetune_validation_of_a_trained_run(trained_run: Path, tmp_path: Path) -> None:
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "hybrid_rl_1500_seed0").symlink_to(trained_run, target_is_directory=True)
    out = tmp_path / "val.jsonl"
    args = ["--sweep", str(sweep), "--parents", "0", "--episodes", "0", "10",
            "--val-episodes", "20", "--out", str(out), "train.eval_batch=20"]  # fmt: skip
    proc = run_in_process("tune_finetune", args, tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = out.read_text().splitlines()
    rows = [json.loads(x) for x in lines if not x.startswith("MEAN ")]
    means = [json.loads(x[5:]) for x in lines if x.startswith("MEAN ")]
    assert [r["episodes"] for r in rows] == [0, 10] and [m["episodes"] for m in means] == [0, 10]
    assert all(r["seed"] == 100 and r["val_seed"] == 7 and r["balls"] == 20 for r in rows)
    for r, m in zip(rows, means, strict=True):  # one parent: the mean is its row
        assert 0 <= r["ret"] <= r["hit"] <= 100 and m["ret_per_parent"] == [r["ret"]]


def test_finetune_validation_refuses_the_evaluation_seed_and_a_missing_parent(
    tmp_path: Path,
) -> None:
    proc = run_in_process("tune_finetune", ["--sweep", str(tmp_path), "--val-seed", "2024"],
                          tmp_path)  # fmt: skip
    assert proc.returncode == 2 and "--val-seed" in proc.stderr
    proc = run_in_process("tune_finetune", ["--sweep", str(tmp_path), "--parents", "3"], tmp_path)
    assert proc.returncode == 2 and "hybrid_rl_1500_seed3" in proc.stderr


def test_rates_and_means_by_hand() -> None:
    from ttrl.training.evaluation import EvalResult

    res = EvalResult(
        episodes=8, hits=6, returns=3, hit_rate=0.75, hit_ci=(0.4, 0.9), return_rate=0.375,
        return_ci=(0.1, 0.7), distance_mean=0.2846, distance_ci=(0.2, 0.3), sigma_mean=1.0,
        feasible_rate=1.0,
    )  # fmt: skip
    assert tune_rl.rates(res) == {"hit": 75.0, "ret": 37.5, "dist_cm": 28.5}
    none = EvalResult(**{**res.__dict__, "returns": 0, "return_rate": 0.0})
    assert tune_rl.rates(none)["dist_cm"] is None  # no returned ball: no distance
    rows = [{"a": 1.0, "b": None}, {"a": 2.0, "b": 4.0}, {"a": 4.5, "b": None}]
    assert tune_rl.means(rows, ("a", "b")) == {"a": 2.5, "b": 4.0}
    assert tune_rl.means([{"a": None}], ("a",)) == {}
