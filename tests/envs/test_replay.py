"""TableTennisEnv.replay and Episode.index: the same balls played again, several actions each."""

from __future__ import annotations

import re

import pytest
import torch
from _predicting import predicting

from ttrl.agents.scripted import scripted_action
from ttrl.envs import TableTennisEnv
from ttrl.envs.env import Episode
from ttrl.envs.launch import Launch
from ttrl.envs.vision_model import Observation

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


def _numbered(n: int = 4, frames: int = 3) -> Episode:
    """``n`` episodes whose every field holds its row number ``k`` (targets ``[k, 10 k]``)."""

    def rows(*shape: int) -> torch.Tensor:
        k = torch.arange(n, dtype=torch.float64)
        return k.view(-1, *([1] * len(shape))).expand(n, *shape).clone()

    launch = Launch(
        pos=rows(3), vel=rows(3), bounce_pos=rows(3), bounce_time=rows(), spin=rows(3),
        pre_bounces=torch.arange(n), watch_from=rows(),
    )  # fmt: skip
    obs = Observation(times=rows(frames), pos=rows(frames, 3), est_pos=rows(3), est_vel=rows(3))
    target = torch.stack([torch.arange(n), 10 * torch.arange(n)], -1).double()
    return Episode(launch=launch, obs=obs, target=target, q_init=rows(6))


@pytest.mark.parametrize(
    ("rows", "picked"),
    [
        (torch.tensor([2, -1, 2]), [2, 3, 2]),
        (slice(1, 3), [1, 2]),
        (slice(None, None, 2), [0, 2]),
        (torch.tensor([True, False, False, True]), [0, 3]),
        (torch.tensor([], dtype=torch.int64), []),
    ],
)
def test_index_picks_the_rows_of_every_field(rows: torch.Tensor | slice, picked: list) -> None:
    out = _numbered().index(rows)
    k = torch.tensor(picked, dtype=torch.float64)
    assert torch.equal(out.target, torch.stack([k, 10 * k], -1).reshape(-1, 2))
    # Each field's per-row shape, and what it holds: its row number everywhere.
    fields = {
        "q_init": (out.q_init, (6,)), "launch.pos": (out.launch.pos, (3,)),
        "launch.vel": (out.launch.vel, (3,)), "launch.bounce_pos": (out.launch.bounce_pos, (3,)),
        "launch.bounce_time": (out.launch.bounce_time, ()), "launch.spin": (out.launch.spin, (3,)),
        "launch.pre_bounces": (out.launch.pre_bounces, ()),
        "launch.watch_from": (out.launch.watch_from, ()), "obs.times": (out.obs.times, (3,)),
        "obs.pos": (out.obs.pos, (3, 3)), "obs.est_pos": (out.obs.est_pos, (3,)),
        "obs.est_vel": (out.obs.est_vel, (3,)),
    }  # fmt: skip
    for name, (got, shape) in fields.items():
        assert got is not None, name
        want = k.view(-1, *([1] * len(shape))).expand(len(picked), *shape)
        assert torch.equal(got.double(), want), name


WANT = (
    "rows: expected a slice, an int64 index [M] in [-4, 4) or a bool mask [4] "
    "(the batch has 4 rows)"
)


@pytest.mark.parametrize(
    ("rows", "got"),
    [
        (torch.tensor([0, 4]), "got values in [0, 4]"),
        (torch.tensor([-5, 1]), "got values in [-5, 1]"),
        (torch.tensor([0.0, 1.0]), "got dtype float32"),
        (torch.tensor([0, 1], dtype=torch.int32), "got dtype int32"),
        (torch.tensor([True, False]), "got a bool mask of length 2"),
        (torch.tensor([[0, 1]]), "got shape (1, 2)"),
        (torch.tensor(1), "got shape ()"),
        ([0, 1], "got list"),
        (slice(None, None, -1), "got a slice with step -1 (a positive int)"),
    ],
)
def test_bad_rows_are_named(rows: object, got: str) -> None:
    with pytest.raises(ValueError, match=re.escape(f"{WANT}, {got}")):
        _numbered().index(rows)  # type: ignore[arg-type]
