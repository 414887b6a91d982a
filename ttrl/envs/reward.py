"""The reward of section III-C-3: five terms (hit; passes the net; net-crossing height in a good
band, too low or too high penalised; lands on the opponent's side; inverse distance to the
target), each weighted by ``RewardConfig`` and reported separately."""

from __future__ import annotations

import torch

from ttrl.envs.config import RewardConfig
from ttrl.envs.outcome import Outcome

TERMS = ("r_hit", "r_net", "r_height", "r_land", "r_distance")


def height_score(height: torch.Tensor, cfg: RewardConfig) -> torch.Tensor:
    """``[N]`` in [-1, 1]: 1 inside ``cfg.height_band``, falling linearly to -1 at
    ``cfg.height_tolerance`` outside it (net_height is the clearance over the net top [m])."""
    lo, hi = cfg.height_band
    gap = torch.clamp(lo - height, min=0.0) + torch.clamp(height - hi, min=0.0)
    return torch.where(
        gap > 0, 1.0 - 2.0 * (gap / cfg.height_tolerance).clamp(max=1.0), torch.ones_like(height)
    )


def distance_reward(
    returned: torch.Tensor, landing_pos: torch.Tensor, target: torch.Tensor, cfg: RewardConfig
) -> torch.Tensor:
    """``[N]`` ``r_distance = w_distance * returned * d0 / (d0 + |landing_pos - target|)``
    (``returned [N]`` 0/1, ``landing_pos``, ``target [N, 2]`` [m]; d0 = distance_scale): the
    only term that depends on the target (hindsight relabelling recomputes it alone)."""
    d = (landing_pos - target.to(landing_pos)).norm(dim=-1)
    d0 = cfg.distance_scale
    term = cfg.w_distance * d0 / (d0 + d)
    return torch.where(returned.to(torch.bool), term, torch.zeros_like(term))


def term_bounds(cfg: RewardConfig) -> dict[str, tuple[float, float]]:
    """``{name: (low, high)}`` of each term (names in :data:`TERMS`, in order): ``[0, w]``
    for the four that are non-negative, ``[-w_height, w_height]`` for ``r_height``
    (:func:`height_score` lies in [-1, 1]); e.g. the ranges of a per-term critic's heads
    (``td3.critic_head: terms``)."""
    return {
        "r_hit": (0.0, cfg.w_hit),
        "r_net": (0.0, cfg.w_net),
        "r_height": (-cfg.w_height, cfg.w_height),
        "r_land": (0.0, cfg.w_land),
        "r_distance": (0.0, cfg.w_distance),
    }


def reward_bounds(cfg: RewardConfig) -> tuple[float, float]:
    """``(low, high)``: the least and the most one episode's reward can be, the sums of the
    terms' bounds (:func:`term_bounds`), e.g. the range of a histogram critic's values
    (``td3.critic_head``)."""
    bounds = term_bounds(cfg).values()
    return sum(lo for lo, _ in bounds), sum(hi for _, hi in bounds)


def reward_terms(
    outcome: Outcome, target: torch.Tensor, cfg: RewardConfig
) -> dict[str, torch.Tensor]:
    """The five weighted terms ``{name: [N]}`` (names in :data:`TERMS`).

    - ``r_hit = w_hit * hit``
    - ``r_net = w_net * passed_net`` (crossed x = 0 above the net after the hit)
    - ``r_height = w_height * height_score(net_height)`` for balls that reached the net
      plane (passed or touched the net), else 0
    - ``r_land = w_land * returned``
    - ``r_distance = w_distance * returned * d0 / (d0 + distance)``, d0 = distance_scale
    """
    dtype = outcome.net_height.dtype
    hit = outcome.hit.to(dtype)
    passed = outcome.passed_net.to(dtype)
    reached = (outcome.passed_net | outcome.net_hit).to(dtype)
    returned = outcome.returned.to(dtype)
    return {
        "r_hit": cfg.w_hit * hit,
        "r_net": cfg.w_net * passed,
        "r_height": cfg.w_height * reached * height_score(outcome.net_height, cfg),
        "r_land": cfg.w_land * returned,
        "r_distance": distance_reward(returned, outcome.landing_pos, target, cfg).to(dtype),
    }
