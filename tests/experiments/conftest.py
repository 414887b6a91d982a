"""Shared fixtures of the entry-point tests."""

from __future__ import annotations

from pathlib import Path

import pytest
from _entry import SMOKE, run_entry


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One smoke training run of the hybrid agent through experiments/train.py (shared)."""
    cwd = tmp_path_factory.mktemp("train")
    proc = run_entry("train", [*SMOKE, "hydra.run.dir=run"], cwd)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return cwd / "run"
