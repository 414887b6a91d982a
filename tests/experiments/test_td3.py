"""TD3 (TorchRL) learns a contextual bandit; configs are validated; resume is exact."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from ttrl.training.bandit import ContextualBanditEnv
from ttrl.training.checkpoint import CheckpointError, load_checkpoint
from ttrl.training.problem import BanditProblem
from ttrl.training.td3 import TD3Config
from ttrl.training.trainer import TD3Trainer, TrainSettings

TD3 = TD3Config(
    hidden=(64, 64),
    batch_size=64,
    init_random_episodes=64,
    updates_per_episode=0.5,
    explore_std=0.2,
    explore_anneal_episodes=1000,
    actor_lr=1e-3,
    critic_lr=1e-3,
)
SETTINGS = TrainSettings(
    episodes=1024,
    env_batch=16,
    checkpoint_every=512,
    log_every=128,
    eval_episodes=0,
    progress=False,
    threads=1,
)


def test_td3_learns_the_bandit(tmp_path: Path) -> None:
    """Optimum 0, uniform random about -0.66: TD3 must close >= 80 % of the gap (margin 0.53)
    after 1,024 episodes (measured: -0.017)."""
    trainer = TD3Trainer(BanditProblem(TD3), SETTINGS, seed=0, run_dir=tmp_path)
    trainer.train()
    random_reward = ContextualBanditEnv().random_policy_reward()
    result = trainer.evaluate(512, seed=7, batch=256)
    learned = result.rewards["reward"]
    assert learned >= 0.2 * random_reward  # i.e. >= random + 0.8 * |random|
    assert learned - random_reward >= 0.5
    assert trainer.updates == pytest.approx((1024 - 64) * 0.5, abs=16)
    assert (tmp_path / "checkpoint.pt").is_file()


def test_resume_is_exact(tmp_path: Path) -> None:
    td3 = dataclasses.replace(TD3, hidden=(32, 32), batch_size=32, init_random_episodes=32)
    s = dataclasses.replace(SETTINGS, episodes=256, checkpoint_every=128)
    full = TD3Trainer(BanditProblem(td3), s, seed=3, run_dir=tmp_path / "full")
    full.train()
    part = TD3Trainer(
        BanditProblem(td3), dataclasses.replace(s, episodes=112), seed=3, run_dir=tmp_path / "part"
    )
    part.train()
    resumed = TD3Trainer(BanditProblem(td3), s, seed=3, run_dir=tmp_path / "part")
    resumed.load_state_dict(load_checkpoint(tmp_path / "part"))
    assert resumed.episodes == 112
    resumed.train()
    assert (resumed.episodes, resumed.updates) == (full.episodes, full.updates)
    a, b = full.replay[:], resumed.replay[:]
    assert len(full.replay) == len(resumed.replay) == 256
    for key in a.keys(True, True):
        assert torch.equal(a[key], b[key]), key
    for (k, x), y in zip(
        full.loss.state_dict().items(), resumed.loss.state_dict().values(), strict=True
    ):
        assert torch.equal(x, y), k
    # A checkpoint of another run is refused with the reason.
    other = TD3Trainer(BanditProblem(td3), s, seed=4, run_dir=tmp_path / "other")
    with pytest.raises(CheckpointError, match="seed"):
        other.load_state_dict(load_checkpoint(tmp_path / "part"))


def test_configs_are_validated() -> None:
    with pytest.raises(ValueError, match="policy_delay"):
        TD3Config(policy_delay=0)
    with pytest.raises(ValueError, match="typo"):
        TD3Config.from_mapping({"typo": 1})
    with pytest.raises(ValueError, match="multiple of train.env_batch"):
        TrainSettings(episodes=105, env_batch=10)
    with pytest.raises(ValueError, match="episodes"):
        TrainSettings.from_mapping({"episodes": -5})


def test_checkpoints_by_time(tmp_path: Path) -> None:
    """checkpoint_minutes writes a checkpoint after every batch once that much time has
    passed (here: any time at all), however far the next checkpoint by episodes is."""
    td3 = dataclasses.replace(TD3, hidden=(16, 16), batch_size=16, init_random_episodes=16)
    for minutes, expected in ((1e-9, [16, 32, 48]), (None, [])):
        s = dataclasses.replace(
            SETTINGS,
            episodes=64,
            checkpoint_every=64,
            keep_checkpoints=True,
            checkpoint_minutes=minutes,
        )
        run = tmp_path / str(minutes)
        TD3Trainer(BanditProblem(td3), s, seed=1, run_dir=run).train()
        kept = sorted(int(p.stem[2:]) for p in (run / "checkpoints").glob("ep*.pt"))
        assert kept == expected
        assert load_checkpoint(run)["episodes"] == 64  # the final one


def test_resumed_tensorboard_has_each_point_once(tmp_path: Path) -> None:
    """A run resumed from an earlier checkpoint than its last logged point: the resumed
    writer's purge step hides the killed process's points after the checkpoint."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from ttrl.training.run import make_logger

    td3 = dataclasses.replace(TD3, hidden=(16, 16), batch_size=16, init_random_episodes=16)
    s = dataclasses.replace(
        SETTINGS,
        episodes=128,
        checkpoint_every=64,
        log_every=16,
        keep_checkpoints=True,
        checkpoint_minutes=None,
    )
    first = make_logger(tmp_path)
    TD3Trainer(BanditProblem(td3), s, seed=2, run_dir=tmp_path, logger=first).train()
    first.flush()
    state = load_checkpoint(tmp_path / "checkpoints" / "ep0000064.pt")
    again = make_logger(tmp_path, purge_step=state["episodes"] + 1)
    resumed = TD3Trainer(BanditProblem(td3), s, seed=2, run_dir=tmp_path, logger=again)
    resumed.load_state_dict(state)
    resumed.train()
    again.flush()
    assert len(list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))) == 2
    acc = EventAccumulator(str(tmp_path / "tensorboard"))
    acc.Reload()
    assert [e.step for e in acc.Scalars("train/reward")] == list(range(16, 129, 16))
