"""The swept checks against dense sampling on near misses (the planner's safety claim).

Low, downward hits over the robot's half of the table make many swings pass within a
centimetre or two of the table clearance, and some dip below it (refused). Every
feasible plan, sampled less than 1 ms apart, must keep the racket centre and the arm's
joint origins (``Arm.link_coords``, checked against a hand-written DH product in
tests/kinematics; each swing's closest approach again by pytorch-kinematics) clear of the
table box and of the base column. The near misses make sure that a check which looked
only at its own samples, or got a phase wrong, fails here (tried: both do).
"""

from __future__ import annotations

import math

import pytest
import torch

from ttrl.kinematics import Arm
from ttrl.planning import HitAction, PlannerConfig, PlanStatus, plan_swing

ARM = Arm.default()
CFG = PlannerConfig()


def _near_miss_actions(n: int, seed: int) -> HitAction:
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(n, 10, generator=g, dtype=torch.float64)
    top = CFG.table.height
    pos = torch.stack(
        [-1.30 + 0.5 * u[:, 0], -0.5 + u[:, 1], top + CFG.min_hit_height + 0.15 * u[:, 2]], -1
    )
    rpy = math.pi / 2 * torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64) + 0.6 * (u[:, 3:6] - 0.5)
    vel = torch.stack([1.0 + 2.0 * u[:, 6], 0.6 * (u[:, 7] - 0.5), -2.5 * u[:, 8]], -1)
    return HitAction(pos, rpy, vel, 0.2 + 0.3 * u[:, 9])


def _excess_over_table(p: torch.Tensor, grow: float, clearance: float) -> torch.Tensor:
    """Height above the allowed minimum while over the grown footprint, +inf elsewhere."""
    tb = CFG.table
    over = (p[..., 0].abs() <= tb.half_length + grow) & (p[..., 1].abs() <= tb.half_width + grow)
    excess = p[..., 2] - (tb.height + clearance)
    return torch.where(over, excess, torch.full_like(excess, math.inf))


def _inside_base_column(p_base: torch.Tensor, radius: float) -> torch.Tensor:
    rho = p_base[..., :2].norm(dim=-1)
    return (rho <= radius) & (p_base[..., 2] <= CFG.base_height)


N = 300
N_SAMPLES = 4000  # per swing, over its own duration (< 1 ms apart; the racket moves < 8 mm)


@pytest.fixture(scope="module")
def near_misses():
    act = _near_miss_actions(N, seed=0)
    q0 = ARM.home.expand(N, -1).clone()
    return act, q0, plan_swing(ARM, q0, act, CFG)


def _dense(plan, rows: torch.Tensor) -> torch.Tensor:
    """Joint angles ``[R, N_SAMPLES, 6]`` of ``rows`` over each one's own swing."""
    frac = torch.linspace(0.0, 1.0, N_SAMPLES, dtype=torch.float64)
    t = plan.duration[rows].unsqueeze(-1) * frac
    return plan.select(rows).sample(t, derivatives=0)[0]


def test_feasible_swings_stay_clear_when_sampled_densely(near_misses) -> None:
    _, _, plan = near_misses
    feas = plan.feasible.nonzero().squeeze(-1)
    # The batch must exercise the checks: some refusals for the table, many feasible rows.
    assert int((plan.reason == PlanStatus.TABLE_COLLISION).sum()) >= 20
    assert feas.numel() >= 150
    assert float(plan.duration[feas].max()) / N_SAMPLES < 1e-3  # samples <= 1 ms apart
    q = _dense(plan, feas)
    coords = ARM.link_coords(q.reshape(-1, 6))  # [7, 3, F N], base frame
    pts_b = coords.permute(2, 0, 1)  # frames 1..6, racket centre
    pts_w = ARM.base_to_world(pts_b)
    r = ARM.racket_radius
    excess = _excess_over_table(pts_w[:, -1], r, CFG.table_clearance).view(feas.numel(), -1)
    closest, at = excess.min(-1)
    assert bool((closest >= -1e-9).all()), f"racket below clearance by {-float(closest.min())} m"
    # Teeth: swings that pass within 1 cm of the clearance are among the feasible ones.
    assert int((closest < 0.01).sum()) >= 5
    # The closest approach of each swing again, by pytorch-kinematics.
    q_close = q[torch.arange(feas.numel()), at]
    racket_pk, _ = ARM.fk_world(q_close)
    assert bool((_excess_over_table(racket_pk, r, CFG.table_clearance) >= -1e-9).all())
    arm_excess = _excess_over_table(pts_w[:, 1:-1], CFG.link_clearance, CFG.link_clearance)
    assert bool((arm_excess >= -1e-9).all())
    # Base column: the racket (grown by its radius) and frames 2..6 stay out.
    assert not bool(_inside_base_column(pts_b[:, -1], CFG.base_radius + r - 1e-9).any())
    assert not bool(_inside_base_column(pts_b[:, 1:-1], CFG.base_radius - 1e-9).any())


def test_refused_near_misses_do_dip_when_planned_without_the_check(near_misses) -> None:
    """Table refusals are real: the same swing planned with zero clearance (so the check
    lets it through) goes below the default clearance when sampled densely."""
    act, q0, plan = near_misses
    refused = plan.reason == PlanStatus.TABLE_COLLISION
    loose = plan_swing(ARM, q0, act, PlannerConfig(table_clearance=0.0, link_clearance=0.0))
    rows = (refused & loose.feasible).nonzero().squeeze(-1)
    assert rows.numel() >= 10
    q = _dense(loose, rows)
    racket, _ = ARM.fk_world(q.reshape(-1, 6))
    excess = _excess_over_table(racket, ARM.racket_radius, CFG.table_clearance)
    closest = excess.view(rows.numel(), -1).amin(-1)
    # Most refused swings really violate the clearance (the rest are within the check's
    # conservative margin, which is at most a few millimetres at the finest level).
    assert float((closest < 0).double().mean()) >= 0.8


@pytest.mark.parametrize("n", [8, 4096])  # both link-point kernels
def test_float32_geometry_error_is_far_below_the_slack(n: int) -> None:
    """The swept checks compute points in float32 and widen every margin by a slack; the
    float32 points must be within a tenth of it of the float64 ones, anywhere in the limits."""
    from ttrl.planning.swing import _GEOMETRY_SLACK, _check_geometry

    g = torch.Generator().manual_seed(n)
    lim = ARM.position_limits
    q = lim[:, 0] + torch.rand(n, 6, generator=g, dtype=torch.float64) * (lim[:, 1] - lim[:, 0])
    weights = _check_geometry(ARM)[0]
    p64 = torch.einsum("pk,kcm->pcm", weights, ARM.link_coords(q))
    p32 = torch.einsum("pk,kcm->pcm", weights.float(), ARM.link_coords(q.float()))
    err = float((p32.double() - p64).abs().max())
    assert err < 0.1 * _GEOMETRY_SLACK, err


def test_a_rows_plan_does_not_depend_on_its_batch(near_misses) -> None:
    """Planned alone, each of the near misses gets the decision it got in the batch."""
    act, q0, plan = near_misses
    for i in range(0, N, 5):
        one = plan_swing(
            ARM,
            q0[i : i + 1],
            HitAction(
                act.pos[i : i + 1], act.rpy[i : i + 1], act.vel[i : i + 1], act.time[i : i + 1]
            ),
            CFG,
        )
        assert int(one.reason[0]) == int(plan.reason[i]), i
        torch.testing.assert_close(one.q_hit[0], plan.q_hit[i], atol=1e-9, rtol=0)
        torch.testing.assert_close(one.sigma[0], plan.sigma[i], atol=1e-12, rtol=1e-12)


def test_no_safety_planner_passes_table_collisions_on_to_the_arm(near_misses) -> None:
    """The paper's "no safety" planner has no clearance or joint-limit checks: swings the
    safe planner refuses for the table reach the arm unchanged (quintics of Table I at
    sigma 1), and sampled densely some really go below the table top (the simulators'
    execution model then ends them as crashes)."""
    act, q0, plan = near_misses
    refused = plan.reason == PlanStatus.TABLE_COLLISION
    unsafe = plan_swing(ARM, q0, act, PlannerConfig(safe=False))
    assert unsafe.safe is False
    assert not bool((unsafe.reason == PlanStatus.TABLE_COLLISION).any())
    assert not bool((unsafe.reason == PlanStatus.JOINT_LIMIT).any())
    rows = (refused & unsafe.feasible).nonzero().squeeze(-1)
    assert rows.numel() >= 10
    assert bool((unsafe.sigma[rows] == 1.0).all())
    torch.testing.assert_close(unsafe.t_hit[rows], act.time[rows], rtol=1e-12, atol=0.0)
    q = _dense(unsafe, rows)
    racket, _ = ARM.fk_world(q.reshape(-1, 6))
    # Hand check: the racket centre over the table footprint below the top plus its radius.
    excess = _excess_over_table(racket, ARM.racket_radius, ARM.racket_radius)
    assert int((excess.view(rows.numel(), -1).amin(-1) < 0).sum()) >= 1
