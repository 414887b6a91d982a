"""The five reward terms of III-C-3 against hand-computed numbers."""

from __future__ import annotations

import pytest
import torch

from ttrl.envs.config import RewardConfig
from ttrl.envs.outcome import Outcome, Termination
from ttrl.envs.reward import reward_terms


def _outcome(rows: list[dict]) -> Outcome:
    out = Outcome.empty(len(rows))
    for i, r in enumerate(rows):
        for key, value in r.items():
            getattr(out, key)[i] = torch.as_tensor(value, dtype=getattr(out, key).dtype)
    return out


# Defaults: w = (1, 1, 0.5, 2, 2), band [0.05, 0.40], tolerance 0.2, d0 = 0.2.
CASES = [
    # (outcome fields, target, expected (r_hit, r_net, r_height, r_land, r_distance))
    ({}, (0.685, 0.0), (0, 0, 0, 0, 0)),  # missed
    ({"hit": True, "termination": int(Termination.ROBOT_SIDE)}, (0.685, 0.0), (1, 0, 0, 0, 0)),
    (
        {
            "hit": True,
            "passed_net": True,
            "net_height": 0.2,
            "returned": True,
            "landing_pos": (0.785, 0.0),
        },
        (0.685, 0.0),
        (1, 1, 0.5, 2, 2 * 0.2 / 0.3),
    ),
    (
        {
            "hit": True,
            "passed_net": True,
            "net_height": 0.5,
            "returned": True,
            "landing_pos": (0.685, 0.3),
        },
        (0.685, 0.0),
        (1, 1, 0.0, 2, 2 * 0.2 / 0.5),
    ),  # 0.1 too high
    ({"hit": True, "passed_net": True, "net_height": 0.8}, (0.685, 0.0), (1, 1, -0.5, 0, 0)),
    ({"hit": True, "passed_net": True, "net_height": 0.0}, (0.685, 0.0), (1, 1, 0.25, 0, 0)),
    ({"hit": True, "net_hit": True, "net_height": -0.05}, (0.685, 0.0), (1, 0, 0.0, 0, 0)),
    ({"hit": True, "net_hit": True, "net_height": -0.15}, (0.685, 0.0), (1, 0, -0.5, 0, 0)),
]


@pytest.mark.parametrize(("fields", "target", "expected"), CASES)
def test_terms_match_hand_values(fields: dict, target, expected) -> None:
    out = _outcome([fields])
    terms = reward_terms(out, torch.tensor([target], dtype=torch.float64), RewardConfig())
    got = [float(terms[k][0]) for k in ("r_hit", "r_net", "r_height", "r_land", "r_distance")]
    assert got == pytest.approx(expected, abs=1e-12)


def test_weights_scale_each_term() -> None:
    out = _outcome([CASES[2][0]])
    cfg = RewardConfig(
        w_hit=3.0, w_net=0.0, w_height=2.0, w_land=-1.0, w_distance=10.0, distance_scale=0.1
    )
    terms = reward_terms(out, torch.tensor([[0.685, 0.0]], dtype=torch.float64), cfg)
    got = [float(terms[k][0]) for k in ("r_hit", "r_net", "r_height", "r_land", "r_distance")]
    assert got == pytest.approx([3.0, 0.0, 2.0, -1.0, 10.0 * 0.1 / 0.2], abs=1e-12)
