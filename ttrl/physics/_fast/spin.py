"""Compiled CPU kernel of :func:`ttrl.physics.flight.predict_at` for a spinning ball (numba).

Per ball, RK4 steps of at most ``max_step`` that end on each query time (sorted), the
state ``(p, v, w)`` moved by :func:`ttrl.physics.dynamics.spin_acceleration` and
:func:`~ttrl.physics.dynamics.spin_rate`; a step that takes the ball's centre down through
the contact plane over the table is cut at the crossing (Newton on the RK4 height, to
1e-12 s) and the bounce applied there: :func:`~ttrl.physics.dynamics.contact_bounce` for a
spin-aware model (``lift > 0``), else :func:`~ttrl.physics.dynamics.table_bounce` with the
spin kept (the torch loop's rule). The maths is compiled from those single sources; the
stepping differs from the torch loop's fixed grid (steps end on the queries, no dense
output), so the two agree to the RK4 error, ~1e-8 m (``tests/physics/test_spin.py``). A
ball whose bounce leaves it slower than the rest speed stays on the table at rest.

Our own code rather than a library's for the reason of :mod:`ttrl.physics._fast.flight`:
the torch loop's per-operation overhead on ``[6, B]`` arrays made fitting whole recorded
flights with spin take minutes; this takes seconds.
"""

from __future__ import annotations

import numba
import numpy as np

from ttrl.numerics.dispatch import refresh_kernel_caches
from ttrl.physics.dynamics import contact_bounce, spin_acceleration, spin_rate, table_bounce

# Indices of the constants vector.
GRAV, DRAG, LIFT, DECAY, ZC, HL, HW, KX, KY, KZ, FINV, RAD, INER, SPIN, MAXH = range(15)
N_CONSTANTS = 15
_REST_SPEED = 1e-3  # as ttrl.physics.flight._REST_SPEED
_PLANE_SLACK = 1e-6  # as ttrl.physics.flight._PLANE_SLACK


@numba.njit(cache=True, error_model="numpy")
def _rate(s: np.ndarray, c: np.ndarray, out: np.ndarray) -> None:
    """``d(v, w)/dt`` of the state ``s [9]`` (p, v, w) into ``out [6]``."""
    ax, ay, az = spin_acceleration(s[3], s[4], s[5], s[6], s[7], s[8], c[GRAV], c[DRAG], c[LIFT])
    bx, by, bz = spin_rate(s[6], s[7], s[8], c[DECAY])
    out[0], out[1], out[2], out[3], out[4], out[5] = ax, ay, az, bx, by, bz


@numba.njit(cache=True, error_model="numpy")
def _rk4(s: np.ndarray, h: float, c: np.ndarray, out: np.ndarray, work: np.ndarray) -> None:
    """One RK4 step of ``h`` s from ``s [9]`` into ``out [9]`` (``work [30]`` scratch); the
    position by ``x + h v + h^2/6 (k1 + k2 + k3)`` as the rate depends on (v, w) only."""
    k1, k2, k3, k4, tmp = work[0:6], work[6:12], work[12:18], work[18:24], work[24:33]
    _rate(s, c, k1)
    for j in range(6):
        tmp[3 + j] = s[3 + j] + 0.5 * h * k1[j]
    _rate(tmp, c, k2)
    for j in range(6):
        tmp[3 + j] = s[3 + j] + 0.5 * h * k2[j]
    _rate(tmp, c, k3)
    for j in range(6):
        tmp[3 + j] = s[3 + j] + h * k3[j]
    _rate(tmp, c, k4)
    for j in range(3):
        out[j] = s[j] + h * s[3 + j] + (h * h / 6.0) * (k1[j] + k2[j] + k3[j])
    for j in range(6):
        out[3 + j] = s[3 + j] + (h / 6.0) * (k1[j] + 2.0 * (k2[j] + k3[j]) + k4[j])


@numba.njit(cache=True, error_model="numpy")
def _bounce(s: np.ndarray, c: np.ndarray) -> None:
    """Eq. (2) at the contact, in place on ``s [9]``."""
    if c[SPIN] > 0.0:
        vx, vy, vz, wx, wy, wz = contact_bounce(
            s[3], s[4], s[5], s[6], s[7], s[8], c[KX], c[KY], c[KZ], c[FINV], c[RAD], c[INER]
        )
        s[3], s[4], s[5], s[6], s[7], s[8] = vx, vy, vz, wx, wy, wz
    else:
        vx, vy, vz = table_bounce(s[3], s[4], s[5], c[KX], c[KY], c[KZ])
        s[3], s[4], s[5] = vx, vy, vz


@numba.njit(cache=True, error_model="numpy")
def _advance(s: np.ndarray, h: float, c: np.ndarray, work: np.ndarray) -> None:
    """``s [9]`` moved ``h`` s on, table bounces included, in place."""
    nxt = np.empty(9)
    left = h
    for _ in range(64):  # bounces within one step (a slow ball hopping)
        if left <= 0.0:
            return
        if s[2] <= c[ZC] + _PLANE_SLACK and s[5] == 0.0 and s[4] == 0.0 and s[3] == 0.0:
            return  # at rest on the table
        _rk4(s, left, c, nxt, work)
        if not (s[2] >= c[ZC] - _PLANE_SLACK and nxt[2] < c[ZC]):
            s[:] = nxt
            return
        # Newton on the RK4 height for the crossing time.
        tau = left * (s[2] - c[ZC]) / (s[2] - nxt[2])
        for _ in range(8):
            _rk4(s, tau, c, nxt, work)
            vz = nxt[5]
            if vz >= 0.0:
                break
            d = (nxt[2] - c[ZC]) / vz
            tau = min(max(tau - d, 0.0), left)
            if abs(d) < 1e-13:
                break
        _rk4(s, tau, c, nxt, work)
        s[:] = nxt
        left -= tau
        on = abs(s[0]) <= c[HL] and abs(s[1]) <= c[HW]
        if on and s[5] < 0.0:
            s[2] = c[ZC]
            _bounce(s, c)
            if s[5] < _REST_SPEED:  # came to rest
                for j in range(3, 9):
                    s[j] = 0.0
                return
        else:  # off the footprint (or grazing): free flight through the plane
            _rk4(s, left, c, nxt, work)
            s[:] = nxt
            return


@numba.njit(cache=True, error_model="numpy")
def states_at(
    state: np.ndarray, times: np.ndarray, order: np.ndarray, c: np.ndarray, out: np.ndarray
) -> None:
    """States ``out [B, Q, 9]`` at ``times [B, Q]`` [s] (>= 0) from ``state [B, 9]`` at 0;
    ``order [B, Q]`` sorts each row's times."""
    work = np.empty(33)
    s = np.empty(9)
    for b in range(state.shape[0]):
        s[:] = state[b]
        tc = 0.0
        for j in range(times.shape[1]):
            q = order[b, j]
            tq = times[b, q]
            while tc < tq:
                h = min(c[MAXH], tq - tc)
                if tq - (tc + h) < 1e-12:
                    h = tq - tc
                _advance(s, h, c, work)
                tc += h
            out[b, q] = s


refresh_kernel_caches(globals())
