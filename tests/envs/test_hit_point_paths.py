"""select_hit_point's chunk loop on numpy (the CPU path) against the same loop on torch (the
accelerator path, forced on the CPU): the same hitting points, bit for bit, for the env's
balls."""

from __future__ import annotations

import pytest
import torch

import ttrl.agents.hit_point as hp
from ttrl.envs import TableTennisEnv
from ttrl.planning import PlannerConfig


@pytest.mark.parametrize("safe", [True, False])
def test_numpy_and_torch_loops_agree(safe: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    env = TableTennisEnv({"backend": "torch", "target": "random"}, batch_size=256, seed=3)
    env.reset()
    ep = env.episode
    est_pos = ep.obs.est_pos.clone()
    est_pos[3] = float("nan")  # a bad row: invalid in both
    cfg = env.planner_config if safe else PlannerConfig(safe=False)
    args = (est_pos, ep.obs.est_vel, env.arm, ep.q_init, env.predictor_model, cfg)
    fast = hp.select_hit_point(*args, horizon=1.5, dt=0.005)
    monkeypatch.setattr(hp, "_FORCE_TORCH", True)
    ref = hp.select_hit_point(*args, horizon=1.5, dt=0.005)
    for field in ("pos", "time", "ball_vel", "valid"):
        assert torch.equal(getattr(fast, field), getattr(ref, field)), field
    assert not bool(fast.valid[3]) and bool(fast.valid.float().mean() > 0.8)
    env.close()
