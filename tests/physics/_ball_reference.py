"""Independent references for the physics tests: scipy ``solve_ivp`` and plain numpy.

Nothing here imports ttrl.physics code paths other than the parameter values of a
:class:`BallModel`, so the tests compare against physics written from the paper again.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

RTOL, ATOL = 1e-11, 1e-13


def flight_rhs(gravity: float, drag: float):
    """Eq. (1) as a first-order system y = (x, v): y' = (v, g - C_d |v| v)."""
    g = np.array([0.0, 0.0, -gravity])

    def f(_t: float, y: np.ndarray) -> np.ndarray:
        v = y[3:]
        return np.concatenate([v, g - drag * np.linalg.norm(v) * v])

    return f


def _hop_state(model, y0, dt):
    """Drag-free hops of a ball coming to rest on the table, walked one hop at a time.

    ``y0`` is the state just after a bounce at the contact height with a tiny upward speed;
    returns the state ``dt`` [s] later. Each hop is a drag-free parabola ending in eq. (2).
    """
    g, k = model.gravity, np.asarray(model.k_table, dtype=float)
    pos, vel = y0[:3].copy(), y0[3:].copy()
    for _ in range(10_000):
        hop = 2.0 * vel[2] / g
        if hop < 1e-15 or dt <= 0.0:  # the rest of the series is below 1e-14 m
            break
        if dt < hop:
            pos[:2] += vel[:2] * dt
            pos[2] += vel[2] * dt - 0.5 * g * dt * dt
            vel[2] -= g * dt
            return np.concatenate([pos, vel])
        pos[:2] += vel[:2] * hop
        vel[:2] *= k[:2]
        vel[2] *= -k[2]
        dt -= hop
    return np.concatenate([pos, np.zeros(3)])  # at rest on the table


def reference_trajectory(model, pos0, vel0, t_eval, rest_speed=0.02):
    """Ball states at ``t_eval`` [T] with table bounces as solve_ivp events.

    The event is the ball's bottom meeting the table top moving down; at the event, if the
    contact point is inside the footprint, eq. (2) with R = I, v = 0 is applied
    (``v <- diag(k_table) v``) and integration restarts there; otherwise the ball passes
    the plane and nothing can bounce it any more (it is below the table top). Once a
    bounce leaves the ball slower than ``rest_speed`` [m/s] upwards, the remaining
    (Zeno) hops are walked one by one without drag (:func:`_hop_state`).
    Returns (pos [T, 3], vel [T, 3], bounce times: the events of a moving ball).
    """
    f = flight_rhs(model.gravity, model.drag)
    zc = model.table.height + model.radius
    k = np.asarray(model.k_table, dtype=float)
    t_end = float(t_eval[-1])

    def hit_plane(_t, y):
        return y[2] - zc

    hit_plane.terminal = True
    hit_plane.direction = -1

    y = np.concatenate([np.asarray(pos0, float), np.asarray(vel0, float)])
    t0, pieces, bounces, events_on = 0.0, [], [], True
    while t0 < t_end:
        if len(pieces) > 500:
            raise RuntimeError("reference: too many events")
        sol = solve_ivp(
            f,
            (t0, t_end),
            y,
            method="DOP853",
            rtol=RTOL,
            atol=ATOL,
            dense_output=True,
            events=hit_plane if events_on else None,
        )
        pieces.append((t0, float(sol.t[-1]), sol.sol))
        if sol.status != 1:
            break
        te, ye = float(sol.t_events[0][0]), sol.y_events[0][0].copy()
        inside = abs(ye[0]) <= 0.5 * model.table.length and abs(ye[1]) <= 0.5 * model.table.width
        if inside:
            ye[3:] *= k
            ye[2] = zc + 1e-12  # a start exactly on the plane can re-trigger the event at once
            bounces.append(te)
            if ye[5] < rest_speed:
                ye[2] = zc
                y_rest, t_rest = ye, te
                pieces.append(
                    (te, np.inf, lambda t, y=y_rest, s=t_rest: _hop_state(model, y, t - s))
                )
                break
        else:
            events_on = False  # under the table-top plane from now on
        t0, y = te, ye
    out = np.empty((len(t_eval), 6))
    for j, t in enumerate(t_eval):
        # The last piece that starts at or before t (a bounce instant belongs to the next).
        seg = [p for p in pieces if p[0] <= t <= p[1] + 1e-12]
        out[j] = seg[-1][2](min(t, seg[-1][1]))
    return out[:, :3], out[:, 3:], bounces


def free_flight_end(model, pos0, vel0, duration):
    """End position [3] of eq. (1) flight (no table) after ``duration`` [s]."""
    f = flight_rhs(model.gravity, model.drag)
    y = np.concatenate([np.asarray(pos0, float), np.asarray(vel0, float)])
    sol = solve_ivp(f, (0.0, float(duration)), y, method="DOP853", rtol=RTOL, atol=ATOL)
    return sol.y[:3, -1]


def eq2(ball_vel, racket_vel, rot, k):
    """Eq. (2) written out: b_o = (I - R K R^T) v + R K R^T b_i, numpy float64."""
    kk = rot @ np.diag(k) @ rot.T
    return (np.eye(3) - kk) @ racket_vel + kk @ ball_vel
