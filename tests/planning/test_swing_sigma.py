"""What a plan executes next to what was asked (hit time, racket velocity), and
``PlannerConfig.max_sigma`` (hypothesis properties against the uncapped planner)."""

from __future__ import annotations

import math

import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ttrl.kinematics import Arm
from ttrl.planning import HitAction, PlannerConfig, PlanStatus, plan_swing

ARM = Arm.default()
# Checks that run after time scaling: a row refused by one of them still had its sigma
# computed from a real hit pose.
AFTER_SIGMA = (
    PlanStatus.OK,
    PlanStatus.JOINT_LIMIT,
    PlanStatus.TABLE_COLLISION,
    PlanStatus.BASE_COLLISION,
)


def _plausible(seed: int, speed: float, t_h: float, n: int = 6) -> HitAction:
    """Hits an agent would ask for: over the robot's half, facing +x, slow to fast."""
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(n, 10, generator=g, dtype=torch.float64)
    pos = torch.stack([-1.35 + 0.5 * u[:, 0], -0.5 + u[:, 1], 0.92 + 0.4 * u[:, 2]], -1)
    rpy = math.pi / 2 * torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64) + 0.6 * (u[:, 3:6] - 0.5)
    vel = speed * torch.nn.functional.normalize(u[:, 6:9] - torch.tensor([0.0, 0.5, 0.5]), dim=-1)
    return HitAction(pos, rpy, vel, torch.full((n,), t_h, dtype=torch.float64))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    speed=st.floats(0.3, 12.0),
    t_h=st.floats(0.05, 0.6),
    max_sigma=st.one_of(st.floats(1.0, 4.0), st.sampled_from([1.0, 1.0 + 1e-12, 2.0])),
)
def test_max_sigma_refuses_exactly_the_plans_beyond_it(seed, speed, t_h, max_sigma) -> None:
    act = _plausible(seed, speed, t_h)
    q0 = ARM.home.expand(act.batch_size, -1).clone()
    free = plan_swing(ARM, q0, act)  # the paper's planner: never refused for sigma
    capped = plan_swing(ARM, q0, act, PlannerConfig(max_sigma=max_sigma))
    assert not bool((free.reason == PlanStatus.SIGMA_TOO_LARGE).any())
    # A feasible plan never needs more scaling than allowed.
    assert bool((capped.sigma[capped.feasible] <= max_sigma).all())
    # The reason is set exactly for the rows whose uncapped sigma exceeds max_sigma (and
    # that no earlier check refused); every other row keeps the uncapped decision.
    later = torch.isin(free.reason, torch.tensor([int(r) for r in AFTER_SIGMA]))
    expected = later & (free.sigma > max_sigma)
    assert torch.equal(capped.reason == PlanStatus.SIGMA_TOO_LARGE, expected)
    assert torch.equal(capped.reason[~expected], free.reason[~expected])
    assert not bool(capped.feasible[expected].any())


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), speed=st.floats(0.3, 12.0), t_h=st.floats(0.1, 0.6))
def test_executed_hit_next_to_the_requested_one(seed, speed, t_h) -> None:
    act = _plausible(seed, speed, t_h)
    q0 = ARM.home.expand(act.batch_size, -1).clone()
    plan = plan_swing(ARM, q0, act)
    assert torch.equal(plan.time_requested, act.time) and torch.equal(plan.vel_requested, act.vel)
    f = plan.feasible
    torch.testing.assert_close(plan.t_hit[f], plan.sigma[f] * act.time[f], rtol=1e-12, atol=0)
    assert bool((plan.hit_vel[~f] == 0).all())
    if not bool(f.any()):
        return
    # The racket-centre velocity at the hit from FK of the sampled swing (a backward
    # difference over the forward phase), not from the planner's Jacobian.
    h = 1e-6
    t = torch.stack([plan.t_hit - h, plan.t_hit], -1)  # [B, 2]
    (q,) = plan.sample(t, derivatives=0)
    p, _ = ARM.fk_world(q[f].reshape(-1, 6))
    p = p.reshape(-1, 2, 3)
    fd = (p[:, 1] - p[:, 0]) / h
    torch.testing.assert_close(plan.hit_vel[f], fd, atol=2e-4, rtol=0)
    # Slowing down by sigma never speeds the racket up beyond what was asked.
    assert bool((plan.hit_vel[f].norm(dim=-1) <= act.vel[f].norm(dim=-1) + 1e-9).all())


def test_sigma_one_executes_the_request() -> None:
    """The README example: a moderate hit needs no scaling; the swing hits at the
    requested time with the requested velocity (eq. 5 solved exactly inside the box)."""
    act = HitAction(
        pos=torch.tensor([[-1.0, 0.1, 1.05]]),
        rpy=torch.tensor([[math.pi / 2, 0.0, math.pi / 2]]),
        vel=torch.tensor([[1.0, 0.0, 0.3]]),
        time=torch.tensor([0.35]),
    )
    plan = plan_swing(ARM, ARM.home.unsqueeze(0), act)
    assert plan.reason_names() == ["OK"] and float(plan.sigma) == 1.0
    torch.testing.assert_close(plan.t_hit, act.time.double(), atol=1e-7, rtol=0)
    torch.testing.assert_close(plan.hit_vel, act.vel.double(), atol=1e-6, rtol=0)
    # A 2 m/s request of the same pose needs sigma > 2: refused with max_sigma = 1.5.
    fast = HitAction(
        act.pos, torch.tensor([[0.0, 1.4, 0.0]]), torch.tensor([[2.0, 0.0, 0.3]]), act.time
    )
    slow = plan_swing(ARM, ARM.home.unsqueeze(0), fast)
    assert bool(slow.feasible) and float(slow.sigma) > 2.0
    assert float(slow.t_hit) > 2.0 * 0.35 and float(slow.hit_vel.norm()) < 1.0
    refused = plan_swing(ARM, ARM.home.unsqueeze(0), fast, PlannerConfig(max_sigma=1.5))
    assert refused.reason_names() == ["SIGMA_TOO_LARGE"] and float(refused.t_hit) == 0.0
