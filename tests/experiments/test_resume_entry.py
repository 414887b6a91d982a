"""experiments/train.py stopped mid-run by SIGTERM and resumed reproduces the uninterrupted run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from _entry import ENV, EXPERIMENTS, SMOKE, run_in_process

from ttrl.training.checkpoint import load_checkpoint

# No checkpoint by episodes before the end (checkpoint_every = episodes) nor by time: a
# stop before the end is caught only by the SIGTERM handler.
ARGS = [
    *SMOKE,
    "train.episodes=100",
    "train.checkpoint_every=100",
    "train.checkpoint_minutes=null",
    "train.log_every=10",
    "train.eval_episodes=0",
]


def test_sigterm_checkpoints_and_resume_matches_uninterrupted(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    # The uninterrupted run and the resume run experiments/train.py in this process; the
    # run that is stopped is a process of its own (the signal goes to it).
    full = run_in_process("train", [*ARGS, "hydra.run.dir=full"], tmp_path)
    assert full.returncode == 0, full.stderr[-2000:]

    env = {**os.environ, **ENV}
    proc = subprocess.Popen(
        [sys.executable, str(EXPERIMENTS / "train.py"), *ARGS, "hydra.run.dir=killed"],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    log = tmp_path / "killed" / "train.log"
    deadline = time.time() + 240
    while proc.poll() is None and time.time() < deadline:
        if log.exists() and "training hybrid_rl: episode 0 of 100" in log.read_text():
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)  # early: long before the first checkpoint by episodes
    out, _ = proc.communicate(timeout=240)
    assert proc.returncode == 128 + signal.SIGTERM, out[-2000:]
    state = load_checkpoint(tmp_path / "killed")
    killed_at = state["episodes"]
    if killed_at >= 100:
        pytest.fail("the run finished before it could be stopped; make it longer")
    assert killed_at > 0 and f"SIGTERM: stopped at episode {killed_at}" in out
    assert "resume=" in out

    resumed = run_in_process("train", ["resume=killed", "train.episodes=100"], tmp_path)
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
    # TensorBoard: both processes' event files together hold each point once.
    acc = EventAccumulator(str(tmp_path / "killed" / "tensorboard"))
    acc.Reload()
    steps = [e.step for e in acc.Scalars("train/hit_rate")]
    assert steps == list(range(10, 101, 10))


def _flatten(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flatten(v, f"{prefix}{k}.")
        elif isinstance(v, torch.Tensor):
            yield f"{prefix}{k}", v
