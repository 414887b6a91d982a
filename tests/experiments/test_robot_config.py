"""`robot` is a config group: ``robot.*`` overrides reach the arm every part of a run uses
(``robot.velocity_scale`` scales the joint velocity limits of Sec. IV-B)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from _entry import ROOT, SMOKE, run_in_process
from hydra import compose, initialize_config_dir

from ttrl.training.checkpoint import load_checkpoint
from ttrl.training.problem import TableTennisProblem
from ttrl.training.run import run_evaluation

# Sec. IV-B (Eyoubot motors), deg/s: the paper's limits, not read from the code.
PAPER_LIMITS_DEG_S = [180.0, 180.0, 220.0, 220.0, 200.0, 200.0]


def _compose(name: str, overrides: list[str]):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose(config_name=name, overrides=overrides)


def test_train_entry_point_takes_robot_velocity_scale(tmp_path: Path) -> None:
    args = [*SMOKE, "train.episodes=20", "train.eval_episodes=10", "robot.velocity_scale=0.8"]
    # experiments/train.py in this process (its own process: the conftest's trained_run)
    proc = run_in_process("train", [*args, "hydra.run.dir=run"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    state = load_checkpoint(tmp_path / "run")
    robot = state["config"]["robot"]
    assert robot["name"] == "paper_arm" and robot["velocity_scale"] == 0.8
    cfg = state["config"]
    arm = TableTennisProblem(cfg["agent"], cfg["env"], robot).arm
    want = torch.tensor([math.radians(0.8 * v) for v in PAPER_LIMITS_DEG_S], dtype=torch.float64)
    torch.testing.assert_close(arm.velocity_limits, want, rtol=1e-12, atol=0)


def test_velocity_scale_reaches_the_planner(tmp_path: Path) -> None:
    # Slower joints: the same strokes need more time scaling (sigma, eq. 6).
    sigma = {}
    for scale in (1.0, 0.5):
        cfg = _compose(
            "evaluate",
            [
                "agent=model_based_paper",  # the paper's agent: swings as eq. 6 scales them
                "episodes=20",
                "batch=20",
                "progress=false",
                f"robot.velocity_scale={scale}",
                f"out={tmp_path / str(scale)}.json",
            ],
        )
        sigma[scale] = run_evaluation(cfg)["sigma_mean"]
    assert sigma[0.5] > 1.2 * sigma[1.0]


def test_bad_velocity_scale_is_named() -> None:
    cfg = _compose("config", ["robot.velocity_scale=-1"])
    with pytest.raises(ValueError, match="velocity_scale"):
        TableTennisProblem(cfg.agent, cfg.env, cfg.robot)
