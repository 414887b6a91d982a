"""Fine-tuning (ttrl.training.finetune): it starts from the parent's agent and optimiser
state, records the parent, resumes exactly, and experiments/finetune.py runs end to end."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from _entry import run_entry, run_in_process

from ttrl.training.checkpoint import CheckpointError, load_checkpoint
from ttrl.training.evaluation import longest_run
from ttrl.training.finetune import PARENT_KEY, finetune
from ttrl.training.problem import BanditProblem
from ttrl.training.td3 import TD3Config
from ttrl.training.trainer import TD3Trainer, TrainSettings

TD3 = TD3Config(hidden=(16, 16), batch_size=16, init_random_episodes=16, explore_anneal_episodes=64)
SETTINGS = TrainSettings(
    episodes=64,
    env_batch=16,
    checkpoint_every=64,
    log_every=16,
    eval_episodes=0,
    progress=False,
    threads=1,
    checkpoint_minutes=None,
)


@pytest.fixture(scope="module")
def parent(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 64-ball bandit run (seed 1): the parent of the fine-tunes below."""
    run = tmp_path_factory.mktemp("parent")
    TD3Trainer(BanditProblem(TD3), SETTINGS, seed=1, run_dir=run).train()
    return run


def _params(opt: torch.optim.Optimizer) -> list[dict]:
    """Adam's state of each optimised tensor, in parameter order (tensors without a
    gradient, e.g. the tanh bounds, have none)."""
    return [opt.state[p] for g in opt.param_groups for p in g["params"] if p in opt.state]


def test_init_from_keeps_networks_and_optimiser_state(parent: Path, tmp_path: Path) -> None:
    state = load_checkpoint(parent)
    ft_td3 = dataclasses.replace(
        TD3, actor_lr=3e-4, init_random_episodes=0, explore_std=0.15, explore_sigma_end=0.2
    )
    ft = TD3Trainer(BanditProblem(ft_td3), SETTINGS, seed=5, run_dir=tmp_path)
    ft.init_from(state)
    for k, v in state["actor"].items():
        assert torch.equal(ft.actor.state_dict()[k], v), k
    for k, v in state["loss"].items():  # both critics, their targets, the target actor
        assert torch.equal(ft.loss.state_dict()[k], v), k
    # Adam's moments and step counts are the parent's, tensor for tensor ...
    for opt, key in ((ft.actor_opt, "actor_opt"), (ft.critic_opt, "critic_opt")):
        saved = state[key]["state"]
        mine = _params(opt)
        assert len(mine) == len(saved) > 0
        for m, (i, s) in zip(mine, sorted(saved.items()), strict=True):
            for name in ("exp_avg", "exp_avg_sq", "step"):
                assert torch.equal(torch.as_tensor(m[name]), torch.as_tensor(s[name])), (key, i)
    # ... the parent updated from its first batch (the 16 random balls) on: 64 critic
    # steps, every 2nd (policy_delay) an actor step ...
    assert float(_params(ft.critic_opt)[0]["step"]) == 64
    assert float(_params(ft.actor_opt)[0]["step"]) == 32
    # ... but the learning rate is this run's, and counters and replay start empty.
    assert ft.actor_opt.param_groups[0]["lr"] == 3e-4
    assert ft.critic_opt.param_groups[0]["lr"] == TD3.critic_lr
    assert (ft.episodes, ft.updates, len(ft.replay)) == (0, 0, 0)
    # The noise scale continues where the parent's annealing left it (64 of 64 episodes:
    # its end, 0.5), with this run's noise std and schedule end.
    noise = ft.explore[1]
    assert float(state["exploration"]["sigma"]) == pytest.approx(TD3.explore_sigma_end)
    assert float(noise.sigma) == pytest.approx(float(state["exploration"]["sigma"]))
    assert float(noise.std) == pytest.approx(0.15) and float(noise.sigma_end) == pytest.approx(0.2)
    assert float(state["exploration"]["std"]) == pytest.approx(TD3.explore_std)
    kept = TD3Trainer(BanditProblem(ft_td3), SETTINGS, seed=5, run_dir=tmp_path / "kept")
    kept.init_from(state, replay=True)
    assert len(kept.replay) == 64


def test_init_from_refuses_other_networks(parent: Path, tmp_path: Path) -> None:
    wide = dataclasses.replace(TD3, hidden=(32, 32))
    with pytest.raises(CheckpointError, match="hidden"):
        TD3Trainer(BanditProblem(wide), SETTINGS, 0, tmp_path).init_from(load_checkpoint(parent))
    with pytest.raises(CheckpointError, match="obs_dim"):
        TD3Trainer(BanditProblem(TD3, obs_dim=5), SETTINGS, 0, tmp_path).init_from(
            load_checkpoint(parent)
        )
    plain = dataclasses.replace(TD3, critic_norm=None)
    with pytest.raises(CheckpointError, match="critic_norm = 'layer' differs"):
        TD3Trainer(BanditProblem(plain), SETTINGS, 0, tmp_path).init_from(load_checkpoint(parent))
    for key, value in (("critic_head", "hl_gauss"), ("critics", 3)):
        other = dataclasses.replace(TD3, **{key: value})
        with pytest.raises(CheckpointError, match=f"td3.{key} = .* differs"):
            TD3Trainer(BanditProblem(other), SETTINGS, 0, tmp_path).init_from(
                load_checkpoint(parent)
            )
    # A histogram parent: its child must have the same bins (and the same range) ...
    hist = dataclasses.replace(TD3, critic_head="hl_gauss", value_bins=11)
    hist_run = tmp_path / "hist"
    TD3Trainer(BanditProblem(hist), SETTINGS, seed=1, run_dir=hist_run).train()
    for key, value in (("value_bins", 21), ("value_range", [-2.0, 0.0])):
        other = dataclasses.replace(hist, **{key: value})
        with pytest.raises(CheckpointError, match=f"td3.{key} = .* differs"):
            TD3Trainer(BanditProblem(other), SETTINGS, 0, tmp_path / key).init_from(
                load_checkpoint(hist_run)
            )
    # ... and with them it starts from the parent's critics.
    child = TD3Trainer(BanditProblem(hist), SETTINGS, 0, tmp_path / "child")
    child.init_from(load_checkpoint(hist_run))
    for k, v in load_checkpoint(hist_run)["loss"].items():
        assert torch.equal(child.loss.state_dict()[k], v), k
    # The bins' values come from the task's reward bounds (value_range null): the checkpoint
    # keeps its edges, and a task with other bounds (other reward weights) is refused, on a
    # fine-tune and on a resume alike.
    kept = load_checkpoint(hist_run)["value_scale"]["edges"]
    np.testing.assert_allclose(kept, np.linspace(-4.0, 0.0, 12), atol=1e-6)

    class OtherBounds(BanditProblem):
        value_range = [-5.0, 0.0]  # type: ignore[assignment]

    with pytest.raises(CheckpointError, match="value scale"):
        TD3Trainer(OtherBounds(hist), SETTINGS, 0, tmp_path / "b").init_from(
            load_checkpoint(hist_run)
        )
    resumed = TD3Trainer(OtherBounds(hist), SETTINGS, 1, tmp_path / "r")
    with pytest.raises(CheckpointError, match="value scale"):
        resumed.load_state_dict(load_checkpoint(hist_run))
    # A checkpoint written before critic_norm existed: plain MLP critics, read as None.
    old = load_checkpoint(parent)
    del old["td3"]["critic_norm"]
    with pytest.raises(CheckpointError, match="critic_norm = None differs from this run's 'layer'"):
        TD3Trainer(BanditProblem(TD3), SETTINGS, 0, tmp_path).init_from(old)


def test_finetune_records_the_parent_and_resumes_exactly(parent: Path, tmp_path: Path) -> None:
    problem = BanditProblem(dataclasses.replace(TD3, init_random_episodes=0))
    s = dataclasses.replace(SETTINGS, episodes=64, eval_episodes=32, eval_batch=16)
    full = finetune(problem, parent, s, tmp_path / "full", seed=2, config={"seed": 2})
    assert full.episodes == 64 and full.result is not None and full.result.episodes == 32
    state = load_checkpoint(full.checkpoint)
    record = state["config"][PARENT_KEY]
    assert record["checkpoint"] == str(parent / "checkpoint.pt")
    assert (record["episodes"], record["seed"], record["agent"]) == (64, 1, "bandit")
    assert state["episodes"] == 64 and state["seed"] == 2
    # The fine-tune moved the parent's actor (it trained), starting from it.
    p = load_checkpoint(parent)["actor"]
    assert any(not torch.equal(p[k], v) for k, v in state["actor"].items())
    # Stopped after 32 balls and resumed: the same run as the uninterrupted one.
    half = dataclasses.replace(s, episodes=32, eval_episodes=0)
    finetune(problem, parent, half, tmp_path / "part", seed=2, config={"seed": 2})
    resumed = finetune(problem, None, s, tmp_path / "part", seed=2, resume=True)
    b = load_checkpoint(resumed.checkpoint)
    assert b["config"][PARENT_KEY] == record
    assert (b["episodes"], b["updates"]) == (state["episodes"], state["updates"])
    for k, v in state["actor"].items():
        assert torch.equal(b["actor"][k], v), k
    for k, v in state["critic_opt"]["state"].items():
        assert torch.equal(b["critic_opt"]["state"][k]["exp_avg"], v["exp_avg"]), k
    assert resumed.result is not None and full.result is not None
    assert resumed.result.rewards == full.result.rewards
    with pytest.raises(CheckpointError, match="not a fine-tune"):
        finetune(problem, None, s, parent, resume=True)


@pytest.mark.parametrize(
    ("flags", "expected"),
    [
        ([], 0),
        ([0, 0, 0], 0),
        ([1], 1),
        ([1, 1, 0, 1, 1, 1, 0, 1], 3),
        ([0, 1, 1, 1, 1, 0, 0, 1, 1], 4),
        ([1, 1, 1, 1, 1], 5),
        ([1, 0, 1, 0, 1], 1),
    ],
)
def test_longest_rally_of_hand_counted_sequences(flags: list[int], expected: int) -> None:
    assert longest_run(np.array(flags)) == expected


def test_finetune_command_writes_its_run(trained_run: Path, tmp_path: Path) -> None:
    """experiments/finetune.py on the smoke-trained hybrid agent, in the perturbed world."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    args = [
        f"checkpoint={trained_run}",
        "env=perturbed",
        "episodes=20",
        "train.eval_episodes=20",
        "train.eval_batch=10",
        "train.progress=false",
        "hydra.run.dir=ft",
    ]
    proc = run_entry("finetune", args, tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    run = tmp_path / "ft"
    state = load_checkpoint(run)
    assert state["episodes"] == 20 and state["agent"] == "hybrid_rl"
    assert state["config"][PARENT_KEY]["checkpoint"] == str(trained_run / "checkpoint.pt")
    assert state["config"][PARENT_KEY]["episodes"] == 40
    assert state["config"]["env"]["launch"]["bounce_time"] != [0.4, 0.6]  # the other world
    (res,) = run.glob("eval_torch_20ep_seed2024.json")
    rows = (run / "eval_torch_20ep_seed2024.episodes.csv").read_text().splitlines()
    assert rows[0].startswith("episode,hit,returned") and len(rows) == 21
    acc = EventAccumulator(str(run / "tensorboard"), size_guidance={"tensors": 0})
    acc.Reload()
    assert "parent/text_summary" in acc.Tags()["tensors"]
    # A training run is no fine-tune to resume; a missing parent is one error line (the
    # same script, in this process).
    bad = run_in_process("finetune", [f"resume={trained_run}"], tmp_path)
    assert bad.returncode == 2 and "not a fine-tune run" in bad.stderr
    bad = run_in_process("finetune", ["checkpoint=nowhere", "env=perturbed"], tmp_path)
    assert bad.returncode == 2 and "checkpoint not found: nowhere" in bad.stderr


def test_plain_converts_nested_omegaconf_nodes(tmp_path: Path) -> None:
    """experiments/reproduce.py hands run_training a dict of DictConfig sections; what it
    stores in a checkpoint must be plain, or torch's weights-only loader refuses it."""
    from omegaconf import OmegaConf

    from ttrl.training.checkpoint import save_checkpoint
    from ttrl.training.problem import plain

    cfg = {"agent": OmegaConf.create({"td3": {"hidden": [16, 16]}}), "seed": 3}
    out = plain(cfg)
    assert out == {"agent": {"td3": {"hidden": [16, 16]}}, "seed": 3}
    assert type(out["agent"]) is dict and type(out["agent"]["td3"]["hidden"]) is list
    state = {k: 0 for k in ("agent", "obs_dim", "act_dim", "episodes", "actor")}
    save_checkpoint(tmp_path / "c.pt", {**state, "config": out})
    assert load_checkpoint(tmp_path / "c.pt")["config"] == out
