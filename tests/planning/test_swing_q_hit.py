"""plan_swing's ``q_hit``: a caller's IK solution of the hit pose replaces eq. (4)'s IK only
where the IK's own test accepts it (checked here against pytorch-kinematics FK); the plan is
then the one the planner's IK gives, and a wrong or missing solution changes nothing."""

from __future__ import annotations

import math

import pytest
import torch

from ttrl.frames import rpy_to_matrix
from ttrl.kinematics import Arm, reference_path
from ttrl.planning import HitAction, plan_swing

FIELDS = ("q_hit", "qd_hit", "coeffs", "phase_time", "sigma", "feasible", "reason")


@pytest.fixture(scope="module")
def arm() -> Arm:
    return Arm.default()


def _actions(n: int) -> HitAction:
    g = torch.Generator().manual_seed(3)
    u = torch.rand(n, 10, generator=g, dtype=torch.float64)
    pos = torch.stack([-1.25 + 0.4 * u[:, 0], -0.4 + 0.8 * u[:, 1], 0.97 + 0.3 * u[:, 2]], -1)
    rpy = math.pi / 2 * torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64) + 0.6 * (u[:, 3:6] - 0.5)
    vel = torch.stack([1.0 + u[:, 6], 0.4 * (u[:, 7] - 0.5), 0.4 * (u[:, 8] - 0.5)], -1)
    return HitAction(pos, rpy, vel, 0.3 + 0.3 * u[:, 9])


def _same(a, b) -> bool:
    return all(torch.equal(getattr(a, f), getattr(b, f)) for f in FIELDS)


def test_a_solution_gives_the_plan_of_the_planners_ik(arm: Arm) -> None:
    n = 24
    act, q0 = _actions(n), arm.home.expand(n, 6).clone()
    ref = plan_swing(arm, q0, act)
    assert int(ref.feasible.sum()) >= 10
    # The solutions: each row's own IK, one row at a time (another batch than the plan's).
    q_rows = torch.cat([arm.ik_world(act.pos[i : i + 1], act.rpy[i : i + 1], q0[i : i + 1])[0]
                        for i in range(n)])  # fmt: skip
    with reference_path():  # the solutions put the racket on the target (pytorch-kinematics)
        pos, rot = arm.fk_world(q_rows)
    ok = ref.feasible
    assert (pos[ok] - act.pos[ok]).norm(dim=-1).max() < 1e-4
    rot_err = torch.linalg.matrix_norm(rot[ok] - rpy_to_matrix(act.rpy[ok])).max()
    assert rot_err < 2e-3  # ~ the IK's 1e-3 rad
    given = plan_swing(arm, q0, act, q_hit=q_rows)
    torch.testing.assert_close(given.q_hit, ref.q_hit, rtol=0, atol=1e-9)
    assert torch.equal(given.feasible, ref.feasible) and torch.equal(given.reason, ref.reason)
    assert _same(plan_swing(arm, q0, act, q_hit=ref.q_hit), ref)  # its own solutions: exact


def test_a_wrong_or_missing_solution_changes_nothing(arm: Arm) -> None:
    n = 16
    act, q0 = _actions(n), arm.home.expand(n, 6).clone()
    ref = plan_swing(arm, q0, act)
    wrong = q0.clone()  # home: the racket is not at these hit poses
    assert _same(plan_swing(arm, q0, act, q_hit=wrong), ref)
    assert _same(plan_swing(arm, q0, act, q_hit=torch.full_like(q0, math.nan)), ref)
    mixed = torch.where(torch.arange(n).unsqueeze(-1) % 2 == 0, ref.q_hit, wrong)
    assert _same(plan_swing(arm, q0, act, q_hit=mixed), ref)


def test_bad_q_hit_shape_is_named(arm: Arm) -> None:
    act = _actions(2)
    with pytest.raises(ValueError, match="q_hit"):
        plan_swing(arm, arm.home.expand(2, 6).clone(), act, q_hit=torch.zeros(3, 6))
