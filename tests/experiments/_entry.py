"""Helpers to run the Hydra entry points (experiments/*.py) in a temporary directory.

``run_entry`` starts a real ``python experiments/<script>.py`` process: the command-line path
itself. Every process pays the torch/torchrl import (seconds on a 2-core machine), so each
entry point has one such run and its other cases go through ``run_in_process``: the same
file run as ``__main__`` in this process, with the same argv, working directory and
environment, giving the same exit code, stdout and stderr (tests/_inprocess.py).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from _inprocess import run_in_process as run_program

ROOT = Path(__file__).resolve().parents[2]
EXPERIMENTS = ROOT / "experiments"

# A tiny but real training run: 40 balls on the torch backend (conf/train/smoke.yaml) with a
# small TD3 (20 uniformly random warm-up balls, then updates every batch).
SMOKE = [
    "train=smoke",
    "++agent.td3.batch_size=16",
    "++agent.td3.init_random_episodes=20",
    "++agent.td3.hidden=[32,32]",
]

# What the entry points' subprocesses run with (and ``run_in_process`` imitates).
ENV = {"PYTHONWARNINGS": "ignore", "HYDRA_FULL_ERROR": "0"}


def run_entry(
    script: str, args: list[str], cwd: Path, timeout: float = 300
) -> subprocess.CompletedProcess[str]:
    """``python experiments/<script>.py args...`` in ``cwd``; returns the finished process."""
    return subprocess.run(
        [sys.executable, str(EXPERIMENTS / f"{script}.py"), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **ENV},
    )


def run_in_process(script: str, args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    """``experiments/<script>.py args...`` in ``cwd``, run in this process (``_inprocess``);
    returns what ``run_entry`` would."""
    if script == "reproduce":  # its exit code reads the table of the process's last sweep
        from ttrl.training.aggregate import TableCallback

        TableCallback.last = None  # as in a fresh process
    return run_program(EXPERIMENTS / f"{script}.py", args, cwd, ENV)
