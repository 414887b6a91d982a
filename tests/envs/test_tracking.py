"""The arm's tracking model against plan.sample and a scipy solution of tau qd = r - q."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline

from ttrl.envs.config import TrackingConfig
from ttrl.envs.tracking import track
from ttrl.frames import matrix_to_rpy
from ttrl.kinematics import Arm
from ttrl.planning import HitAction, plan_swing


@pytest.fixture(scope="module")
def plan():
    arm = Arm.default()
    q0 = arm.home.unsqueeze(0).expand(2, -1).clone()
    p, r = arm.fk_world(q0)
    offset = torch.tensor([[0.10, 0.05, 0.05], [0.05, -0.10, 0.02]], dtype=torch.float64)
    action = HitAction(
        p + offset,
        matrix_to_rpy(r),
        torch.tensor([[1.0, 0.0, 0.2], [0.5, 0.3, 0.0]], dtype=torch.float64),
        torch.tensor([0.4, 0.5], dtype=torch.float64),
    )
    pl = plan_swing(arm, q0, action)
    assert bool(pl.feasible.all()), pl.reason_names()
    return pl


def test_exact_tracking_reproduces_the_plan(plan) -> None:
    start = torch.tensor([0.2, 0.3], dtype=torch.float64)
    m = track(plan, start, TrackingConfig(time_constant=0.0))
    t = torch.linspace(0.0, float(plan.duration.max()), 301, dtype=torch.float64)
    q, qd = m.state(start.unsqueeze(-1) + t)
    q_ref, qd_ref, _ = plan.sample(t)
    # Waypoints are exact; in between, cubic Hermite interpolation of a quintic (5 ms).
    assert torch.allclose(q, q_ref, atol=2e-5)
    assert torch.allclose(qd, qd_ref, atol=5e-3)
    knots = torch.arange(0, 100, dtype=torch.float64) / 200.0
    qk, _ = m.state(start.unsqueeze(-1) + knots)
    assert torch.allclose(qk, plan.sample(knots)[0], atol=1e-12)
    # Before the start and after the end the arm rests at q_init.
    q_b, qd_b = m.state(start.unsqueeze(-1) - 0.05)
    assert torch.allclose(q_b, plan.q_init.unsqueeze(1)) and bool((qd_b == 0).all())
    q_a, _ = m.state(start.unsqueeze(-1) + float(plan.duration.max()) + 0.1)
    assert torch.allclose(q_a, plan.q_init.unsqueeze(1), atol=1e-12)


@pytest.mark.parametrize("interp", ["cubic", "linear"])
def test_lag_and_delay_match_scipy(plan, interp: str) -> None:
    cfg = TrackingConfig(time_constant=0.012, delay=0.007, interpolation=interp)
    start = torch.tensor([0.1, 0.1], dtype=torch.float64)
    m = track(plan, start, cfg)
    row, joint = 0, 1
    h = 1.0 / cfg.waypoint_rate
    tk = np.arange(0, int(math.ceil(float(plan.duration[row]) / h)) + 2) * h
    qk, qdk, _ = plan.sample(torch.as_tensor(tk))
    y, dy = qk[row, :, joint].numpy(), qdk[row, :, joint].numpy()
    if interp == "cubic":
        ref = CubicHermiteSpline(tk, y, dy)
    else:
        ref = lambda s: np.interp(s, tk, y)  # noqa: E731
    t0 = 0.1 + 0.007
    q_rest = float(plan.q_init[row, joint])

    def r(t: float) -> float:
        s = t - t0
        return q_rest if s < 0 or s > tk[-1] else float(ref(s))

    tau = 0.012
    t_eval = np.linspace(0.05, t0 + tk[-1] + 0.05, 400)
    sol = solve_ivp(
        lambda t, q: [(r(t) - q[0]) / tau],
        (0.0, t_eval[-1]),
        [q_rest],
        t_eval=t_eval,
        max_step=2e-4,
        rtol=1e-10,
        atol=1e-12,
    )
    q, qd = m.state(torch.as_tensor(t_eval).expand(2, -1))
    assert np.allclose(q[row, :, joint].numpy(), sol.y[0], atol=2e-6)
    # qd follows from the ODE itself: (r - q) / tau.
    rq = np.array([r(t) for t in t_eval])
    assert np.allclose(qd[row, :, joint].numpy(), (rq - sol.y[0]) / tau, atol=1e-3)


def test_speed_and_acceleration_bounds_hold(plan) -> None:
    m = track(plan, torch.zeros(2, dtype=torch.float64), TrackingConfig())
    t = torch.linspace(0, float(plan.duration.max()), 2001, dtype=torch.float64).expand(2, -1)
    _, qd = m.state(t)
    assert bool((qd.abs().amax(1) <= m.max_speed + 1e-9).all())
    # The bounds are tight enough to be useful (within 25 % of the sampled peak speed).
    assert bool((m.max_speed <= 1.25 * qd.abs().amax(1) + 1e-3).all())
    acc = qd.diff(dim=1) / (t[:, 1:2] - t[:, :1]).unsqueeze(-1)
    assert bool((acc.abs().amax(1) <= m.max_accel * 1.001 + 1e-6).all())


def test_motor_speed_saturation() -> None:
    """A no-safety plan above the speed limits is executed at most at the limits; a safe one
    is untouched."""
    from ttrl.planning import PlannerConfig

    arm = Arm.default()
    vlim = arm.velocity_limits
    q0 = arm.home.unsqueeze(0).expand(2, -1).clone()
    p, r = arm.fk_world(q0)
    offset = torch.tensor([[0.20, 0.25, 0.10], [0.15, -0.25, 0.05]], dtype=torch.float64)
    action = HitAction(
        p + offset,
        matrix_to_rpy(r),
        torch.tensor([[2.0, 0.0, 0.2], [1.5, 0.3, 0.0]], dtype=torch.float64),
        torch.tensor([0.12, 0.12], dtype=torch.float64),
    )
    fast = plan_swing(arm, q0, action, PlannerConfig(safe=False))
    assert bool(fast.feasible.all()), fast.reason_names()
    t = torch.linspace(0.0, float(fast.duration.max()), 2001, dtype=torch.float64)
    _, qd_plan, _ = fast.sample(t)
    assert float((qd_plan.abs() / vlim).max()) > 1.5  # the plan itself breaks the limits
    start = torch.zeros(2, dtype=torch.float64)
    cfg = TrackingConfig(time_constant=0.0)
    m = track(fast, start, cfg, velocity_limits=vlim)
    q, _ = m.state(t.expand(2, -1))
    # Executed speed from finite differences of the executed positions (1e-3 slack for
    # the cubic interpolation between waypoints).
    speed = (q[:, 1:] - q[:, :-1]).abs() / (t[1] - t[0])
    assert float((speed / vlim).max()) <= 1.0 + 1e-3
    # Without the limits given, the stream is the plan's.
    m_free = track(fast, start, cfg)
    q_free, _ = m_free.state(t.expand(2, -1))
    assert float(((q_free[:, 1:] - q_free[:, :-1]).abs() / (t[1] - t[0]) / vlim).max()) > 1.5
    # A safe plan is unchanged by the limiter.
    safe = plan_swing(arm, q0, action)
    a = track(safe, start, cfg, velocity_limits=vlim)
    b = track(safe, start, cfg)
    assert torch.equal(a.knots, b.knots) and torch.equal(a.coeffs, b.coeffs)


def test_joint_major_sampling_matches_plan_sample(plan) -> None:
    """The tracker's own sampler of the quintic plan (both phases, rest before and after)
    against ``SwingPlan.sample``, including times past the end and an infeasible row."""
    from ttrl.envs.tracking import _sample_joint_major

    tk = torch.arange(0, 260, dtype=torch.float64) / 200.0  # past both plans' ends
    sel = plan.select(torch.tensor([0, 1, 0]))
    feasible = sel.feasible.clone()
    feasible[2] = False
    sel = type(sel)(
        sel.q_init,
        sel.q_hit,
        sel.qd_hit,
        sel.coeffs,
        sel.phase_time,
        sel.sigma,
        feasible,
        sel.reason,
        sel.safe,
    )
    q_ref, qd_ref = sel.sample(tk, derivatives=1)
    out = _sample_joint_major(sel, tk)
    assert torch.allclose(out[:, :6].transpose(1, 2), q_ref, rtol=0, atol=1e-13)
    assert torch.allclose(out[:, 6:].transpose(1, 2), qd_ref, rtol=0, atol=1e-11)
    assert torch.equal(out[2, :6], sel.q_init[2].unsqueeze(-1).expand(6, 260))


@pytest.mark.parametrize("a", [0.0, 1e-250, math.exp(-1.0), math.exp(-0.02), 0.999])
def test_lag_knots_match_the_sequential_recurrence(a: float) -> None:
    """The vectorised lag recurrence against the plain loop q_{j+1} = a q_j + u_j (e^-1:
    three chunks of 500 intervals; 1e-250: the loop fallback)."""
    from ttrl.envs.tracking import lag_knots

    gen = torch.Generator().manual_seed(3)
    u = torch.randn(4, 6, 1500, generator=gen, dtype=torch.float64)
    q0 = torch.randn(4, 6, generator=gen, dtype=torch.float64)
    ref = [q0]
    for j in range(u.shape[-1]):
        ref.append(a * ref[-1] + u[..., j])
    ref = torch.stack(ref, -1)
    got = lag_knots(u, q0, a)
    scale = ref.abs().amax() + 1.0
    assert torch.allclose(got, ref, rtol=0, atol=1e-12 * scale)


def test_cubic_path_matches_the_general_path(plan) -> None:
    """The blockwise cubic tracker against the general one (``plan.sample`` + the exact
    per-interval extrema), on the same plan: identical motion, bounds at least as large."""
    from ttrl.envs.tracking import _track_cubic, _track_general

    cfg = TrackingConfig(time_constant=0.007)
    h = 1.0 / cfg.waypoint_rate
    tau = cfg.time_constant
    a = math.exp(-h / tau)
    w = (
        1.0 - a,
        h - tau + a * tau,
        h * h - 2.0 * tau * h + 2.0 * tau**2 * (1.0 - a),
        h**3 - 3.0 * tau * h * h + 6.0 * tau**2 * h - 6.0 * tau**3 * (1.0 - a),
    )
    tk = torch.arange(0, 230, dtype=torch.float64) * h
    fast = _track_cubic(plan, tk, h, tau, w, None)
    assert fast is not None
    slow = _track_general(plan, tk, h, tau, w, "cubic", None)
    assert torch.allclose(fast[0], slow[0], rtol=0, atol=1e-12)  # waypoints, velocities
    assert torch.allclose(fast[1], slow[1], rtol=0, atol=1e-12)  # knots
    # The speed bound may be looser than the exact vertex (by 0.75 |m| per interval), the
    # acceleration bound is the exact peak of the linear c''.
    assert bool((fast[2] >= slow[2] - 1e-12).all()) and bool((fast[2] <= slow[2] * 1.05).all())
    assert torch.allclose(fast[3], slow[3], rtol=1e-9, atol=1e-9)


def _weights(h: float, tau: float) -> tuple[float, float, float, float]:
    a = math.exp(-h / tau) if tau > 0.0 else 0.0
    return (
        1.0 - a,
        h - tau + a * tau,
        h * h - 2.0 * tau * h + 2.0 * tau**2 * (1.0 - a),
        h**3 - 3.0 * tau * h * h + 6.0 * tau**2 * h - 6.0 * tau**3 * (1.0 - a),
    )


@pytest.mark.parametrize("tau", [0.0, 0.007])
def test_cpu_kernels_match_the_torch_paths(plan, tau: float) -> None:
    """The numba kernels of the CPU (cubic tracker, ArmMotion.state_of) against the torch
    implementations that other devices run, on the same plan: waypoints, knots, bounds,
    states (cubic and linear rows, before, during and after the swing, indexed motions)."""
    from ttrl.envs.tracking import _track_cubic_cpu, _track_cubic_torch

    h = 1.0 / 200.0
    tk = torch.arange(0, 230, dtype=torch.float64) * h
    w = _weights(h, tau)
    cpu = _track_cubic_cpu(plan, tk, h, tau, w, None)
    ref = _track_cubic_torch(plan, tk, h, tau, w, None)
    assert cpu is not None and ref is not None
    for got, want in zip(cpu[:2], ref[:2], strict=True):  # waypoints, knots
        assert torch.allclose(got, want, rtol=0.0, atol=1e-12)
    # The bounds take waypoint differences over h: round-off times 1 / h.
    for got, want in zip(cpu[2:], ref[2:], strict=True):
        assert torch.allclose(got, want, rtol=1e-10, atol=0.0)
    # A step limit below the plan's largest step: both hand over to the general path.
    tiny = torch.full((6,), 1e-4, dtype=torch.float64)
    assert _track_cubic_cpu(plan, tk, h, tau, w, tiny) is None
    assert _track_cubic_torch(plan, tk, h, tau, w, tiny) is None

    start = torch.tensor([0.2, 0.3], dtype=torch.float64)
    t = start.repeat(400) + torch.linspace(-0.05, 1.3, 800, dtype=torch.float64)
    rows = torch.arange(2).repeat(400)
    for interp in ("cubic", "linear"):
        m = track(plan, start, TrackingConfig(time_constant=tau, interpolation=interp))
        for motion, rr in ((m, rows), (m.index(torch.tensor([1])), rows * 0)):
            q, qd = motion.state_of(rr, t)
            q_ref, qd_ref = motion._state_of_torch(rr, t)
            assert torch.allclose(q, q_ref, rtol=0.0, atol=1e-12)
            assert torch.allclose(qd, qd_ref, rtol=0.0, atol=1e-9)
            q0, none = motion.state_of(rr, t, velocity=False)
            assert none is None and torch.equal(q0, q)


def _quintic(p0, v0, p1, v1) -> np.ndarray:
    """Coefficients (powers 0..5 in eta in [0, 1]) of the quintic through ``(p0, v0, 0)`` at
    0 and ``(p1, v1, 0)`` at 1 (position, velocity, acceleration per eta), by solving the
    6 x 6 system."""
    system = np.array(
        [
            [1, 0, 0, 0, 0, 0],
            [0, 1, 0, 0, 0, 0],
            [0, 0, 2, 0, 0, 0],
            [1, 1, 1, 1, 1, 1],
            [0, 1, 2, 3, 4, 5],
            [0, 0, 2, 6, 12, 20],
        ],
        dtype=float,
    )
    return np.linalg.solve(system, np.array([p0, v0, 0.0, p1, v1, 0.0]))


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.floats(-1.5, 1.5), min_size=6, max_size=6),
    st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
    st.lists(st.floats(-6.0, 6.0), min_size=6, max_size=6),
    st.floats(0.08, 0.5),
    st.sampled_from([0.0, 0.003, 0.012]),
)
def test_bounds_hold_for_random_swings(
    q_init: list[float], dq_hit: list[float], qd_hit: list[float], t_phase: float, tau: float
) -> None:
    """Safety: the cubic tracker's speed and acceleration bounds (the numba kernel on the
    CPU) hold for the executed motion of random rest-to-rest swings through a hitting state
    (quintic phases built here by solving their boundary conditions), sampled every 0.25 ms
    with and without the lag."""
    from ttrl.planning import SwingPlan

    qi, qh = np.array(q_init), np.array(q_init) + np.array(dq_hit)
    vh = np.array(qd_hit) * t_phase  # per unit of eta
    coeffs = np.stack(
        [
            np.stack([_quintic(qi[j], 0.0, qh[j], vh[j]) for j in range(6)]),
            np.stack([_quintic(qh[j], vh[j], qi[j], 0.0) for j in range(6)]),
        ]
    )[None]
    f64 = torch.float64
    plan = SwingPlan(
        q_init=torch.tensor(qi[None], dtype=f64),
        q_hit=torch.tensor(qh[None], dtype=f64),
        qd_hit=torch.tensor(np.array(qd_hit)[None], dtype=f64),
        coeffs=torch.tensor(coeffs, dtype=f64),
        phase_time=torch.tensor([t_phase], dtype=f64),
        sigma=torch.ones(1, dtype=f64),
        feasible=torch.ones(1, dtype=torch.bool),
        reason=torch.zeros(1, dtype=torch.long),
    )
    m = track(plan, torch.zeros(1, dtype=f64), TrackingConfig(time_constant=tau))
    dt = 2.5e-4
    t = torch.arange(0.0, 2.0 * t_phase + 0.1, dt, dtype=f64).unsqueeze(0)
    _, qd = m.state(t)
    assert bool((qd.abs().amax(1) <= m.max_speed + 1e-9).all())
    acc = qd.diff(dim=1) / dt  # the mean acceleration over each sample step
    assert bool((acc.abs().amax(1) <= m.max_accel * (1.0 + 1e-9) + 1e-6).all())
