"""experiments/internal_search.py: the agent's internal world, launched from its own state
estimate at the latest frame, predicts the true outcome of any action when its ball is the
true one and the estimate is exact; with nothing searched the study returns the agent's own
balls; the chosen candidate's true outcome is what the study reports."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import torch
from _entry import EXPERIMENTS

from ttrl.training.evaluation import batch_seed


def _script():  # type: ignore[no-untyped-def]
    sys.path.insert(0, str(EXPERIMENTS))
    path = EXPERIMENTS / "internal_search.py"
    spec = importlib.util.spec_from_file_location("internal_search", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["internal_search"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_internal_world_with_the_true_ball_predicts_the_true_outcome() -> None:
    """Noise-free vision, the internal ball = the simulator's: the ball launched from the
    estimate at the latest frame (time shifted to 0 there) meets the same swings as the true
    launch (a stroke start one latency, 38 ms, off flips the return flag of 2 of these 12
    balls' own actions: 83 % agreement, below the bound)."""
    mod = _script()
    ceiling = sys.modules["ceiling"]
    truth = mod.internal_problem("default", {}, vision={"noise_std": 0.0})
    inner = mod.internal_problem("default", {}, vision={"noise_std": 0.0})
    env = truth.make_env(12, 7, evaluation=True)
    base = env.base_env if hasattr(env, "base_env") else env
    agent = truth.make_model_based(env)
    env.set_seed(batch_seed(7, 0, "validation"))
    obs = env.reset()
    act = agent(obs.clone())["action"].double()
    low, high = (x.double() for x in (env.action_spec.space.low[0], env.action_spec.space.high[0]))
    spec = ceiling.CandidateSpec(perturb=7)
    cand = torch.cat([act.unsqueeze(1), ceiling.perturbed_actions(
        act, spec, low, high, torch.Generator().manual_seed(1))], 1).reshape(-1, 10)  # fmt: skip
    rows = torch.arange(12).repeat_interleave(8)
    ep = base.episode
    got = ceiling.Replayer(truth, 4096).play(ep, rows, cand)
    pred = ceiling.Replayer(inner, 4096).play(mod.internal_episode(ep), rows, cand)
    assert got["hit"].mean() > 0.5  # the check has hits to compare
    assert (pred["hit"] == got["hit"]).mean() >= 0.95
    assert (pred["returned"] == got["returned"]).mean() >= 0.95
    both = got["returned"] & pred["returned"]
    # The estimate of a drag flight by the (1, 1, 2) polynomial fit is not exact even
    # without noise: the landing points differ by centimetres, not by the ~metres of a
    # misaligned swing.
    err = np.abs(pred["distance"][both] - got["distance"][both])
    assert np.median(err) < 0.03 and err.max() < 0.2


def test_nothing_searched_returns_the_agents_own_balls() -> None:
    mod = _script()
    a = mod.run(balls=20, batch=20, seed=7, k=2, rounds=0, outcomes=(), timed=0)
    assert not a["searched"].any()
    np.testing.assert_array_equal(a["returned"], a["mb_returned"])
    b = mod.run(balls=20, batch=20, seed=7, k=4, rounds=1, outcomes=(1, 2, 3), timed=0)
    np.testing.assert_array_equal(b["mb_returned"], a["mb_returned"])  # the same balls
    s = b["searched"]
    assert s.any() and not s[b["outcome"] == 0].any()
    assert (b["oracle"] >= b["returned"]).all()  # the chosen one is among the candidates
    assert (b["oracle"] >= b["mb_returned"]).all()  # and so is the agent's own action
