"""Shared fixtures of the entry-point tests."""

from __future__ import annotations

from pathlib import Path

import pytest
from _entry import SMOKE, run_entry

from ttrl.training.trainer import TrainSettings


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One smoke training run of the hybrid agent through experiments/train.py (shared)."""
    cwd = tmp_path_factory.mktemp("train")
    proc = run_entry("train", [*SMOKE, "hydra.run.dir=run"], cwd)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return cwd / "run"


@pytest.fixture
def one_batch() -> TrainSettings:
    """Train settings of a single 16-episode batch with no evaluation (construction tests)."""
    return TrainSettings(
        episodes=16,
        env_batch=16,
        checkpoint_every=16,
        log_every=16,
        eval_episodes=0,
        progress=False,
    )
