"""The timing-aware model-based agent (beyond the paper): its swing meets the ball when and
where the prediction puts it, checked against independent references (dense sampling of the
Table I quintics in numpy, scipy's integration of the ball)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from ttrl.agents import ModelBasedAgent, ModelBasedConfig
from ttrl.agents.model_based import TimingConfig, _on_time, _scaled_arrival, _tangential_search
from ttrl.kinematics import Arm
from ttrl.physics import BallModel
from ttrl.planning import HitAction, PlannerConfig, plan_swing
from ttrl.training.store import load_config


@pytest.fixture(scope="module")
def arm() -> Arm:
    return Arm.default()


def _dense_arrival(
    travel: np.ndarray,
    qd: np.ndarray,
    t_h: float,
    vlim: np.ndarray,
    alim: np.ndarray | None = None,
) -> float:
    """sigma * T_h by brute force: the Table I forward and backward quintics solved from their
    boundary conditions (eq. 6) with numpy, their speed (and with acceleration limits
    ``alim`` their acceleration: stretched by sigma it falls by sigma^2) sampled densely."""
    rows = lambda t: [  # noqa: E731
        [t**k for k in range(6)],
        [k * t ** (k - 1) if k else 0.0 for k in range(6)],
        [k * (k - 1) * t ** (k - 2) if k > 1 else 0.0 for k in range(6)],
    ]
    m = np.array(rows(0.0) + rows(t_h))
    ts = np.linspace(0.0, t_h, 20001)
    peak = 0.0
    for j in range(travel.shape[0]):
        for b0, b1 in (
            ((0.0, 0.0, 0.0), (travel[j], qd[j], 0.0)),
            ((travel[j], qd[j], 0.0), (0.0, 0.0, 0.0)),
        ):
            c = np.linalg.solve(m, np.array([*b0, *b1]))
            speed = np.polyval(np.polyder(c[::-1]), ts)
            peak = max(peak, np.abs(speed).max() / vlim[j])
            if alim is not None:
                accel = np.polyval(np.polyder(c[::-1], 2), ts)
                peak = max(peak, math.sqrt(np.abs(accel).max() / alim[j]))
    return max(1.0, peak) * t_h


@pytest.mark.parametrize("to_full", [None, 0.3])
def test_scaled_arrival_matches_dense_quintics(arm: Arm, to_full: float | None) -> None:
    """With ``to_full``, the motors' acceleration limits are known: V / 0.3 s."""
    g = np.random.default_rng(0)
    vlim = arm.velocity_limits.double()
    alim = None if to_full is None else vlim / to_full
    for _ in range(12):
        travel = g.uniform(-1.2, 1.2, 6)
        qd = g.uniform(-1, 1, 6) * vlim.numpy()
        t_h = float(g.uniform(0.2, 0.8))
        got = _scaled_arrival(
            torch.tensor(travel)[None], torch.tensor(qd)[None], torch.tensor([t_h]), vlim, alim
        )
        ref = _dense_arrival(travel, qd, t_h, vlim.numpy(), None if alim is None else alim.numpy())
        assert float(got[0]) == pytest.approx(ref, rel=1e-6, abs=1e-7)


@pytest.fixture(scope="module")
def paper_actions(arm: Arm) -> tuple[HitAction, torch.Tensor]:
    """The paper agent's actions on 64 of the env's balls (seed 5) and their q_init."""
    from ttrl.training.problem import TableTennisProblem

    cfg = load_config("agent", "model_based")
    cfg["timing"]["aware"] = False
    p = TableTennisProblem(cfg, load_config("env", "default"))
    env = p.make_env(batch_size=64, seed=5, evaluation=True)
    td = p.make_model_based(env)(env.reset())
    return HitAction.from_tensor(td["action"].double()), td["q_init"].double()


@pytest.mark.parametrize("to_full", [None, 0.15])
def test_shortened_swing_arrives_with_the_ball(
    arm: Arm, paper_actions: tuple[HitAction, torch.Tensor], to_full: float | None
) -> None:
    """_on_time's T_h' makes the planner's stretched swing (sigma T_h' from plan_swing)
    reach the hit at the ball's time, never later; swings that fit keep T_h. With
    ``to_full`` the arm's motors' acceleration limits are known (V / 0.15 s: the planner's
    sigma also scales for them) and the agent's timing accounts for them."""
    action, q0 = paper_actions
    pos, rpy, vel, t_ball = action.pos, action.rpy, action.vel, action.time
    if to_full is not None:
        deg = torch.rad2deg(arm.velocity_limits) / to_full
        arm = Arm.from_config({"acceleration_limits_deg_s2": deg.tolist()})
    plan = plan_swing(arm, q0, action)
    vlim = arm.velocity_limits.double()
    t_new, fits = _on_time(
        plan.q_hit - plan.q_init,
        plan.qd_hit,
        t_ball,
        vlim,
        arm.acceleration_limits,
        TimingConfig(),
    )
    late = plan.feasible & (plan.sigma > 1.0)
    assert int((late & fits).sum()) >= 10  # the case the agent needs is exercised
    again = plan_swing(arm, q0, HitAction(pos, rpy, vel, t_new))
    ok = plan.feasible & fits & again.feasible
    arrival = again.t_hit[ok]
    assert (arrival <= t_ball[ok] + 1e-9).all()
    # Bisection to T_h / 2^14 on the planned time: the arrival is that close to T_h.
    np.testing.assert_allclose(arrival.numpy(), t_ball[ok].numpy(), atol=1e-3)
    on_time = plan.feasible & (plan.sigma == 1.0)
    assert torch.equal(t_new[on_time], t_ball[on_time])


def test_tangential_velocity_is_along_the_face_and_helps(
    arm: Arm, paper_actions: tuple[HitAction, torch.Tensor]
) -> None:
    action, q0 = paper_actions
    pos, rpy, vel, t_ball = action.pos, action.rpy, action.vel, action.time
    plan = plan_swing(arm, q0, action)
    vlim = arm.velocity_limits.double()
    travel = plan.q_hit - plan.q_init
    dv, qd = _tangential_search(
        arm, plan.q_hit, plan.qd_hit, travel, action, vlim, None, TimingConfig()
    )
    normal = Rotation.from_euler("ZYX", rpy.numpy()[:, ::-1]).as_matrix()[:, :, 2]
    np.testing.assert_allclose((dv.numpy() * normal).sum(-1), 0.0, atol=1e-9)
    assert (dv.abs() <= 2.0 * math.sqrt(2) + 1e-9).all()
    f = plan.feasible
    before = _scaled_arrival(travel, plan.qd_hit, t_ball, vlim)[f]
    after = _scaled_arrival(travel, qd, t_ball, vlim)[f]
    assert (after <= before + 1e-12).all() and bool((after < before - 1e-3).any())
    assert (qd[f].abs() <= vlim + 1e-9).all()
    # The planner gets the joint velocity the search assumed (eq. 5 exact: regular J, box
    # inactive), so its sigma is the one searched for.
    moved = plan_swing(arm, q0, HitAction(pos, rpy, vel + dv, t_ball))
    ok = f & moved.feasible
    np.testing.assert_allclose(
        moved.t_hit[ok].numpy(), _scaled_arrival(travel, qd, t_ball, vlim)[ok].numpy(), rtol=1e-6
    )


def _ball_at(p0: np.ndarray, v0: np.ndarray, t: float, model: BallModel) -> np.ndarray:
    """scipy: eq. (1) with the table bounce of eq. (2), from (p0, v0) for t seconds."""
    zc = model.contact_height

    def f(_, y):
        v = y[3:]
        return [*v, *(np.array([0.0, 0.0, -model.gravity]) - model.drag * np.linalg.norm(v) * v)]

    def touch(_, y):
        return y[2] - zc

    touch.terminal, touch.direction = True, -1
    y, t0 = np.concatenate([p0, v0]), 0.0
    while True:
        sol = solve_ivp(f, (t0, t), y, events=touch, rtol=1e-10, atol=1e-12)
        if sol.status != 1:
            return sol.y[:3, -1]
        y = sol.y_events[0][0].copy()
        t0 = float(sol.t_events[0][0])
        inside = abs(y[0]) <= model.table.half_length and abs(y[1]) <= model.table.half_width
        if inside:
            y[3:] *= np.array(model.k_table)
        y[2] = zc + 1e-12


@pytest.fixture(scope="module")
def agent(arm: Arm) -> ModelBasedAgent:
    home = arm.fk_world(arm.home.unsqueeze(0))[1]
    from ttrl.frames import matrix_to_rpy

    cfg = ModelBasedConfig.from_mapping(
        load_config("agent", "model_based"), tuple(float(v) for v in matrix_to_rpy(home)[0])
    )
    return ModelBasedAgent(cfg, BallModel(), arm, PlannerConfig(), start_delay=0.02)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    x=st.floats(1.2, 1.6),
    y=st.floats(-0.4, 0.4),
    h=st.floats(0.1, 0.3),
    vx=st.floats(-6.5, -4.0),
    vy=st.floats(-0.8, 0.8),
    vz=st.floats(-0.5, 1.5),
)
def test_swing_meets_the_ball(agent: ModelBasedAgent, arm: Arm, x, y, h, vx, vy, vz) -> None:
    """On random balls, a decision reported on time plans a swing whose racket (planner's
    sigma T_h, after the start delay) reaches p_h when the ball (scipy) is there."""
    model = agent.model
    p0 = np.array([x, y, model.table.height + h + model.radius])
    v0 = np.array([vx, vy, vz])
    out = agent.decide(
        torch.tensor(p0)[None],
        torch.tensor(v0)[None],
        torch.tensor([[0.685, 0.0]]),
        arm.home.double()[None],
    )
    outcome = int(out.outcome[0])
    assert outcome in (0, 1, 2, 3)
    plan = plan_swing(arm, arm.home.double()[None], out.action, agent.planner)
    if outcome == 3:
        return
    assert bool(plan.feasible[0])
    # The racket reaches p_h at sigma T_h after the start delay: then the ball is there.
    arrival = float(plan.t_hit[0]) + agent.start_delay
    ball = _ball_at(p0, v0, arrival, model)
    np.testing.assert_allclose(ball, out.action.pos[0].numpy(), atol=2e-3)
    if outcome == 0:
        assert float(plan.sigma[0]) == 1.0


def test_timing_aware_returns_more_than_the_paper(arm: Arm) -> None:
    """Noiseless vision, analytic contact, the same 100 balls, from the earlier rest pose
    (0, 0, 45, 0, 45, 0) deg, where many swings need time scaling: the timing-aware agent
    returns clearly more balls than the paper's (measured: 77 % vs 48 % on seed 5; from the
    default rest pose, where fewer swings need it, 72 vs 64 %), and every swing it reports
    on time at full speed is executed unscaled."""
    from ttrl.training.problem import TableTennisProblem

    env_cfg = load_config("env", "default")
    env_cfg["vision"]["noise_std"] = 0.0
    rates = {}
    for aware in (False, True):
        cfg = load_config("agent", "model_based")
        cfg["timing"]["aware"] = aware
        p = TableTennisProblem(cfg, env_cfg, {"home_deg": [0.0, 0.0, 45.0, 0.0, 45.0, 0.0]})
        env = p.make_env(batch_size=100, seed=5, evaluation=True)
        td = p.make_model_based(env)(env.reset())
        out = env.step(td)
        info = out["next", "info"]
        rates[aware] = info["returned"].float().mean().item()
        if aware:
            full = td["mb_outcome"].squeeze(-1) == 0
            assert int(full.sum()) >= 40
            assert (info["sigma"].squeeze(-1)[full] == 1.0).all()
            assert info["returned"].squeeze(-1)[full].float().mean() >= 0.9
    assert rates[True] >= rates[False] + 0.15
