"""Helpers to run the Hydra entry points (experiments/*.py) in a temporary directory."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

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


def run_entry(
    script: str, args: list[str], cwd: Path, timeout: float = 300
) -> subprocess.CompletedProcess[str]:
    """``python experiments/<script>.py args...`` in ``cwd``; returns the finished process."""
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "HYDRA_FULL_ERROR": "0"}
    return subprocess.run(
        [sys.executable, str(EXPERIMENTS / f"{script}.py"), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )
