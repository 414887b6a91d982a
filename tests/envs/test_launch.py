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


@pytest.mark.parametrize("horizon", [0.6, 0.43])
def test_net_clearance_matches_the_dense_prediction(horizon: float) -> None:
    """net_clearance (coarse steps, the crossing step again at 5 ms) against the plain
    reading of a 5 ms prediction (linear z at the first x = 0 crossing), on launches with
    perturbed speeds: some clip the net, some bounce before it, some never reach it."""
    import math

    from ttrl.envs.launch import net_clearance
    from ttrl.physics import predict
    from ttrl.physics.flight import COARSE_STEP

    model = BallModel()
    launch = sample_launch(400, LaunchConfig(), model, torch.Generator().manual_seed(4))
    gen = torch.Generator().manual_seed(5)
    vel = launch.vel * (0.7 + 0.6 * torch.rand(400, 1, generator=gen, dtype=torch.float64))
    got = net_clearance(launch.pos, vel, horizon, model)
    dt = 0.005
    n = math.floor(horizon / dt + 1e-9)
    traj = predict(launch.pos, vel, n * dt, dt, model, max_step=COARSE_STEP)
    x, z = traj.pos[..., 0].numpy(), traj.pos[..., 2].numpy()
    net_top = model.table.height + model.table.net_height
    ref = np.full(400, np.inf)
    for i in range(400):
        hits = np.flatnonzero((x[i, :-1] > 0) & (x[i, 1:] <= 0))
        if hits.size:
            j = hits[0]
            frac = x[i, j] / max(x[i, j] - x[i, j + 1], 1e-12)
            ref[i] = z[i, j] + frac * (z[i, j + 1] - z[i, j]) - model.radius - net_top
    assert np.array_equal(np.isfinite(ref), torch.isfinite(got).numpy())
    fin = np.isfinite(ref)
    assert fin.sum() > 100 and (~fin).sum() > 0
    np.testing.assert_allclose(got.numpy()[fin], ref[fin], rtol=0, atol=1e-12)
    assert bool(traj.bounce.any(1).sum() > 0)  # some bounce within the horizon
