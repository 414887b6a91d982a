"""Shared fixtures of the environment tests."""

from __future__ import annotations

import pytest
import torch

from ttrl.envs.config import EnvConfig
from ttrl.envs.tracking import ArmMotion, track
from ttrl.kinematics import Arm
from ttrl.planning import PlanStatus, SwingPlan


@pytest.fixture(scope="session")
def arm() -> Arm:
    return Arm.default()


@pytest.fixture(scope="session")
def resting():
    """``resting(arm, n)``: motions of ``n`` arms that stay at ``arm.home``."""
    return resting_motion


def resting_motion(arm: Arm, n: int, cfg: EnvConfig | None = None) -> ArmMotion:
    """``n`` arms that stay at ``arm.home`` (an infeasible plan holds q_init)."""
    q0 = arm.home.unsqueeze(0).expand(n, -1).clone()
    coeffs = torch.zeros(n, 2, 6, 6, dtype=torch.float64)
    coeffs[..., 0] = q0.unsqueeze(1)
    zeros = torch.zeros(n, dtype=torch.float64)
    plan = SwingPlan(
        q_init=q0,
        q_hit=q0,
        qd_hit=torch.zeros_like(q0),
        coeffs=coeffs,
        phase_time=zeros,
        sigma=torch.ones(n, dtype=torch.float64),
        feasible=torch.zeros(n, dtype=torch.bool),
        reason=torch.full((n,), int(PlanStatus.IK_FAILED)),
    )
    return track(plan, zeros, (cfg or EnvConfig()).tracking)
