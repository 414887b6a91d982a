"""experiments/train.py killed mid-run and resumed reproduces the uninterrupted run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from _entry import EXPERIMENTS, SMOKE, run_entry

from ttrl.training.checkpoint import load_checkpoint

ARGS = [*SMOKE, "train.episodes=100", "train.checkpoint_every=20", "train.eval_episodes=0"]


def test_kill_and_resume_matches_uninterrupted(tmp_path: Path) -> None:
    full = run_entry("train", [*ARGS, "hydra.run.dir=full"], tmp_path)
    assert full.returncode == 0, full.stderr[-2000:]

    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.Popen(
        [sys.executable, str(EXPERIMENTS / "train.py"), *ARGS, "hydra.run.dir=killed"],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    ckpt = tmp_path / "killed" / "checkpoint.pt"
    deadline = time.time() + 240
    while not ckpt.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    state = load_checkpoint(ckpt)  # the atomic write never leaves a broken file
    if state["episodes"] >= 100:
        pytest.fail("the run finished before it could be killed; make it longer")
    killed_at = state["episodes"]

    resumed = run_entry("train", ["resume=killed", "train.episodes=100"], tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "resuming" in resumed.stdout and f"episode {killed_at}" in resumed.stdout

    a = load_checkpoint(tmp_path / "full")
    b = load_checkpoint(tmp_path / "killed")
    assert a["episodes"] == b["episodes"] == 100
    assert a["updates"] == b["updates"]
    ra, rb = a["replay"]["_storage"], b["replay"]["_storage"]
    assert ra["_len"] == rb["_len"] == 100
    flat_a = dict(_flatten(ra["_storage"]))
    flat_b = dict(_flatten(rb["_storage"]))
    assert flat_a.keys() == flat_b.keys() and flat_a
    for k in flat_a:  # the filled part of the storage (the rest is unused memory)
        assert torch.equal(flat_a[k][:100], flat_b[k][:100]), k
    for k in a["actor"]:
        assert torch.equal(a["actor"][k], b["actor"][k]), k


def _flatten(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flatten(v, f"{prefix}{k}.")
        elif isinstance(v, torch.Tensor):
            yield f"{prefix}{k}", v
