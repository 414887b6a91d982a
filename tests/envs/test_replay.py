"""TableTennisEnv.replay and Episode.index: the same balls played again, several actions each."""

from __future__ import annotations

import pytest
import torch
from _predicting import predicting

from ttrl.agents.scripted import scripted_action
from ttrl.envs import TableTennisEnv

OUTCOME = ("hit", "returned", "crashed", "passed_net", "landing_pos", "sigma", "hit_time")


def test_replayed_rows_end_as_the_original_balls() -> None:
    """Each of 8 balls replayed 3 times in one batch of 24: the rows with the ball's own
    action end exactly as the ball did when it was first played, the rows with another
    action differently; replaying draws nothing from the env's generator."""
    first = predicting({"target": "center"}, batch_size=8, seed=11)
    td = first.reset()
    g = torch.Generator().manual_seed(5)
    action = scripted_action(td, first.arm, first.ball_model)
    action = action + 0.02 * torch.randn(action.shape, generator=g).to(action)
    td["action"] = action
    played = first.step(td)["next", "info"]
    assert bool(played["hit"].any())  # the comparison below sees hits, not only misses

    k = 3
    rows = torch.arange(8).repeat_interleave(k)
    twin = TableTennisEnv({"target": "center"}, batch_size=8 * k, seed=99)
    fresh = TableTennisEnv({"target": "center"}, batch_size=8 * k, seed=99)
    obs = twin.replay(first.episode.index(rows))
    assert torch.equal(obs["ball_obs"], td["ball_obs"][rows])
    moved = action[rows].clone()
    moved[1::k, 9] += 0.15  # the second copy of every ball swings 150 ms later
    obs["action"] = moved
    again = twin.step(obs)["next", "info"]
    for key in OUTCOME:
        assert torch.equal(again[key][0::k], played[key]), key
        assert torch.equal(again[key][2::k], played[key]), key
    hits = played["hit"].squeeze(-1)
    assert not torch.equal(again["hit_time"][1::k][hits], played["hit_time"][hits])
    # The generator was not touched: the next balls are those of an env that never replayed.
    assert torch.equal(twin.reset()["ball_obs"], fresh.reset()["ball_obs"])


def test_replay_of_the_wrong_size_is_named() -> None:
    env = TableTennisEnv(batch_size=4, seed=1)
    env.reset()
    assert env.episode is not None
    with pytest.raises(ValueError, match="episode: expected 6 rows"):
        TableTennisEnv(batch_size=6, seed=1).replay(env.episode.index(slice(0, 3)))
    with pytest.raises(ValueError, match="episode: expected an Episode"):
        env.replay("balls")  # type: ignore[arg-type]
