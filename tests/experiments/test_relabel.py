"""Hindsight target relabelling (``td3.relabel_targets``): a relabelled transition is what the
env gives when the same ball meets the same world action with the new target (reward and
observation); copies whose action the new target would turn into another world action are
dropped; agents whose prior aims at the target refuse it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from ttrl.envs import TableTennisEnv
from ttrl.training.problem import TableTennisProblem
from ttrl.training.store import load_config
from ttrl.training.td3 import TD3Config
from ttrl.training.trainer import TD3Trainer, TrainSettings

ENV = load_config("env", "default")


def _step(agent: str, n: int, scale: float) -> tuple[TableTennisProblem, TableTennisEnv, object]:
    """``agent``'s problem, its base env and one collected step of ``n`` balls with policy
    actions ``scale * N(0, 1)``; each row tagged with its index (``row``)."""
    problem = TableTennisProblem(load_config("agent", agent), ENV)
    env = problem.make_env(n, seed=5)
    td = env.reset()
    td["action"] = (scale * torch.randn(n, 10, generator=torch.Generator().manual_seed(0))).clamp(
        -1, 1
    )
    data = env.step(td)
    data["row"] = torch.arange(n)
    return problem, env.base_env, data


def test_relabelled_transitions_are_the_envs_for_the_new_target() -> None:
    problem, base, data = _step("hybrid_rl", 24, 0.3)
    returned = data["next", "info", "returned"].reshape(-1)
    assert int(returned.sum()) >= 5  # distances to relabel (10 of 24)
    rel = problem.relabel(data, 6, torch.Generator().manual_seed(1))
    rows = rel["row"]
    assert 0 < rows.numel() <= 24 * 6
    assert not torch.equal(rel["target"], data["target"][rows])

    # The reference: the same balls replayed in the world with the new targets.
    m = rows.numel()
    sim = TableTennisEnv(problem.env_settings(), batch_size=m, seed=0, arm=problem.arm)
    ep = dataclasses.replace(base.last_step.episode.index(rows), target=rel["target"].double())
    td = sim.replay(ep)
    td["action"] = problem.mapping.action(rel["action"], rel).float()
    nxt = sim.step(td)["next"]
    torch.testing.assert_close(rel["next", "reward"], nxt["reward"], atol=1e-5, rtol=0)
    torch.testing.assert_close(rel["next", "info", "r_distance"], nxt["info", "r_distance"])
    # ... and the distance term did change for returned balls
    back = returned[rows]
    moved = (rel["next", "reward"] - data["next", "reward"][rows]).abs().reshape(-1)
    assert float(moved[back].min()) > 0 and float(moved[~back].max()) == 0.0

    # The state: the hybrid's normalised target entries (7, 8) by hand, the rest unchanged.
    cfg = load_config("agent", "hybrid_rl")["observation"]
    centre, scale = torch.tensor(cfg["center"][7:9]), torch.tensor(cfg["scale"][7:9])
    obs = rel["observation"]
    torch.testing.assert_close(obs[:, 7:9], (rel["target"] - centre) / scale)
    torch.testing.assert_close(obs[:, :7], data["observation"][rows][:, :7])


def test_copies_that_flip_the_learned_orientation_are_dropped() -> None:
    """Pure RL's azimuth and spin take the sign of target_y - p_h,y: a new target on the
    other side of the hit point would make the same policy action another swing."""
    problem, _, data = _step("pure_rl", 40, 0.6)
    k = 5
    rel = problem.relabel(data, k, torch.Generator().manual_seed(2))
    # the targets drawn, in the same order (TargetConfig.sample on one generator)
    drawn = problem.env_config.target_region.sample(40 * k, torch.Generator().manual_seed(2))
    rows = torch.arange(40).repeat_interleave(k)
    hit_y = problem.mapping.action(data["action"], data)[:, 1].double()[rows]
    old_side = data["target"][rows, 1].double() >= hit_y
    keep = (drawn[:, 1] >= hit_y) == old_side
    assert 0 < int(keep.sum()) < 40 * k  # both cases occur
    torch.testing.assert_close(rel["row"], rows[keep])
    torch.testing.assert_close(rel["target"], drawn[keep].float())


def test_agents_aiming_with_a_prior_refuse_relabelling(tmp_path: Path) -> None:
    for agent, extra in (
        ("hybrid_rl_mb", {}),
        ("hybrid_rl", {"observation": {"prior": True}}),
    ):
        cfg = load_config("agent", agent)
        cfg = {**cfg, **{k: {**cfg.get(k, {}), **v} for k, v in extra.items()}}
        cfg["td3"] = {**cfg.get("td3", {}), "relabel_targets": 2}
        if extra:
            cfg["action"] = {**cfg.get("action", {}), "prior": {"kind": "box", "agent": None}}
        with pytest.raises(ValueError, match="relabel_targets"):
            TableTennisProblem(cfg, ENV)
    cfg = load_config("agent", "pure_rl")
    cfg["td3"] = {**cfg.get("td3", {}), "relabel_targets": 2}
    with pytest.raises(ValueError, match="relabel_targets: the training target is fixed"):
        TableTennisProblem(cfg, {**ENV, "target": "center"})
    with pytest.raises(ValueError, match="relabel_targets"):
        TD3Config(relabel_targets=-1)
    problem, _, data = _step("pure_rl", 4, 0.3)
    with pytest.raises(ValueError, match=r"lack next/info \['r_distance'\]"):
        problem.relabel(data.exclude(("next", "info", "r_distance")), 2, torch.Generator())

    # The trainer: every real ball once, plus its kept copies.
    cfg["td3"] = {**cfg["td3"], "batch_size": 16}
    problem = TableTennisProblem(cfg, ENV)
    s = TrainSettings(episodes=100, env_batch=50, eval_episodes=0, progress=False, threads=1)
    trainer = TD3Trainer(problem, s, seed=0, run_dir=tmp_path)
    trainer.train()
    assert 100 + 20 < len(trainer.replay) <= 100 * (1 + 2)
