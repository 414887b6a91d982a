"""judge_track: a stroke's outcome from the ball samples, against hand-computed flights."""

from __future__ import annotations

import numpy as np

from robot.vision import judge_track
from ttrl.envs.outcome import Termination
from ttrl.frames import Table

TABLE = Table()
R = 0.02
G = 9.81


def _flight(p0, v0, t0, t1, rate=63.0):
    """Drag-free flight with one table bounce (vertical restitution 0.9), sampled at ``rate``."""
    t = np.arange(t0, t1, 1.0 / rate)
    out = []
    contact = TABLE.height + R
    p, v, last = np.array(p0, float), np.array(v0, float), t0
    for ti in t:
        dt = ti - last
        # Time to the table within this step (z(t) = contact), then the bounce.
        a, b, c = -0.5 * G, v[2], p[2] - contact
        disc = b * b - 4 * a * c
        s = (-b - np.sqrt(disc)) / (2 * a) if disc >= 0 else np.inf
        if 0 < s <= dt and abs(p[0] + v[0] * s) <= TABLE.half_length:
            p = p + v * s + np.array([0, 0, -0.5 * G * s * s])
            v = np.array([v[0], v[1], -0.9 * (v[2] - G * s)])
            dt -= s
        p = p + v * dt + np.array([0, 0, -0.5 * G * dt * dt])
        v = v + np.array([0, 0, -G * dt])
        last = ti
        out.append(p.copy())
    return t, np.array(out)


def test_a_returned_ball_lands_where_the_flight_says() -> None:
    # Incoming from the opponent, hit at t = 0.5 s at x = -1.0, then a flight to the far half.
    t_in, p_in = _flight([1.2, 0.0, 1.0], [-4.4, 0.0, 0.5], 0.0, 0.5)
    t_out, p_out = _flight(p_in[-1] + [0.02, 0, 0], [4.5, 0.3, 1.8], 0.5 + 1 / 63, 1.4)
    t, p = np.concatenate([t_in, t_out]), np.concatenate([p_in, p_out])
    out = judge_track(t, p, 0.3, TABLE, R)
    assert bool(out.hit[0]) and bool(out.returned[0])
    assert int(out.termination[0]) == int(Termination.RETURNED)
    # The landing: where z = table + radius after the hit, solved by hand; the judge names
    # the first sample after the bounce, within one sample's travel (4.5 m/s / 63 Hz).
    x0, y0, z0 = p_out[0]
    s = (1.8 + np.sqrt(1.8**2 + 2 * G * (z0 - TABLE.height - R))) / G
    assert abs(float(out.landing_pos[0, 0]) - (x0 + 4.5 * s)) < 4.5 / 63 + 1e-9
    assert abs(float(out.landing_pos[0, 1]) - (y0 + 0.3 * s)) < 0.3 / 63 + 1e-9
    assert bool(out.passed_net[0]) and float(out.net_height[0]) > 0


def test_a_missed_ball_is_no_hit() -> None:
    t, p = _flight([1.2, 0.0, 1.0], [-4.4, 0.0, 0.5], 0.0, 1.0)
    out = judge_track(t, p, 0.3, TABLE, R)
    assert not bool(out.hit[0]) and int(out.termination[0]) == int(Termination.MISSED)
