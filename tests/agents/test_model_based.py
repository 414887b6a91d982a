"""The model-based agent (section III-B): its action returns the ball to the target under
independent closed-form physics, and in the simulator on noiseless observations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ttrl.agents import HitPoint, ModelBasedAgent, ModelBasedConfig
from ttrl.frames import rpy_to_matrix
from ttrl.kinematics import Arm, reference_path
from ttrl.physics import BallModel
from ttrl.planning import plan_swing
from ttrl.training.store import load_config

G = 9.81


@pytest.fixture(scope="module")
def arm() -> Arm:
    return Arm.default()


def _hits(n: int, seed: int = 0) -> tuple[HitPoint, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.rand(*s, generator=g, dtype=torch.float64)  # noqa: E731
    pos = torch.stack([-1.1 + 0.15 * r(n), 0.8 * r(n) - 0.4, 0.95 + 0.15 * r(n)], -1)
    vel = torch.stack([-2.6 + 0.8 * r(n), 0.8 * r(n) - 0.4, 1.2 * r(n) - 0.3], -1)
    time = 0.4 + 0.3 * r(n)
    valid = torch.ones(n, dtype=torch.bool)
    target = torch.stack([0.4 + 0.6 * r(n), 0.8 * r(n) - 0.4], -1)
    return HitPoint(pos, time, vel, valid), target


def test_action_sends_the_ball_to_the_target(arm: Arm) -> None:
    """Drag-free model: the racket state of eq. (3) (checked with eq. 2 written out here)
    gives an outgoing velocity whose parabola lands on the target after T_tgt."""
    model = BallModel(gravity=G, drag=0.0, k_racket=(1.0, 1.0, -0.78))
    cfg = ModelBasedConfig(target_flight_time=0.6)
    agent = ModelBasedAgent(cfg, model, arm)
    hit, target = _hits(32)
    action, residual, converged, _ = agent.act(hit, target)
    assert converged.all()
    ok = residual < 1e-3  # interior optimum (the racket box can be active for some rows)
    assert ok.float().mean() > 0.8
    rot = rpy_to_matrix(action.rpy).numpy()
    k = np.diag(model.k_racket)
    for i in np.flatnonzero(ok.numpy()):
        kr = rot[i] @ k @ rot[i].T
        b_out = (np.eye(3) - kr) @ action.vel[i].numpy() + kr @ hit.ball_vel[i].numpy()  # eq. (2)
        t = cfg.target_flight_time
        land = hit.pos[i].numpy() + b_out * t + np.array([0.0, 0.0, -0.5 * G * t * t])
        np.testing.assert_allclose(land[:2], target[i].numpy(), atol=5e-3)
        assert land[2] == pytest.approx(model.contact_height, abs=5e-3)
    np.testing.assert_allclose(action.pos.numpy(), hit.pos.numpy())
    np.testing.assert_allclose(action.time.numpy(), hit.time.numpy())


def test_act_hands_over_the_ik_solution_of_its_hit_pose(arm: Arm) -> None:
    # The spin choice's IK solution (act's q_hit) puts the racket on the action's pose, by
    # pytorch-kinematics FK: plan_swing may use it instead of solving eq. (4) again.
    agent = ModelBasedAgent(ModelBasedConfig(), BallModel(), arm)
    hit, target = _hits(16, seed=5)
    q0 = arm.home.expand(16, 6).clone()
    action, _, _, q_hit = agent.act(hit, target, q0)
    found = q_hit.isfinite().all(-1)
    assert int(found.sum()) >= 12
    with reference_path():
        pos, rot = arm.fk_world(q_hit[found])
    assert (pos - action.pos[found]).norm(dim=-1).max() < 1e-4  # the IK's tolerances
    assert torch.linalg.matrix_norm(rot - rpy_to_matrix(action.rpy[found])).max() < 2e-3
    plan = plan_swing(arm, q0, action)
    with_q = plan_swing(arm, q0, action, q_hit=q_hit)
    torch.testing.assert_close(with_q.q_hit, plan.q_hit, rtol=0, atol=1e-9)
    assert torch.equal(with_q.feasible, plan.feasible)


def test_batch_equals_rows_and_invalid_rows(arm: Arm) -> None:
    agent = ModelBasedAgent(ModelBasedConfig(), BallModel(), arm)
    hit, target = _hits(4, seed=3)
    hit = HitPoint(hit.pos, hit.time, hit.ball_vel, torch.tensor([True, False, True, True]))
    batch, _, conv, _ = agent.act(hit, target)
    assert not bool(conv[1]) and batch.vel[1].abs().max() == 0
    for i in (0, 2, 3):
        one = HitPoint(
            hit.pos[i : i + 1], hit.time[i : i + 1], hit.ball_vel[i : i + 1], hit.valid[i : i + 1]
        )
        row, _, _, _ = agent.act(one, target[i : i + 1])
        torch.testing.assert_close(row.to_tensor(), batch.to_tensor()[i : i + 1], atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="target"):
        agent.act(hit, target[:2])


def test_config_from_yaml() -> None:
    cfg = ModelBasedConfig.from_mapping(
        load_config("agent", "model_based"), (math.pi / 2, 0, math.pi / 2)
    )
    assert cfg.target_flight_time == pytest.approx(0.6)
    assert cfg.bounds.angle_high[0] == pytest.approx(math.radians(60.0))
    with pytest.raises(ValueError, match="unknown"):
        ModelBasedConfig.from_mapping({"kind": "model_based", "T_tgt": 1})
    with pytest.raises(ValueError, match="home"):
        ModelBasedConfig.from_mapping(load_config("agent", "model_based"))
    assert cfg.timing.aware and cfg.timing.flight_times[0] == pytest.approx(0.6)
    # One source of defaults: the dataclasses and the YAML agree.
    assert cfg.timing == ModelBasedConfig().timing
    assert cfg.target_flight_time == ModelBasedConfig().target_flight_time
    assert cfg.timing.aim_offsets[0] == (0.0, 0.0)
    base = {"kind": "model_based"}
    for bad, match in (
        ({"timing": {"wndow": [0, 1]}}, "wndow"),
        ({"timing": {"window": [0.1, 0.5]}}, "window"),
        ({"timing": {"candidates": 0}}, "candidates"),
        ({"timing": {"flight_times": [0.6, -1.0]}}, "flight_times"),
        ({"timing": {"aim_offsets": [[0.0, 0.3]]}}, "aim_offsets"),
        ({"prediction": {"dt": 0.0}}, "dt"),
    ):
        with pytest.raises(ValueError, match=match):
            ModelBasedConfig.from_mapping({**base, **bad}, (math.pi / 2, 0, math.pi / 2))


def test_returns_balls_in_the_simulator_on_noiseless_observations() -> None:
    """Noiseless vision, analytic contact, target at the centre.

    Measured (seed 5, 100 balls): hit 75 %, return 43 %, mean distance 12 cm; every one of
    the 32 balls whose plan needed no time scaling (sigma <= 1.05) is returned. The losses
    are the planner's doing (joint-3 limit during the swing, time scaling), not the agent's
    physics.
    """
    from ttrl.training.problem import TableTennisProblem

    env_cfg = load_config("env", "default")
    env_cfg["vision"]["noise_std"] = 0.0
    env_cfg["contact"] = "analytic"
    p = TableTennisProblem(load_config("agent", "model_based"), env_cfg)
    env = p.make_env(batch_size=100, seed=5, evaluation=True)
    agent = p.make_model_based(env)
    out = env.step(agent(env.reset()))
    info = out["next", "info"]
    hit = info["hit"].squeeze(-1)
    ret = info["returned"].squeeze(-1)
    easy = info["feasible"].squeeze(-1) & (info["sigma"].squeeze(-1) <= 1.05)
    assert hit.float().mean() >= 0.6
    assert ret.float().mean() >= 0.3
    assert easy.sum() >= 15
    assert ret[easy].float().mean() >= 0.9
    assert info["distance"].squeeze(-1)[ret].mean() < 0.3
