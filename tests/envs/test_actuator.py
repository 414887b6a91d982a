"""The motor model (ttrl.envs.actuator): speed, acceleration and position limits hold on random
and adversarial commands, at every time; within the limits it is the closed-form lag; a far
command gives the hand-computed acceleration-limited ramp."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ttrl.envs.actuator import Motor
from ttrl.envs.config import ActuatorConfig, TrackingConfig
from ttrl.envs.tracking import ArmMotion, track
from ttrl.kinematics import Arm
from ttrl.numerics import reference_path

F64 = torch.float64
ARM = Arm.default()
# The paper arm's joint speed limits [deg/s] (IV-B), written out: the hand references below.
_VMAX_DEG = [180.0, 180.0, 220.0, 220.0, 200.0, 200.0]
H = 0.005  # the 200 Hz stream


def reference(q: torch.Tensor, qd: torch.Tensor, start: float = 0.0) -> ArmMotion:
    """A lag-free reference through waypoints ``q, qd [N, K + 1, 6]`` every 5 ms (cubic
    Hermite), at rest at ``q[:, 0]`` before and after (as ``track`` builds it)."""
    n, k1 = q.shape[:2]
    rest = q[:, 0]
    table = torch.cat([q, qd], -1)
    tail = torch.cat([rest, torch.zeros_like(rest)], -1).unsqueeze(1).expand(-1, 2, -1)
    table = torch.cat([table, tail], 1).contiguous()
    return ArmMotion(
        start=torch.full((n,), start, dtype=F64),
        h=H,
        table=table,
        lag=table.new_empty(n, 0, 6),
        linear=torch.zeros(n, dtype=torch.bool),
        tau=0.0,
        q_rest=rest,
        end=torch.full((n,), start + (k1 - 1) * H, dtype=F64),
        max_speed=qd.abs().amax(1),
        max_accel=torch.zeros(n, 6, dtype=F64),
    )


def motor(accel_time: float = 0.05, tau: float = 0.005, stop: bool = True) -> Motor:
    return Motor.from_config(ARM, ActuatorConfig(accel_time=accel_time, stop_at_limits=stop), tau)


def check_limits(m: Motor, ex: ArmMotion) -> None:
    """Speed, acceleration and position limits at the steps and on a dense grid between."""
    q, v = ex.waypoints, ex.waypoint_vel  # the executed states at the steps
    vmax, amax = m.velocity, m.accel
    assert bool((v.abs() <= vmax * (1 + 1e-12) + 1e-12).all()), "speed limit"
    dv = (v[:, 1:] - v[:, :-1]).abs() / m.dt
    assert bool((dv <= amax * (1 + 1e-9) + 1e-9).all()), "acceleration limit"
    tol = 1e-12
    assert bool((q >= m.lower - tol).all() and (q <= m.upper + tol).all()), "position limit"
    # Between the steps: 7 samples per step of the interpolated motion.
    n = ex.batch_size
    t_end = float(ex.end.max())
    ts = ex.start.unsqueeze(-1) + torch.linspace(0.0, t_end, 7 * int(t_end / m.dt) + 1, dtype=F64)
    qs, qds = ex.state(ts.expand(n, -1))
    assert bool((qds.abs() <= vmax * (1 + 1e-9) + 1e-9).all())
    assert bool((qs >= m.lower - 1e-9).all() and (qs <= m.upper + 1e-9).all())


KINDS = ("random_walk", "square", "sine", "far", "beyond_limits")


def adversarial(kind: str, amp: float, freq: float, seed: int, n: int = 3, k: int = 160):
    """Waypoints of an adversarial command from the home pose: ``(q, qd)``."""
    g = torch.Generator().manual_seed(seed)
    home = ARM.home.to(F64)
    t = torch.arange(k + 1, dtype=F64) * H
    dirs = torch.randn(n, 1, 6, generator=g, dtype=F64).sign()
    if kind == "random_walk":
        steps = (torch.rand(n, k, 6, generator=g, dtype=F64) * 2 - 1) * amp * H * 20
        dq = torch.cat([torch.zeros(n, 1, 6, dtype=F64), steps.cumsum(1)], 1)
    elif kind == "square":
        dq = amp * dirs * torch.sign(torch.sin(2 * math.pi * freq * t)).view(1, -1, 1)
    elif kind == "sine":
        dq = amp * dirs * torch.sin(2 * math.pi * freq * t).view(1, -1, 1)
    elif kind == "far":
        dq = amp * 10 * dirs * (t > 0).to(F64).view(1, -1, 1)
    else:  # a command past every joint's limit, held
        lim = ARM.position_limits.to(F64)
        target = torch.where(dirs > 0, lim[:, 1] + 1.0, lim[:, 0] - 1.0)
        dq = (target - home) * (t > 0).to(F64).view(1, -1, 1)
    q = home + dq
    q[:, 0] = home
    qd = torch.zeros_like(q)
    qd[:, 1:-1] = (q[:, 2:] - q[:, :-2]) / (2 * H)
    q[:, -1] = home  # back at rest at the end
    return q, qd


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    kind=st.sampled_from(KINDS),
    amp=st.floats(0.05, 3.0),
    freq=st.floats(0.5, 40.0),
    seed=st.integers(0, 2**16),
    accel_time=st.sampled_from([0.005, 0.025, 0.05, 0.2]),
    # or measured per-joint limits (robot.acceleration_limits_deg_s2): each joint from the
    # fastest the 400 Hz step resolves (full speed in 2 steps) down to 1/40 of it (0.2 s)
    per_joint=st.one_of(st.none(), st.lists(st.floats(0.025, 1.0), min_size=6, max_size=6)),
    kernels=st.booleans(),
)
def test_limits_hold_on_adversarial_commands(
    kind, amp, freq, seed, accel_time, per_joint, kernels
) -> None:
    q, qd = adversarial(kind, amp, freq, seed)
    m = motor(accel_time)
    if per_joint is not None:
        limits = [f * v * 200.0 for f, v in zip(per_joint, _VMAX_DEG, strict=True)]
        m = Motor.from_config(_arm(limits), ActuatorConfig(), 0.005)
    if kernels:
        ex = m.execute(reference(q, qd))
    else:
        with reference_path():
            ex = m.execute(reference(q, qd))
    check_limits(m, ex)


def test_kernel_and_torch_ops_agree() -> None:
    """The CPU kernel is the torch ops' formulas: the same motion to round-off (the kernel
    takes the reference at the step's offset in its waypoint interval, the torch path from
    the absolute time; off the position limits, where the brake's dither amplifies
    round-off: tested for the limits alone above), the same bounds."""
    q, qd = adversarial("random_walk", 2.0, 1.0, 7, n=4)
    m = motor(0.025, stop=False)
    a = m.execute(reference(q, qd), until=0.9)
    with reference_path():
        b = m.execute(reference(q, qd), until=0.9)
    torch.testing.assert_close(a.table, b.table, atol=1e-9, rtol=0)
    for name in ("end", "max_speed", "max_accel", "planned_speed", "planned_accel"):
        torch.testing.assert_close(getattr(a, name), getattr(b, name), atol=1e-7, rtol=0)


def test_far_command_is_the_acceleration_limited_ramp() -> None:
    """From rest towards a far target: v(t) = min(A t, V) exactly (hand formula), until the
    lag's command drops below V."""
    q, qd = adversarial("far", 3.0, 1.0, 3, n=2)
    m = motor(0.05, stop=False)
    ex = m.execute(reference(q, qd), until=0.2)
    v = ex.waypoint_vel
    sign = (q[:, 1] - q[:, 0]).sign()  # [N, 6]
    t = torch.arange(v.shape[1], dtype=F64) * m.dt
    expected = torch.minimum(m.accel * t.view(1, -1, 1), m.velocity) * sign.unsqueeze(1)
    # The ramp and the cruise of the first 0.12 s (joints travel < 0.4 rad of the 30 rad).
    upto = int(0.12 / m.dt)
    torch.testing.assert_close(v[:, :upto], expected[:, :upto], atol=1e-9, rtol=0)


def test_position_limit_stops_the_joint() -> None:
    q, qd = adversarial("beyond_limits", 1.0, 1.0, 11, n=4, k=400)
    m = motor(0.05)
    ex = m.execute(reference(q, qd), until=1.9)
    q_ex = ex.waypoints
    past = (q[:, 200] > m.upper) | (q[:, 200] < m.lower)  # commanded beyond the limit
    assert bool(past.all())
    at = torch.where(q[:, 200] > m.upper, m.upper, m.lower).expand_as(q_ex[:, 0])
    # At rest on the limit by 1 s (the joints need < 0.9 s to get there at full speed).
    i = int(1.0 / m.dt)
    dither = float(m.accel.max()) * m.dt**2  # the discrete brake's limit cycle
    torch.testing.assert_close(q_ex[:, i], at, atol=dither, rtol=0)
    check_limits(m, ex)


def test_within_limits_it_is_the_closed_form_lag() -> None:
    """A slow swing (well inside every limit) executes as the exact first-order lag of
    ``tracking`` (tested against scipy there), to the trapezoidal rule's error."""
    k = 160
    t = torch.arange(k + 1, dtype=F64) * H
    s = t / t[-1]
    shape = (0.5 - 0.5 * torch.cos(2 * math.pi * s)).view(1, -1, 1)  # out and back, 0.8 s
    dshape = (math.pi * torch.sin(2 * math.pi * s)).view(1, -1, 1) / float(t[-1])
    amp = torch.tensor([0.3, -0.2, 0.25, 0.4, -0.3, 0.5], dtype=F64)
    q = ARM.home.to(F64) + amp * shape
    qd = amp * dshape
    m = motor(0.05)
    _, qd_ref = reference(q, qd).state(torch.linspace(0, 0.8, 801, dtype=F64).unsqueeze(0))
    assert float((qd_ref.abs() / m.velocity).max()) < 0.7  # well inside the limits
    ex = m.execute(reference(q, qd), until=1.0)
    # The closed form of the same lag on the same reference.
    lag = reference(q, qd)
    cfg = TrackingConfig(time_constant=m.tau)
    ts = torch.linspace(0.0, 0.95, 400, dtype=F64).unsqueeze(0)
    q_ex, _ = ex.state(ts)
    # The lag tau qd = r - q integrated by scipy (independent of the motor's step rule).
    from scipy.integrate import solve_ivp

    def rhs(tt, y):
        r, _ = lag.state(torch.tensor([[tt]], dtype=F64))
        return ((r[0, 0].numpy() - y) / cfg.time_constant).tolist()

    sol = solve_ivp(rhs, (0.0, 0.95), ARM.home.numpy(), t_eval=ts[0].numpy(), rtol=1e-10,
                    atol=1e-12, max_step=H / 4)  # fmt: skip
    ref = torch.from_numpy(sol.y.T).unsqueeze(0)
    assert float((q_ex - ref).abs().max()) < 2e-5


@pytest.mark.parametrize("accel_time", [0.05])
def test_track_passes_plans_through_the_motor(accel_time) -> None:
    """``track(..., motor=)`` on a real no-safety plan: the speed limit holds although the
    plan exceeds it."""
    from ttrl.planning import HitAction, PlannerConfig, plan_swing

    q0 = ARM.home.to(F64).unsqueeze(0).repeat(4, 1)
    act = HitAction(
        pos=torch.tensor([[-1.0, 0.2, 1.05]] * 4, dtype=F64),
        rpy=torch.tensor([[1.5708, 0.0, 1.5708]] * 4, dtype=F64),
        vel=torch.tensor([[3.0, 0.0, 1.0], [4.0, 1.0, 1.0], [5.0, 0.0, 2.0], [2.0, 0.0, 0.0]],
                         dtype=F64),
        time=torch.tensor([0.15, 0.2, 0.25, 0.3], dtype=F64),
    )  # fmt: skip
    plan = plan_swing(ARM, q0, act, PlannerConfig(safe=False))
    assert bool(plan.feasible.any())
    _, qd, _ = plan.sample(torch.linspace(0, 0.6, 121, dtype=F64))
    assert bool(((qd.abs() / ARM.velocity_limits).amax() > 1.0).item())  # beyond the motors
    m = motor(accel_time)
    ex = track(plan, torch.zeros(4, dtype=F64), TrackingConfig(), until=1.2, motor=m)
    check_limits(m, ex)


def test_derated_motors_ramp_to_the_scaled_limit() -> None:
    """actuator.velocity_scale = 0.6 (conf/env/perturbed.yaml's derating): from rest towards
    a far target the joints follow v(t) = min(0.6 A t, 0.6 V), V and A = V / accel_time
    the robot's rated values (hand formula), and never exceed 0.6 V."""
    q, qd = adversarial("far", 3.0, 1.0, 3, n=2)
    cfg = ActuatorConfig(accel_time=0.05, stop_at_limits=False, velocity_scale=0.6)
    m = Motor.from_config(ARM, cfg, 0.005)
    rated = ARM.velocity_limits.to(F64)
    ex = m.execute(reference(q, qd), until=0.2)
    v = ex.waypoint_vel
    sign = (q[:, 1] - q[:, 0]).sign()
    t = torch.arange(v.shape[1], dtype=F64) * m.dt
    expected = torch.minimum(0.6 * rated / 0.05 * t.view(1, -1, 1), 0.6 * rated)
    upto = int(0.12 / m.dt)
    torch.testing.assert_close(
        v[:, :upto], (expected * sign.unsqueeze(1))[:, :upto], atol=1e-9, rtol=0
    )
    assert bool((v.abs() <= 0.6 * rated * (1 + 1e-12)).all())
    with pytest.raises(ValueError, match="actuator.velocity_scale"):
        ActuatorConfig(velocity_scale=0.0)


# Per-joint acceleration limits as a motor datasheet would give them [deg/s^2]: each joint
# another time to full speed (V_i / A_i: 180 / 2000 = 90 ms, ..., 200 / 10000 = 20 ms).
_ACCEL_DEG = [2000.0, 3000.0, 4400.0, 5500.0, 8000.0, 10000.0]


def _arm(accel_deg: list[float], velocity_scale: float = 1.0) -> Arm:
    """The paper's arm with known acceleration limits (robot.acceleration_limits_deg_s2)."""
    return Arm.from_config(
        {"acceleration_limits_deg_s2": accel_deg, "velocity_scale": velocity_scale}
    )


def test_known_accel_limits_give_each_joint_its_own_ramp() -> None:
    """An arm's robot.acceleration_limits_deg_s2 replace V_i / accel_time: from rest towards
    a far target each joint follows v(t) = min(s A_i t, s V_i) with A_i the given limits in
    rad/s^2 and s the product of robot.velocity_scale and actuator.velocity_scale (hand
    formula: the same time to full speed), whatever accel_time says."""
    q, qd = adversarial("far", 3.0, 1.0, 5, n=2)
    for robot_scale, motor_scale in ((1.0, 1.0), (1.0, 0.8), (0.7, 1.0), (0.7, 0.8)):
        cfg = ActuatorConfig(accel_time=0.2, stop_at_limits=False, velocity_scale=motor_scale)
        m = Motor.from_config(_arm(_ACCEL_DEG, robot_scale), cfg, 0.005)
        s = robot_scale * motor_scale
        amax = torch.tensor([math.radians(a) for a in _ACCEL_DEG], dtype=F64) * s
        vmax = torch.tensor([math.radians(v) for v in _VMAX_DEG], dtype=F64) * s
        torch.testing.assert_close(m.accel, amax, atol=1e-12, rtol=0)
        v = m.execute(reference(q, qd), until=0.2).waypoint_vel
        sign = (q[:, 1] - q[:, 0]).sign()
        t = torch.arange(v.shape[1], dtype=F64) * m.dt
        expected = torch.minimum(amax * t.view(1, -1, 1), vmax) * sign.unsqueeze(1)
        upto = int(0.12 / m.dt)
        torch.testing.assert_close(v[:, :upto], expected[:, :upto], atol=1e-9, rtol=0)


@pytest.mark.parametrize(
    ("limits", "match"),
    [
        ("fast", "list"),
        (5000.0, "list"),
        ([2000.0, 3000.0, 4400.0, 5500.0, 8000.0], "must have 6 entries"),
        ([2000.0, 0.0, 4400.0, 5500.0, 8000.0, 1e4], "must be positive"),
        ([2000.0, -1.0, 4400.0, 5500.0, 8000.0, 1e4], "must be positive"),
        ([2000.0, 3000.0, float("nan"), 5500.0, 8000.0, 1e4], "must be finite"),
        ([2000.0, 3000.0, 4400.0, "x", 8000.0, 1e4], r"\[3\].*could not be converted"),
    ],
)
def test_bad_accel_limits_are_refused_by_name(limits, match) -> None:
    with pytest.raises(ValueError, match="acceleration_limits_deg_s2") as err:
        _arm(limits)
    assert err.match(match)


def test_accel_limits_beyond_the_motor_step_are_refused() -> None:
    """A joint reaching full speed within two 400 Hz steps is not resolved by the motor
    model: refused by name when the world is built."""
    with pytest.raises(ValueError, match="robot.acceleration_limits_deg_s2.*two steps"):
        Motor.from_config(
            _arm([2000.0, 3000.0, 4400.0, 5500.0, 8000.0, 1e6]), ActuatorConfig(), 0.005
        )


def test_env_motors_follow_the_arm_accel_limits() -> None:
    """The env's motors (both backends execute through them) take the arm's limits."""
    from ttrl.envs import TableTennisEnv

    env = TableTennisEnv(batch_size=1, seed=0, arm=_arm(_ACCEL_DEG))
    expected = torch.tensor([math.radians(a) for a in _ACCEL_DEG], dtype=F64)
    torch.testing.assert_close(env.motor.accel, expected, atol=1e-12, rtol=0)
