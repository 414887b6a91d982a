"""Ball launch (V-A-1) checked against an independent scipy integration of eq. (1)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from ttrl.envs.config import LaunchConfig
from ttrl.envs.launch import sample_launch
from ttrl.physics import BallModel


@pytest.fixture(scope="module")
def launches():
    model = BallModel()
    cfg = LaunchConfig()
    gen = torch.Generator().manual_seed(123)
    return model, cfg, sample_launch(400, cfg, model, gen)


def _first_bounce(p0, v0, model: BallModel):
    """(time, position) where the ball's bottom first meets the table plane, by scipy."""
    g, cd, zc = model.gravity, model.drag, model.contact_height

    def rhs(_t, s):
        v = s[3:]
        return np.concatenate([v, np.array([0, 0, -g]) - cd * np.linalg.norm(v) * v])

    def hit(_t, s):
        return s[2] - zc

    hit.terminal, hit.direction = True, -1
    sol = solve_ivp(
        rhs,
        (0, 2.0),
        np.concatenate([p0, v0]),
        events=hit,
        rtol=1e-10,
        atol=1e-12,
        dense_output=True,
    )
    t = sol.t_events[0][0]
    return t, sol.y_events[0][0][:3], sol


def test_first_bounce_time_and_place(launches) -> None:
    model, cfg, launch = launches
    lo, hi = cfg.bounce_time
    table = model.table
    for i in range(0, 400, 20):  # scipy is slow; 20 balls suffice for the geometry
        p0, v0 = launch.pos[i].numpy(), launch.vel[i].numpy()
        t, p, sol = _first_bounce(p0, v0, model)
        assert lo - 1e-6 <= t <= hi + 1e-6
        assert abs(t - float(launch.bounce_time[i])) < 1e-5
        assert np.allclose(p, launch.bounce_pos[i].numpy(), atol=1e-4)
        # On the robot's half of the table.
        assert -table.half_length < p[0] < 0 and abs(p[1]) < table.half_width
        # The incoming ball passes over the net (bottom above the net top).
        t_net = [tt for tt in np.linspace(0, t, 2000) if sol.sol(tt)[0] <= 0][0]
        z_net = sol.sol(t_net)[2] - model.radius
        assert z_net > table.height + table.net_height


def test_start_ranges_and_speeds(launches) -> None:
    model, cfg, launch = launches
    x, y, z = launch.pos.unbind(-1)
    assert bool(((x >= cfg.start_x[0]) & (x <= cfg.start_x[1])).all())
    assert bool(((y >= cfg.start_y[0]) & (y <= cfg.start_y[1])).all())
    h = z - model.table.height
    assert bool(((h >= cfg.start_height[0]) & (h <= cfg.start_height[1])).all())
    t = launch.bounce_time
    assert bool(((t >= 0.4) & (t <= 0.6)).all())
    s = launch.speed
    # The paper's evaluation balls: mean 5.3 m/s, range [4.0, 7.1] (benchmark prints ours).
    assert 4.9 < float(s.mean()) < 5.7
    assert float(s.min()) > 3.8 and float(s.max()) < 7.6


def test_same_seed_same_launch_and_inconsistent_ranges_raise() -> None:
    model, cfg = BallModel(), LaunchConfig()
    a = sample_launch(5, cfg, model, torch.Generator().manual_seed(7))
    b = sample_launch(5, cfg, model, torch.Generator().manual_seed(7))
    assert torch.equal(a.vel, b.vel)
    low = LaunchConfig(
        start_height=(0.0, 0.0), bounce_time=(0.05, 0.06), max_tries=2, net_clearance=0.5
    )
    with pytest.raises(ValueError, match="launch"):
        sample_launch(4, low, model, torch.Generator().manual_seed(0))
