"""plan_swing: Table I boundary conditions, eq. (5) vs scipy, exact time scaling, refusals.

References are independent of the planner: Table I itself, scipy.optimize.lsq_linear,
dense 1 kHz (and finer) sampling, and pytorch-kinematics FK for racket positions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.optimize import lsq_linear

from ttrl.frames import Table
from ttrl.kinematics import Arm
from ttrl.planning import HitAction, PlannerConfig, PlanStatus, plan_swing

TABLE = Table()


@pytest.fixture(scope="module")
def arm() -> Arm:
    return Arm.default()


def _hit_actions(n: int, seed: int = 0, speed: float = 1.5) -> HitAction:
    """Hitting actions over the robot's half, racket facing the opponent (+x), as agents give."""
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(n, 10, generator=g, dtype=torch.float64)
    pos = torch.stack([-1.30 + 0.45 * u[:, 0], -0.45 + 0.9 * u[:, 1], 0.95 + 0.35 * u[:, 2]], -1)
    # Racket normal near +x with its y axis up: rpy (90, 0, 90) deg; perturbed by +-25 deg.
    natural = math.pi / 2 * torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64)
    rpy = natural + 0.88 * (u[:, 3:6] - 0.5)
    vel = torch.stack([speed * (0.5 + u[:, 6]), 0.6 * (u[:, 7] - 0.5), 0.6 * (u[:, 8] - 0.5)], -1)
    time = 0.25 + 0.35 * u[:, 9]
    return HitAction(pos, rpy, vel, time)


def _q_init(arm: Arm, n: int) -> torch.Tensor:
    return arm.home.unsqueeze(0).expand(n, -1).clone()


def test_table_one_boundary_conditions(arm: Arm, backend: str) -> None:
    n = 64
    act = _hit_actions(n, seed=1)
    q0 = _q_init(arm, n)
    plan = plan_swing(arm, q0, act)
    ok = plan.feasible
    assert int(ok.sum()) >= 20, plan.reason_names()
    th = plan.t_hit
    zero = torch.zeros(n, dtype=torch.float64)
    for k, (t, q_ref, qd_ref) in enumerate(
        [
            (zero, plan.q_init, torch.zeros_like(q0)),
            (th, plan.q_hit, plan.qd_hit / plan.sigma.unsqueeze(-1)),
            (2 * th, plan.q_init, torch.zeros_like(q0)),
        ]
    ):
        # Evaluate each phase at its own end (phase 0 at t_hit approached from below).
        tt = t.unsqueeze(-1) - (1e-15 if k == 1 else 0.0)
        q, qd, qdd = plan.sample(tt)
        np.testing.assert_allclose(q[ok, 0], q_ref[ok], atol=1e-9)
        np.testing.assert_allclose(qd[ok, 0], qd_ref[ok], atol=1e-9)
        np.testing.assert_allclose(qdd[ok, 0], 0.0, atol=1e-7 * max(1.0, float(plan.sigma.max())))
    # The backward phase starts where the forward one ends, with the same velocity.
    q_a, qd_a, _ = plan.sample(th.unsqueeze(-1) + 1e-12)
    # Fewer derivatives give the same leading values.
    q_b, qd_b = plan.sample(th.unsqueeze(-1) + 1e-12, derivatives=1)
    (q_c,) = plan.sample(th.unsqueeze(-1) + 1e-12, derivatives=0)
    assert torch.equal(q_b, q_a) and torch.equal(qd_b, qd_a) and torch.equal(q_c, q_a)
    with pytest.raises(ValueError, match="derivatives"):
        plan.sample(th.unsqueeze(-1), derivatives=3)
    # A selection of rows samples like those rows of the whole plan.
    rows = torch.tensor([1, 0])
    for a, b in zip(
        plan.select(rows).sample(t_grid := torch.linspace(0, 1.5, 31)),
        plan.sample(t_grid),
        strict=True,
    ):
        torch.testing.assert_close(a, b[rows], atol=0, rtol=0)
    np.testing.assert_allclose(q_a[ok, 0], plan.q_hit[ok], atol=1e-9)
    np.testing.assert_allclose(qd_a[ok, 0], (plan.qd_hit / plan.sigma.unsqueeze(-1))[ok], atol=1e-8)
    # The hit pose is the requested one (eq. 4) to the IK tolerance.
    p, r = arm.fk_world(plan.q_hit[ok])
    np.testing.assert_allclose(p, act.pos[ok], atol=2e-4)
    rot_err = torch.linalg.matrix_norm(r - _rot(act.rpy[ok]))
    assert float(rot_err.max()) < 3e-3


def _rot(rpy: torch.Tensor) -> torch.Tensor:
    """R = Rz(y) Ry(p) Rx(r), written out independently of ttrl.frames."""
    r, p, y = rpy.unbind(-1)
    cr, sr, cp, sp, cy, sy = r.cos(), r.sin(), p.cos(), p.sin(), y.cos(), y.sin()
    return torch.stack(
        [
            torch.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            torch.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            torch.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )


def test_hit_velocity_matches_scipy_lsq_linear(arm: Arm, backend: str) -> None:
    n = 40
    act = _hit_actions(n, seed=2, speed=3.0)
    plan = plan_swing(arm, _q_init(arm, n), act)
    cfg = PlannerConfig()
    w = np.asarray(cfg.weights)
    vlim = arm.velocity_limits.numpy()
    jac = arm.jacobian(plan.q_hit).numpy()
    rot_wb = arm.base_pose[1].numpy()
    checked = 0
    for i in np.flatnonzero(plan.feasible.numpy()):
        target = np.concatenate([rot_wb.T @ act.vel[i].numpy(), np.zeros(3)])
        ref = lsq_linear(
            w[:, None] * jac[i], w * target, bounds=(-vlim, vlim), method="bvls", tol=1e-14
        )
        cost = 0.5 * np.sum((w * (jac[i] @ plan.qd_hit[i].numpy() - target)) ** 2)
        assert cost <= ref.cost + 1e-9 * max(1.0, ref.cost)
        np.testing.assert_allclose(plan.qd_hit[i].numpy(), ref.x, atol=1e-6)
        checked += 1
    assert checked >= n // 3


def test_sigma_is_the_exact_speed_maximum(arm: Arm) -> None:
    n = 48
    act = _hit_actions(n, seed=3, speed=4.0)  # fast swings: many need scaling
    act.time[:] = 0.12 + 0.2 * torch.rand(
        n, generator=torch.Generator().manual_seed(9), dtype=torch.float64
    )
    plan = plan_swing(arm, _q_init(arm, n), act)
    ok = plan.feasible
    assert int(ok.sum()) >= 10, plan.reason_names()
    assert bool((plan.sigma[ok] > 1.0).any())
    vlim = arm.velocity_limits
    # Each row on its own grid of 20001 points over its whole duration.
    t = torch.linspace(0, 1, 20001, dtype=torch.float64) * plan.duration.unsqueeze(-1)
    _, qd_all, _ = plan.sample(t)
    for i in ok.nonzero().squeeze(-1).tolist():
        ratio = float((qd_all[i].abs() / vlim).max())
        assert ratio <= 1.0 + 1e-9
        if plan.sigma[i] > 1.0:  # scaled exactly onto the limit: the grid comes within 1e-4
            assert ratio >= 1.0 - 1e-4
        # Unscaled speed: sigma * scaled speed; t_hit = sigma * T_h.
        np.testing.assert_allclose(
            float(plan.t_hit[i]), float(plan.sigma[i] * act.time[i]), rtol=1e-12
        )


def test_sigma_is_the_exact_speed_or_acceleration_maximum() -> None:
    """With the motors' acceleration limits known (robot.acceleration_limits_deg_s2; 300 ms
    to full speed, slower than the safe swings' needs), sigma scales each plan exactly onto
    its first limit, speed or acceleration: on a dense grid every row stays within both and
    touches one (within the grid's 1e-4), and some rows are set by their accelerations."""
    vel_deg = (180.0, 180.0, 220.0, 220.0, 200.0, 200.0)
    arm = Arm.from_config({"acceleration_limits_deg_s2": [v / 0.3 for v in vel_deg]})
    vlim = torch.tensor([math.radians(v) for v in vel_deg], dtype=torch.float64)
    alim = vlim / 0.3
    n = 48
    act = _hit_actions(n, seed=3, speed=2.0)
    plan = plan_swing(arm, _q_init(arm, n), act)
    ok = plan.feasible
    assert int(ok.sum()) >= 10, plan.reason_names()
    t = torch.linspace(0, 1, 20001, dtype=torch.float64) * plan.duration.unsqueeze(-1)
    _, qd_all, qdd_all = plan.sample(t)
    by_accel = 0
    for i in ok.nonzero().squeeze(-1).tolist():
        speed = float((qd_all[i].abs() / vlim).max())
        accel = float((qdd_all[i].abs() / alim).max())
        assert speed <= 1.0 + 1e-9 and accel <= 1.0 + 1e-9
        if plan.sigma[i] > 1.0:
            assert max(speed, accel) >= 1.0 - 1e-4
            by_accel += int(accel >= 1.0 - 1e-4 and speed < 1.0 - 1e-3)
    assert by_accel >= 5


def test_no_safety_mode_skips_checks_and_scaling(arm: Arm) -> None:
    n = 32
    act = _hit_actions(n, seed=4, speed=4.0)
    act.time[:] = 0.15
    act.pos[:, 2] = TABLE.height + 0.12  # below the 15 cm threshold
    safe = plan_swing(arm, _q_init(arm, n), act)
    assert bool((safe.reason == PlanStatus.TOO_LOW).all())
    unsafe = plan_swing(arm, _q_init(arm, n), act, PlannerConfig(safe=False))
    assert unsafe.safe is False
    assert not bool((unsafe.reason == PlanStatus.TOO_LOW).any())
    assert bool((unsafe.sigma == 1.0).all())
    assert bool(unsafe.feasible.any())
    np.testing.assert_allclose(unsafe.t_hit[unsafe.feasible], 0.15, rtol=1e-12)


@pytest.mark.parametrize(
    ("edit", "code"),
    [
        (lambda a: a.pos.__setitem__((0, 0), float("nan")), PlanStatus.NON_FINITE_INPUT),
        (lambda a: a.vel.__setitem__((0, 1), float("inf")), PlanStatus.NON_FINITE_INPUT),
        (lambda a: a.time.__setitem__(0, 0.0), PlanStatus.BAD_HIT_TIME),
        (lambda a: a.time.__setitem__(0, -1.0), PlanStatus.BAD_HIT_TIME),
        (lambda a: a.pos.__setitem__((0, 2), TABLE.height + 0.149), PlanStatus.TOO_LOW),
        # 0.96 m straight ahead of the base origin, at a legal height.
        (
            lambda a: a.pos[0].copy_(torch.tensor([-1.60 + 0.96, 0.0, 0.76 + 0.2])),
            PlanStatus.OUT_OF_REACH,
        ),
    ],
)
def test_refused_rows_have_their_reason_and_do_not_move(arm: Arm, edit, code) -> None:
    act = _hit_actions(4, seed=5)
    edit(act)
    q0 = _q_init(arm, 4)
    plan = plan_swing(arm, q0, act)
    assert int(plan.reason[0]) == int(code)
    assert not bool(plan.feasible[0])
    t = torch.linspace(-0.1, 2.0, 500, dtype=torch.float64)
    q, qd, qdd = plan.sample(t)
    assert torch.equal(q[0], q0[0].expand(500, -1))
    assert bool((qd[0] == 0).all()) and bool((qdd[0] == 0).all())
    # The other rows are planned as if alone.
    alone = plan_swing(arm, q0[1:], HitAction(act.pos[1:], act.rpy[1:], act.vel[1:], act.time[1:]))
    assert torch.equal(alone.feasible, plan.feasible[1:])
    np.testing.assert_allclose(alone.q_hit, plan.q_hit[1:], atol=1e-12)


def test_invalid_q_init_and_unreachable_pose(arm: Arm) -> None:
    act = _hit_actions(3, seed=6)
    q0 = _q_init(arm, 3)
    q0[0, 1] = 3.0  # beyond the shoulder limit
    act.pos[1] = torch.tensor([0.5, 0.0, 1.2], dtype=torch.float64)  # 2.1 m away
    plan = plan_swing(arm, q0, act, PlannerConfig(safe=False))
    assert int(plan.reason[0]) == PlanStatus.INVALID_Q_INIT
    assert int(plan.reason[1]) == PlanStatus.IK_FAILED
    # An infeasible row with an invalid q_init still reports the start it was given.
    assert torch.equal(plan.q_init[0], q0[0])
    # One with a NaN in it reports NaN, the whole row, never another pose such as home
    # (documented in SwingPlan): a consumer cannot hold a made-up start.
    q0[2, 3] = float("nan")
    plan = plan_swing(arm, q0, act)
    assert int(plan.reason[2]) == PlanStatus.NON_FINITE_INPUT
    assert bool(plan.q_init[2].isnan().all()) and bool(plan.q_hit[2].isnan().all())
    q, qd, _ = plan.sample(torch.tensor([0.0, 0.1, 5.0], dtype=torch.float64))
    assert bool(q[2].isnan().all())
    # The other rows are untouched by it.
    assert bool(q[:2].isfinite().all()) and torch.equal(plan.q_init[0], q0[0])


def test_table_clearance_refuses_a_racket_low_over_the_table(arm: Arm) -> None:
    n = 16
    act = _hit_actions(n, seed=7)
    act.pos[:, 0] = -1.0  # over the table
    act.pos[:, 2] = TABLE.height + 0.2
    ok = plan_swing(arm, _q_init(arm, n), act)
    assert bool(ok.feasible.any())
    strict = plan_swing(arm, _q_init(arm, n), act, PlannerConfig(table_clearance=0.25))
    assert bool((strict.reason[ok.feasible] == PlanStatus.TABLE_COLLISION).all())


def test_waypoints_are_the_sampled_plan_at_200_hz(arm: Arm) -> None:
    act = _hit_actions(5, seed=8)
    plan = plan_swing(arm, _q_init(arm, 5), act)
    t, q, qd = plan.waypoints(rate=200.0)
    np.testing.assert_allclose(np.diff(t.numpy()), 0.005, atol=1e-12)
    assert float(t[-1]) >= float(plan.duration.max()) - 1e-12
    q_ref, qd_ref, _ = plan.sample(t)
    assert torch.equal(q, q_ref) and torch.equal(qd, qd_ref)
    # Each row ends at rest at its start.
    np.testing.assert_allclose(q[:, -1], plan.q_init, atol=1e-9)


def test_wrong_shapes_and_types_raise(arm: Arm) -> None:
    act = _hit_actions(2)
    with pytest.raises(ValueError, match="q_init"):
        plan_swing(arm, torch.zeros(3, 6, dtype=torch.float64), act)
    with pytest.raises(ValueError, match="q_init"):
        plan_swing(arm, torch.zeros(2, 6, dtype=torch.long), act)
    with pytest.raises(ValueError, match="action"):
        plan_swing(arm, _q_init(arm, 2), act.to_tensor())
    with pytest.raises(ValueError, match="HitAction.pos"):
        HitAction(torch.zeros(2, 2), torch.zeros(2, 3), torch.zeros(2, 3), torch.ones(2))
    with pytest.raises(ValueError, match="HitAction.time"):
        HitAction(torch.zeros(2, 3), torch.zeros(2, 3), torch.zeros(2, 3), torch.ones(2, 1))
    with pytest.raises(ValueError, match="action"):
        HitAction.from_tensor(torch.zeros(2, 9))
    with pytest.raises(ValueError, match="arm"):
        plan_swing("arm", _q_init(arm, 2), act)  # type: ignore[arg-type]
    for name, value in (("ik_restart_iters", -1), ("ik_retries", 2.5), ("ik_max_iters", True)):
        with pytest.raises(ValueError, match=name):
            PlannerConfig(**{name: value})


def test_action_tensor_round_trip() -> None:
    a = torch.randn(7, 10, dtype=torch.float64)
    act = HitAction.from_tensor(a)
    assert torch.equal(act.to_tensor(), a)
    assert torch.equal(act.time, a[:, 9]) and torch.equal(act.rpy, a[:, 3:6])


def test_float32_actions_plan_like_float64(arm: Arm) -> None:
    act = _hit_actions(8, seed=10)
    p64 = plan_swing(arm, _q_init(arm, 8), act)
    act32 = HitAction(*(x.float() for x in (act.pos, act.rpy, act.vel, act.time)))
    p32 = plan_swing(arm, _q_init(arm, 8).float(), act32)
    assert p32.q_hit.dtype == torch.float64
    assert torch.equal(p32.feasible, p64.feasible)
    np.testing.assert_allclose(p32.q_hit, p64.q_hit, atol=1e-3)


def test_backends_plan_alike_and_plans_hold_normal_tensors(
    arm: Arm, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The numpy path (IK, eq. 5) and the torch path give the same plans on the same inputs;
    every safety check runs in torch on either path's q_hit / qd_hit."""
    from ttrl.numerics import xp as array_ops

    act = _hit_actions(48, seed=11, speed=3.0)
    act.pos[3] = torch.tensor([-0.2, 0.0, 1.0], dtype=torch.float64)  # out of reach
    act.time[4] = float("nan")
    plans = {}
    for name, limit in (("torch", -1), ("numpy", 10**9)):
        monkeypatch.setattr(array_ops, "NUMPY_MAX_BATCH", limit)
        plans[name] = plan_swing(arm, _q_init(arm, 48), act)
    a, b = plans["torch"], plans["numpy"]
    assert torch.equal(a.reason, b.reason) and int(a.feasible.sum()) >= 24
    for f in ("q_hit", "qd_hit", "coeffs", "phase_time", "sigma"):
        torch.testing.assert_close(getattr(b, f), getattr(a, f), atol=1e-9, rtol=1e-9)
    # Planned in inference mode, returned as normal tensors: usable under autograd.
    for f in ("q_init", "q_hit", "qd_hit", "coeffs", "phase_time", "sigma", "feasible", "reason"):
        assert not getattr(b, f).is_inference(), f
    scale = torch.ones((), dtype=torch.float64, requires_grad=True)
    (b.coeffs * scale).sum().backward()
    b.q_hit.add_(0.0)  # in-place use outside inference mode
