"""The safety supervisor's checks one by one, against hand-made poses and hand-computed
geometry, its latch, its timers and its verdict on plans."""

from __future__ import annotations

import json
import math

import pytest
import torch
from _fakes import Clock, RecordingDriver

from robot.config import SupervisorConfig
from robot.supervisor import Reason, SafetySupervisor
from ttrl.kinematics import Arm
from ttrl.numerics import reference_path
from ttrl.planning import HitAction, PlannerConfig, plan_swing

CFG = SupervisorConfig()


def _supervisor(arm: Arm, tmp_path=None, q0: torch.Tensor | None = None):
    clock = Clock()
    driver = RecordingDriver(clock, arm.home if q0 is None else q0)
    log = None if tmp_path is None else tmp_path / "stops.jsonl"
    sup = SafetySupervisor(arm, CFG, driver, clock, stop_log=log)
    assert sup.enable()
    return sup, driver, clock


def _walk(q_from: torch.Tensor, q_to: torch.Tensor, arm: Arm) -> torch.Tensor:
    """Commands from ``q_from`` to ``q_to`` at 90 % of the speed limits (200 Hz)."""
    vlim = arm.velocity_limits.double()
    steps = int(math.ceil(float(((q_to - q_from).abs() / (0.9 * vlim * CFG.period)).max())))
    s = torch.arange(1, steps + 1, dtype=torch.float64).unsqueeze(-1) / steps
    return q_from + s * (q_to - q_from)


def test_each_command_check_names_its_reason(arm: Arm) -> None:
    home = arm.home.double()
    zero = torch.zeros(6, dtype=torch.float64)
    lim = arm.position_limits.double()
    vlim = arm.velocity_limits.double()
    cases = []
    nan = home.clone()
    nan[2] = math.nan
    cases.append((nan, zero, Reason.NON_FINITE))
    cases.append((home, vlim * 1.01 * torch.eye(6, dtype=torch.float64)[3], Reason.VELOCITY_LIMIT))
    step = home.clone()
    step[0] += 1.2 * vlim[0] * CFG.period
    cases.append((step, zero, Reason.COMMAND_STEP))
    for q, qd, reason in cases:
        sup, driver, _ = _supervisor(arm)
        assert sup.send(q, qd) == 0
        assert not sup.armed and sup.latched.reason == reason.name
        assert driver.sent == [] and driver.calls[-1] == "estop"
    # A joint walked to its limit stops one margin (1 deg) short of it.
    target = home.clone()
    target[0] = lim[0, 1] + 0.01
    sup, driver, _ = _supervisor(arm)
    cmds = _walk(home, target, arm)
    n = sup.send(cmds, torch.zeros_like(cmds))
    assert sup.latched.reason == Reason.POSITION_LIMIT.name
    last = driver.sent[-1][0]
    assert float(last[0]) <= float(lim[0, 1]) - math.radians(CFG.position_margin_deg) + 1e-12
    assert n == len(driver.sent) < len(cmds)


def _table_pose(arm: Arm) -> torch.Tensor:
    """A pose inside the limits whose racket centre is over the table, 2 cm above its top
    (pytorch-kinematics, searched from a fixed seed)."""
    g = torch.Generator().manual_seed(0)
    lim = arm.position_limits.double()
    q = lim[:, 0] + torch.rand(20000, 6, generator=g, dtype=torch.float64) * (lim[:, 1] - lim[:, 0])
    with reference_path():
        p, _ = arm.fk_world(q)
    ok = (p[:, 0].abs() < 1.2) & (p[:, 1].abs() < 0.6) & ((p[:, 2] - 0.78).abs() < 0.01)
    assert bool(ok.any())
    return q[ok.nonzero()[0, 0]]


def test_the_racket_never_reaches_the_table(arm: Arm) -> None:
    sup, driver, _ = _supervisor(arm)
    q_table = _table_pose(arm)
    cmds = _walk(arm.home.double(), q_table, arm)
    n = sup.send(cmds, torch.zeros_like(cmds))
    assert n < len(cmds) and sup.latched is not None
    assert sup.latched.reason in (
        Reason.TABLE_CLEARANCE.name,
        Reason.FLOOR_CLEARANCE.name,
        Reason.BASE_CLEARANCE.name,
        Reason.WORKSPACE.name,
    )
    # Every command that passed keeps the racket centre >= the racket radius above the top
    # wherever it is over the (grown) table, by pytorch-kinematics.
    sent = torch.stack([q for q, _ in driver.sent])
    with reference_path():
        p, _ = arm.fk_world(sent)
    r = arm.racket_radius
    over = (p[:, 0].abs() <= 1.37 + r) & (p[:, 1].abs() <= 0.7625 + r)
    assert bool((p[over, 2] >= 0.76 + CFG.racket_table_clearance).all())


def test_latch_holds_until_rearmed_and_every_stop_is_logged(arm: Arm, tmp_path) -> None:
    sup, driver, clock = _supervisor(arm, tmp_path)
    home = arm.home.double()
    zero = torch.zeros(6, dtype=torch.float64)
    bad = home.clone()
    bad[1] += 0.5
    assert sup.send(bad, zero) == 0
    for _ in range(5):  # latched: legal commands, ticks and enable are all refused
        clock.t += CFG.period
        assert not sup.tick()
        assert sup.send(home, zero) == 0
        assert not sup.enable()
    assert driver.sent == []
    assert sup.rearm("operator") and sup.enable()
    assert sup.send(home, zero) == 1
    lines = [json.loads(s) for s in (tmp_path / "stops.jsonl").read_text().splitlines()]
    assert lines[0]["reason"] == "COMMAND_STEP" and lines[0]["latched"]
    assert "re-armed by operator" in lines[-1]["detail"]


def test_timers_stop_within_one_period(arm: Arm) -> None:
    period = CFG.period
    # Stale joint feedback.
    sup, driver, clock = _supervisor(arm)
    driver.answer = False
    t0 = clock.t
    while sup.tick():
        clock.t += period
        sup.read_feedback()
    assert sup.latched.reason == "STALE_FEEDBACK"
    assert t0 + CFG.feedback_timeout - 1e-9 < clock.t <= t0 + CFG.feedback_timeout + period
    # Stale vision, only during a stroke.
    sup, driver, clock = _supervisor(arm)
    sup.ball_sample(0.0)
    for _ in range(40):
        clock.t += period
        sup.read_feedback()
        assert sup.tick()  # no stroke: no vision needed
    sup.ball_sample(clock.t)
    sup.begin_stroke()
    t0 = clock.t
    while sup.tick():
        clock.t += period
        sup.read_feedback()
    assert sup.latched.reason == "STALE_VISION"
    assert t0 + CFG.vision_timeout - 1e-9 < clock.t <= t0 + CFG.vision_timeout + period
    # The control loop's heartbeat.
    sup, driver, clock = _supervisor(arm)
    clock.t += CFG.heartbeat_timeout + 0.001
    sup.read_feedback()
    assert not sup.tick() and sup.latched.reason == "HEARTBEAT"
    # The software e-stop: a flag, the stop at the next tick (the loop's own thread).
    sup, driver, clock = _supervisor(arm)
    sup.request_estop("key")
    assert "estop" not in driver.calls
    assert not sup.tick() and sup.latched.reason == "ESTOP" and driver.calls[-1] == "estop"


def test_tracking_error_stops_a_stuck_joint(arm: Arm) -> None:
    sup, driver, clock = _supervisor(arm)
    home = arm.home.double()
    target = home.clone()
    target[0] += 0.6
    cmds = _walk(home, target, arm)
    stuck = driver.q.clone()
    stopped_at = None
    for k, q in enumerate(cmds):
        clock.t += CFG.period
        sup.send(q, torch.zeros(6, dtype=torch.float64))
        driver.q = stuck  # joint 1 does not move
        sup.read_feedback()
        if not sup.tick():
            stopped_at = k
            break
    assert sup.latched.reason == "TRACKING_ERROR"
    # It stops in the period in which the error first exceeds the threshold.
    err = (cmds[:, 0] - stuck[0]).abs()
    first = int((err > math.radians(CFG.max_tracking_error_deg)).nonzero()[0, 0])
    assert stopped_at == first  # the read right after sending command `first`


def test_plans_are_checked_whole_and_refused_rows_never_run(arm: Arm) -> None:
    sup, driver, _ = _supervisor(arm)
    home = arm.home.double()
    act = HitAction(
        torch.tensor([[-1.05, 0.1, 1.05], [-1.05, 0.1, 0.80], [-1.05, 0.1, 1.05]]).double(),
        torch.tensor([[math.pi / 2, 0.0, math.pi / 2]] * 3).double(),
        torch.tensor([[1.5, 0.0, 0.0]] * 3).double(),
        torch.tensor([0.4, 0.4, 0.4]).double(),
    )
    q0 = home.expand(3, -1).clone()
    q0[2, 0] = math.nan  # unknown start
    plan = plan_swing(arm, q0, act)
    t, q, qd = plan.waypoints(rate=200.0)
    tol = math.radians(2.0)
    ok = sup.check_plan(plan, 0, (q[0], qd[0]), home, tol)
    assert ok.ok, ok
    low = sup.check_plan(plan, 1, (q[1], qd[1]), home, tol)
    assert not low.ok and low.reason == Reason.PLAN_INFEASIBLE and low.plan_reason == "TOO_LOW"
    nan = sup.check_plan(plan, 2, (q[2], qd[2]), home, tol)
    assert not nan.ok and nan.plan_reason == "NON_FINITE_INPUT"
    # A no-safety plan is refused even when feasible; a plan from elsewhere too.
    one = HitAction(act.pos[:1], act.rpy[:1], act.vel[:1], act.time[:1])
    unsafe = plan_swing(arm, q0[:1], one, PlannerConfig(safe=False))
    _, qu, qdu = unsafe.waypoints()
    assert sup.check_plan(unsafe, 0, (qu[0], qdu[0]), home, tol).reason == Reason.PLAN_UNSAFE
    away = home.clone()
    away[0] += 0.1
    assert sup.check_plan(plan, 0, (q[0], qd[0]), away, tol).reason == Reason.PLAN_START
    # Refusals do not latch and send nothing.
    assert sup.armed and driver.sent == []
    # One bad waypoint refuses the whole plan.
    q_bad = q[0].clone()
    q_bad[len(q_bad) // 2, 1] = 3.0
    bad = sup.check_plan(plan, 0, (q_bad, qd[0]), home, tol)
    assert not bad.ok and "waypoint" in bad.detail


def test_config_errors_name_the_key() -> None:
    with pytest.raises(ValueError, match="supervisor.vision_timeout"):
        SupervisorConfig(vision_timeout=0.0)
    with pytest.raises(ValueError, match="supervisor.vision_timout: unknown key"):
        SupervisorConfig.from_mapping({"vision_timout": 0.05})
