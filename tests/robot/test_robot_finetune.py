"""robot.finetune on the twin: the simulator's fine-tuning code (ttrl.training.finetune) on
the robot's episodes, and the resume after a kill -9 with nothing lost or doubled."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from _inprocess import run_in_process

import ttrl.training.trainer as trainer_module
from robot.episode_log import EpisodeLog
from robot.runs import run_robot_finetune
from robot.twin import Twin
from robot.world import RobotEnv
from ttrl.training.checkpoint import load_checkpoint
from ttrl.training.problem import TableTennisProblem
from ttrl.training.store import load_config
from ttrl.training.trainer import TD3Trainer, TrainSettings

ROOT = Path(__file__).resolve().parents[2]


def _parent(tmp: Path) -> Path:
    """A hybrid_rl training run's checkpoint (untrained networks: the code path is what the
    tests exercise, not the agent's skill)."""
    env = load_config("env", "default")
    agent = load_config("agent", "hybrid_rl")
    problem = TableTennisProblem(agent, env)
    settings = TrainSettings(
        episodes=0, env_batch=1, checkpoint_every=1, eval_episodes=0, progress=False
    )
    trainer = TD3Trainer(
        problem, settings, 0, tmp / "parent", config={"agent": problem.agent_cfg, "env": env}
    )
    return trainer.save()


@pytest.fixture(scope="module")
def parent(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One parent for the module's tests (they only read it)."""
    return _parent(tmp_path_factory.mktemp("parent"))


def _cfg(parent: Path, episodes: int) -> dict:
    return {
        "env": load_config("env", "default"),
        "robot": None,
        "hardware": "twin",
        "hardware_overrides": {"twin": {"vision": "noise"}},  # the fine-tuning path, fast
        "checkpoint": str(parent),
        "episodes": episodes,
        "eval_episodes": 0,
        "seed": 0,
        "td3": {},
        "auto_rearm": True,
    }


def _replay_rewards(run: Path) -> list[float]:
    state = load_checkpoint(run / "checkpoint.pt")
    rb = state["replay"]
    n = int(rb["_storage"]["_len"])
    rewards = rb["_storage"]["_storage"]["next.reward"][:n].reshape(-1)
    return [round(float(r), 4) for r in rewards]


def _recording(fn, events: list[str], tag: str):
    def wrapped(*a, **kw):
        events.append(tag)
        return fn(*a, **kw)

    return wrapped


def _log(run: Path) -> list[dict]:
    return [json.loads(s) for s in (run / "episodes.jsonl").read_text().splitlines()]


def test_fifty_strokes_of_finetuning_on_the_twin(
    tmp_path: Path, parent: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = tmp_path / "ft"
    # What happens in which order: no TD3 update (nor checkpoint) may sit between seeing a
    # ball and striking it (on the real arm it would make the stroke late); each ball
    # launched is played.
    events: list[str] = []
    for owner, name, tag in ((trainer_module, "td3_update", "update"),
                             (Twin, "next_ball", "ball"), (RobotEnv, "_step", "stroke"),
                             (TD3Trainer, "save", "save")):  # fmt: skip
        monkeypatch.setattr(owner, name, _recording(getattr(owner, name), events, tag))
    out = run_robot_finetune(_cfg(parent, 50), run)
    assert out["episodes"] == 50 and out["logged"] == 50
    assert events.count("ball") == events.count("stroke") == 50
    order = "".join(e[0] for e in events if e != "save")
    assert "bu" not in order and order.count("u") >= 49 and order.startswith("bs")
    assert out["between_strokes"]["strokes"] == 49
    recs = _log(run)
    assert [r["index"] for r in recs] == list(range(50))
    # Every stroke is in the fine-tune's replay buffer once, in play order (the same TD3
    # loop as in simulation learned from them), and the actor moved off its parent.
    assert _replay_rewards(run) == [round(r["reward"], 4) for r in recs]
    mine, theirs = load_checkpoint(run / "checkpoint.pt"), load_checkpoint(parent)
    assert mine["episodes"] == 50 and mine["updates"] > 0
    moved = any(not torch.equal(mine["actor"][k], theirs["actor"][k]) for k in theirs["actor"])
    assert moved
    assert out["loop_timing"]["periods"] > 50 * 100


@pytest.mark.slow
def test_kill_9_then_resume_loses_and_doubles_nothing(tmp_path: Path, parent: Path) -> None:
    run = tmp_path / "ft"
    n = 8
    cmd = [
        sys.executable,
        "-m",
        "robot.finetune",
        f"checkpoint={parent}",
        f"episodes={n}",
        "hardware=twin",
        "+hardware_overrides.twin.vision=noise",
        f"run_dir={run}",
        "auto_rearm=true",
    ]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    log = run / "episodes.jsonl"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        if log.is_file() and len(log.read_text().splitlines()) >= 4:
            break
        if proc.poll() is not None:
            pytest.fail("the run ended before it could be killed")
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = len(EpisodeLog(log))  # (a line torn by the kill would be dropped here)
    assert 4 <= killed_at < n
    # The resume: the same command, run in this process (the killed run was the real one).
    done = run_in_process("robot.finetune", cmd[3:], ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    recs = _log(run)
    assert [r["index"] for r in recs] == list(range(n))  # nothing lost, nothing twice
    state = load_checkpoint(run / "checkpoint.pt")
    assert state["episodes"] == n
    assert _replay_rewards(run) == [round(r["reward"], 4) for r in recs]


class _PowerCut(Exception):
    pass


def test_strokes_logged_beyond_the_checkpoint_are_served_not_replayed(
    tmp_path: Path, parent: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A power cut after stroke 4 was logged but before its checkpoint was written.
    run = tmp_path / "ft"
    save = TD3Trainer.save

    def cut(self, final: bool = False):
        if self.episodes == 4:
            raise _PowerCut
        return save(self, final)

    monkeypatch.setattr(TD3Trainer, "save", cut)
    with pytest.raises(_PowerCut):
        run_robot_finetune(_cfg(parent, 6), run)
    monkeypatch.setattr(TD3Trainer, "save", save)
    assert len(_log(run)) == 4 and load_checkpoint(run / "checkpoint.pt")["episodes"] == 3
    out = run_robot_finetune(_cfg(parent, 6), run)
    assert out["served_from_log"] == 1 and out["played"] == 2  # stroke 4 is not played again
    recs = _log(run)
    assert [r["index"] for r in recs] == list(range(6))
    assert _replay_rewards(run) == [round(r["reward"], 4) for r in recs]


def test_keep_replay_reaches_the_finetune_and_a_bad_value_is_refused(
    tmp_path: Path, parent: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import ttrl.training.finetune as finetune_module

    seen: list[bool] = []

    def stop(*args, **kwargs):  # what run_robot_finetune hands the fine-tune, then stop
        seen.append(kwargs["keep_replay"])
        raise KeyboardInterrupt

    monkeypatch.setattr(finetune_module, "finetune", stop)
    for keep in (True, False):
        with pytest.raises(KeyboardInterrupt):
            run_robot_finetune({**_cfg(parent, 1), "keep_replay": keep}, tmp_path / str(keep))
    assert seen == [True, False]
    with pytest.raises(ValueError, match="keep_replay"):
        run_robot_finetune({**_cfg(parent, 1), "keep_replay": "yes"}, tmp_path / "bad")
    assert not (tmp_path / "bad").exists()  # refused before anything was set up
