"""The spin-aware hitting point (issue 15): zero spin reduces to the paper's prediction, the
spin-aware prediction of a human serve lies on the simulated ball's path, and bad inputs
never raise inside a batch."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ttrl.agents.hit_point import SPIN_PRIOR_STD, select_hit_point, spin_aware_state
from ttrl.envs import make_env
from ttrl.kinematics import Arm
from ttrl.physics import BallModel, estimate_ball, predict_at
from ttrl.physics.model import LIFT_TEBBE

SPIN = BallModel(lift=LIFT_TEBBE, table_friction=0.25)
SERVES = {
    "ball": {"lift": LIFT_TEBBE, "table_friction": 0.25},
    "launch": {"source": "file", "file": "human-ball-states/serves.json", "net_clearance": 0.0},
}


@pytest.fixture(scope="module")
def arm() -> Arm:
    return Arm.default()


def test_zero_spin_is_the_paper_prediction(arm: Arm) -> None:
    """Zero spin under the paper's model: the spin path (torch loop carrying the spin) picks
    the paper's hitting point (compiled spinless kernel). Under a spin-aware model a
    spinless ball differs: the friction contact spins it up at the bounce."""
    pos = torch.tensor([[1.2, 0.1, 1.0], [1.4, -0.3, 0.95], [1.0, 0.2, 1.05]], dtype=torch.float64)
    vel = torch.tensor([[-5.0, 0.0, 0.5], [-5.5, 0.4, 0.2], [-4.5, -0.2, 0.8]], dtype=torch.float64)
    q0 = arm.home.expand(3, -1)
    plain = select_hit_point(pos, vel, arm, q0, BallModel())
    spun = select_hit_point(pos, vel, arm, q0, BallModel(), spin=torch.zeros_like(pos))
    aware = select_hit_point(pos, vel, arm, q0, SPIN, spin=torch.zeros_like(pos))
    assert float((aware.pos - plain.pos)[plain.valid].abs().max()) > 0.005
    assert int(plain.valid.sum()) >= 2 and torch.equal(plain.valid, spun.valid)
    assert torch.equal(plain.time, spun.time)
    assert float((plain.pos - spun.pos).abs().max()) < 1e-9
    assert float((plain.ball_vel - spun.ball_vel).abs().max()) < 1e-9
    assert plain.spin is None and spun.spin is not None and float(spun.spin.abs().max()) == 0.0
    assert float(aware.spin[aware.valid].abs().max()) > 10.0  # spun up by the bounce


def test_spin_aware_hit_point_lies_on_the_simulated_serve(arm: Arm) -> None:
    """Serves (serves.json) seen by the env's cameras after their own-side bounce: given the
    ball's true state and spin, the spin-aware hitting point lies on the torch simulator's
    ball path (its flight, bounce and end of play computed apart from the hit-point
    search); the paper's spinless prediction from its polynomial estimate misses it by
    centimetres. Seven frames with 2 mm noise do not show the spin (the estimate's spin std
    stays at the prior's 30 rad/s): :func:`spin_aware_state` is then mostly its prior."""
    env = make_env(SERVES, batch_size=30, seed=11)
    td = env.reset()
    ep = env.episode
    launch, q0, t_now = ep.launch, td["q_init"], ep.obs.t_now
    true = predict_at(launch.pos, launch.vel, t_now.unsqueeze(-1), SPIN, spin=launch.spin)
    pos, vel, spin = true.pos[:, 0], true.vel[:, 0], true.spin[:, 0]
    oracle = select_hit_point(pos, vel, arm, q0, SPIN, spin=spin)
    state = td["ball_state"]
    paper = select_hit_point(state[:, :3], state[:, 3:], arm, q0, BallModel())
    err = []
    for hp in (oracle, paper):
        truth = env.simulator.observe(launch, (t_now + hp.time).unsqueeze(-1))[:, 0]
        err.append((truth - hp.pos).norm(dim=-1)[hp.valid])
    assert err[0].numel() >= 20 and float(err[0].max()) < 1e-6
    assert float(err[1].median()) > 0.03
    est = estimate_ball(td["ball_obs_t"], td["ball_obs"], SPIN, spin_std=SPIN_PRIOR_STD)
    assert float(est.std[:, 6:].median()) > 0.8 * SPIN_PRIOR_STD


@settings(max_examples=15, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(-3.0, 3.0) | st.sampled_from([math.nan, math.inf, -math.inf]),
            st.floats(-80.0, 80.0) | st.just(math.nan),
        ),
        min_size=1,
        max_size=4,
    )
)
def test_bad_rows_never_raise_inside_a_batch(rows: list[tuple[float, float]]) -> None:
    arm = Arm.default()
    n = len(rows)
    pos = torch.tensor([[1.2, 0.1 * i, 1.0] for i in range(n)], dtype=torch.float64)
    vel = torch.tensor([[-5.0, dy, 0.5] for dy, _ in rows], dtype=torch.float64)
    spin = torch.tensor([[0.0, w, 0.0] for _, w in rows], dtype=torch.float64)
    hp = select_hit_point(pos, vel, arm, arm.home, SPIN, spin=spin)
    finite_vel = torch.isfinite(vel).all(-1)
    assert not bool((hp.valid & ~finite_vel).any())
    for x in (hp.pos, hp.time, hp.ball_vel, hp.spin):
        assert bool(torch.isfinite(x).all())
    # lost frames: no estimate, no candidate, no exception
    t = torch.linspace(-0.1, 0.0, 7, dtype=torch.float64).expand(n, -1)
    # (an infinite velocity gives frames ~1e308 m away: no ball in the room either)
    frames = pos.unsqueeze(1) + vel.nan_to_num(0.0).unsqueeze(1) * t.unsqueeze(-1)
    frames[0, 3] = math.nan
    _, _, w, ok = spin_aware_state(t, frames, SPIN)
    assert not bool(ok[0])
    assert float(w[0].abs().max()) == 0.0
    finite = torch.isfinite(frames).all(-1).all(-1)
    near = finite & (frames.nan_to_num(0.0).abs().amax((1, 2)) < 100)
    assert torch.equal(ok, near)
    with pytest.raises(ValueError, match="spin"):
        select_hit_point(pos, vel, arm, arm.home, SPIN, spin=spin[:, :2])
