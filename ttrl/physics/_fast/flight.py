"""Compiled CPU kernel of :func:`ttrl.physics.predict` (numba): per-ball scalar code.

The algorithm of :mod:`ttrl.physics.flight`'s torch loop (RK4 of eq. 1, Hermite dense
output, the exact in-step table bounce of eq. 2, the hops of a ball coming to rest, lazy
``resolve`` bounces), written against the same maths: the acceleration and bounce map of
:mod:`ttrl.physics.dynamics` and the interpolant of :mod:`ttrl.numerics.hermite` are
compiled into it. Tested against the torch loop to a tolerance
(``tests/physics/test_ball_flight_kernel.py``). Our own code rather than a library's: the loop
over balls and steps in compiled code costs a fraction of the per-operation overhead of any
array library on ``[3, B]`` arrays. Balls go in blocks of ``BLOCK``, step by step: the plain
RK4 steps of a block are one branch-free loop that LLVM vectorises, and the few balls that
cross the table plane in a step are handled one by one.

Floating constants come in the input's dtype through the vector ``c`` (indices below) or the
per-step-kind tables, computed in float64 by :func:`kernel_inputs` and then rounded.
``error_model="numpy"``: a division by zero gives inf/nan as in torch, never a
ZeroDivisionError mid-batch.
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np
import torch

from ttrl.numerics.dispatch import refresh_kernel_caches
from ttrl.numerics.hermite import hermite, hermite_weights
from ttrl.physics.dynamics import acceleration, force_acceleration_bound, table_bounce
from ttrl.physics.model import BallModel

# Indices into the constants vector ``c`` (see :func:`_kernel_constants`).
ZERO, HALF, ONE, TWO, THREE, SIX = 0, 1, 2, 3, 4, 5
TINY = 6  # 1e-30: floor of denominators
DRAG, GRAV, GZ, ZC, PLANE = 7, 8, 9, 10, 11  # C_d, g, -g, contact height, zc - plane slack
HL, HW, NEG_REST = 12, 13, 14  # footprint half length / width, -_REST_SPEED
KX, KY, KZ = 15, 16, 17  # k_table
BELOW_ONE, HALF_G, MARGIN = 18, 19, 20  # 1 - 1e-6, 0.5 g, _surely_off's 1e-6 m
N_CONSTANTS = 21

# Balls integrated together, step by step (see integrate).
BLOCK = 32

# Per step kind (columns of ``kind_f``): h, 0.5 h, h^2 / 6, h / 6, g h, 0.5 h^2.
K_H, K_HALF, K_H2_6, K_H_6, K_GH, K_HH2 = 0, 1, 2, 3, 4, 5


@numba.njit(cache=True, error_model="numpy")
def _lo(x: float, lo: float) -> float:
    """``np.maximum(x, lo)`` for finite scalars."""
    return x if x >= lo else lo


@numba.njit(cache=True, error_model="numpy")
def _hi(x: float, hi: float) -> float:
    """``np.minimum(x, hi)`` for finite scalars."""
    return x if x <= hi else hi


@numba.njit(cache=True, error_model="numpy")
def _acc(vx: float, vy: float, vz: float, c: np.ndarray) -> tuple[float, float, float]:
    """Eq. (1) (:func:`ttrl.physics.dynamics.acceleration`) with the constants ``c``."""
    return acceleration(vx, vy, vz, c[GRAV], c[DRAG])


@numba.njit(cache=True, error_model="numpy")
def _plain_steps(st, nxt, nb, h, half, h2_6, h_6, grav, drag, two):
    """:func:`_rk4` and the acceleration at its end for columns ``[:nb]`` of the block state
    ``st [9, BLOCK]`` (p, v, a) into ``nxt``: branch-free, so LLVM vectorises it."""
    for r in range(nb):
        px, py, pz, vx, vy, vz = st[0, r], st[1, r], st[2, r], st[3, r], st[4, r], st[5, r]
        ax, ay, az = st[6, r], st[7, r], st[8, r]
        bx, by, bz = acceleration(vx + half * ax, vy + half * ay, vz + half * az, grav, drag)
        cx, cy, cz = acceleration(vx + half * bx, vy + half * by, vz + half * bz, grav, drag)
        dx, dy, dz = acceleration(vx + h * cx, vy + h * cy, vz + h * cz, grav, drag)
        ux = vx + h_6 * (ax + two * (bx + cx) + dx)
        uy = vy + h_6 * (ay + two * (by + cy) + dy)
        uz = vz + h_6 * (az + two * (bz + cz) + dz)
        nxt[0, r] = px + h * vx + h2_6 * (ax + bx + cx)
        nxt[1, r] = py + h * vy + h2_6 * (ay + by + cy)
        nxt[2, r] = pz + h * vz + h2_6 * (az + bz + cz)
        nxt[3, r], nxt[4, r], nxt[5, r] = ux, uy, uz
        nxt[6, r], nxt[7, r], nxt[8, r] = acceleration(ux, uy, uz, grav, drag)


@numba.njit(cache=True, error_model="numpy")
def _rk4(px, py, pz, vx, vy, vz, ax, ay, az, h, half, h2_6, h_6, c):  # floats, c: np.ndarray
    """One RK4 step of ``h`` (``half = h / 2``, ``h2_6 = h^2 / 6``, ``h_6 = h / 6``) from the
    acceleration ``a`` at ``v``; the position average reduces to ``h v + h^2/6 (k1+k2+k3)``."""
    bx, by, bz = _acc(vx + half * ax, vy + half * ay, vz + half * az, c)
    cx, cy, cz = _acc(vx + half * bx, vy + half * by, vz + half * bz, c)
    dx, dy, dz = _acc(vx + h * cx, vy + h * cy, vz + h * cz, c)
    two = c[TWO]
    return (
        px + h * vx + h2_6 * (ax + bx + cx),
        py + h * vy + h2_6 * (ay + by + cy),
        pz + h * vz + h2_6 * (az + bz + cz),
        vx + h_6 * (ax + two * (bx + cx) + dx),
        vy + h_6 * (ay + two * (by + cy) + dy),
        vz + h_6 * (az + two * (bz + cz) + dz),
    )


@numba.njit(cache=True, error_model="numpy")
def _rk4_var(px, py, pz, vx, vy, vz, ax, ay, az, h, c):  # floats, c: np.ndarray
    """:func:`_rk4` for a step ``h`` computed in the kernel (its fractions in the dtype)."""
    return _rk4(px, py, pz, vx, vy, vz, ax, ay, az, h, c[HALF] * h, h * h / c[SIX], h / c[SIX], c)


@numba.njit(cache=True, error_model="numpy")
def _down_crossing(cc: float, vz: float, az: float, c: np.ndarray) -> float:
    """Time at which ``cc + vz t + az t^2 / 2`` falls through 0 (the later root when rising
    first, else the first), without cancellation."""
    sq = np.sqrt(_lo(vz * vz - c[TWO] * az * cc, c[ZERO]))
    if vz > 0:
        return (vz + sq) / _lo(-az, c[TINY])
    return c[TWO] * cc / _lo(sq - vz, c[TINY])


@numba.njit(cache=True, error_model="numpy")
def _hops(px, py, vx, vy, vz0, r, c):  # floats, c: np.ndarray -> 6 floats
    """State ``r`` s after a bounce at ``(px, py, zc)`` left the ball at ``v`` too slow to
    leave the table within the step: the closed-form drag-free hops of
    ``ttrl.physics.flight._hops`` (rest on the table after the last one)."""
    zc, gm = c[ZC], c[GRAV]
    q = _hi(-c[KZ], c[BELOW_ONE])
    kx, ky = c[KX], c[KY]
    kqx, kqy = _hi(kx * q, c[BELOW_ONE]), _hi(ky * q, c[BELOW_ONE])
    vz = _lo(vz0, c[ZERO])
    period = c[TWO] * vz / gm  # the first hop
    one_q = c[ONE] - q
    if r >= period / one_q:  # all hops done: at rest
        zero = c[ZERO]
        return (
            px + vx * period / (c[ONE] - kqx),
            py + vy * period / (c[ONE] - kqy),
            zc,
            zero * vx,
            zero * vy,
            zero * vz0,
        )
    ratio = _hi(_lo(c[ONE] - r * one_q / _lo(period, c[TINY]), c[TINY]), c[ONE])
    n = np.floor(np.log(ratio) / np.log(q))  # whole hops in r
    qn = q**n
    s = _lo(r - period * (c[ONE] - qn) / one_q, c[ZERO])  # time into the current hop
    ktx, kty = kx**n, ky**n
    x = px + vx * period * (c[ONE] - kqx**n) / (c[ONE] - kqx) + vx * ktx * s
    y = py + vy * period * (c[ONE] - kqy**n) / (c[ONE] - kqy) + vy * kty * s
    vz_n = vz * qn
    z = zc + vz_n * s - c[HALF_G] * s * s
    return x, y, z, vx * ktx, vy * kty, vz_n - gm * s


@numba.njit(cache=True, error_model="numpy")
def _surely_off(p0x, p0y, vx, vy, vz, p1x, p1y, gh, hh2, c):  # floats, c -> bool
    """The step from ``p0`` (velocity ``v``) to ``p1`` lies off the footprint in x or y
    (its path leaves the chord by at most ``|a| h^2 / 8``, bounded with slack)."""
    speed = np.sqrt(vx * vx + vy * vy + vz * vz) + gh
    margin = (c[GRAV] + force_acceleration_bound(speed, c[DRAG])) * hh2 + c[MARGIN]
    lo, hi = min(p0x, p1x), max(p0x, p1x)
    if lo > c[HL] + margin or hi < -c[HL] - margin:
        return True
    lo, hi = min(p0y, p1y), max(p0y, p1y)
    return lo > c[HW] + margin or hi < -c[HW] - margin


@numba.njit(cache=True, error_model="numpy")
def _first_sample(times: np.ndarray, f0: int, nf: int, tau: float) -> int:
    """``np.searchsorted(times[f0:f0 + nf], tau, 'left')``: interior sample times before ``tau``."""
    j = 0
    while j < nf and times[f0 + j] < tau:
        j += 1
    return j


@numba.njit(cache=True, error_model="numpy")
def _crossing(p0x, p0y, p0z, v0x, v0y, v0z, a0x, a0y, a0z, h, c):  # -> (tau, bool)
    """Instant ``tau`` of the downward plane crossing within ``h`` from the local quadratic
    at the step start, and whether it is a bounce (in the footprint, moving down)."""
    tau = _hi(_lo(_down_crossing(p0z - c[ZC], v0z, a0z, c), c[ZERO]), h)
    half_tt = c[HALF] * tau * tau
    on = abs(p0x + v0x * tau + half_tt * a0x) <= c[HL]
    on = on and abs(p0y + v0y * tau + half_tt * a0y) <= c[HW]
    return tau, on and v0z + a0z * tau < c[NEG_REST]


@numba.njit(cache=True, error_model="numpy")
def _bounce(p0x, p0y, p0z, v0x, v0y, v0z, a0x, a0y, a0z, h, t_in, f0, nf, c, op, ov, b, i):
    """A step of ``h`` that crosses the contact plane: RK4 to the crossing (the root of the
    local quadratic, refined once the same way, then a Taylor move onto it), eq. (2) there if
    the contact point lies in the footprint, RK4 (or the hops) over the rest of the step.
    Writes the interior samples at times ``t_in[f0:f0 + nf]`` into ``op, ov [b, i + 1 + j]``
    (cubic Hermite on their side of the bounce). Returns the state and acceleration at the
    step end, ``tau`` and whether it is a bounce to flag."""
    zc = c[ZC]
    tau0 = _hi(_lo(_down_crossing(p0z - zc, v0z, a0z, c), c[ZERO]), h)
    px, py, pz, vx, vy, vz = _rk4_var(p0x, p0y, p0z, v0x, v0y, v0z, a0x, a0y, a0z, tau0, c)
    ax, ay, az = _acc(vx, vy, vz, c)
    tau = _hi(_lo(tau0 + _down_crossing(pz - zc, vz, az, c), c[ZERO]), h)
    d = tau - tau0
    dd = c[HALF] * d * d
    px, py, pz = px + vx * d + dd * ax, py + vy * d + dd * ay, pz + vz * d + dd * az
    ix, iy, iz = vx + ax * d, vy + ay * d, vz + az * d  # v_in
    on = abs(px) <= c[HL] and abs(py) <= c[HW]
    flag = on and iz < c[NEG_REST]
    if on:
        ux, uy, uz = table_bounce(ix, iy, iz, c[KX], c[KY], c[KZ])  # v_out, eq. (2)
    else:
        ux, uy, uz = ix, iy, iz
    bx, by, bz = _acc(ux, uy, uz, c)  # a_out
    rest_h = h - tau
    ex, ey, ez, wx, wy, wz = _rk4_var(px, py, pz, ux, uy, uz, bx, by, bz, rest_h, c)
    again = on and ez < zc
    if again:
        ex, ey, ez, wx, wy, wz = _hops(px, py, ux, uy, uz, rest_h, c)
    fx, fy, fz = _acc(wx, wy, wz, c)  # a_end
    if nf:
        jx, jy, jz = _acc(ix, iy, iz, c)  # a_in
        t_pre = _lo(tau, c[TINY])
        t_post = _lo(rest_h, c[TINY])
        for j in range(nf):
            t = t_in[f0 + j]
            k = i + 1 + j
            if t < tau:
                w = hermite_weights(_hi(t / t_pre, c[ONE]))
                op[b, k, 0] = hermite(p0x, v0x, px, ix, tau, w)
                op[b, k, 1] = hermite(p0y, v0y, py, iy, tau, w)
                op[b, k, 2] = hermite(p0z, v0z, pz, iz, tau, w)
                ov[b, k, 0] = hermite(v0x, a0x, ix, jx, tau, w)
                ov[b, k, 1] = hermite(v0y, a0y, iy, jy, tau, w)
                ov[b, k, 2] = hermite(v0z, a0z, iz, jz, tau, w)
            elif again:
                sx, sy, sz, qx, qy, qz = _hops(px, py, ux, uy, uz, _lo(t - tau, c[ZERO]), c)
                op[b, k, 0], op[b, k, 1], op[b, k, 2] = sx, sy, sz
                ov[b, k, 0], ov[b, k, 1], ov[b, k, 2] = qx, qy, qz
            else:
                w = hermite_weights(_lo((t - tau) / t_post, c[ZERO]))
                op[b, k, 0] = hermite(px, ux, ex, wx, rest_h, w)
                op[b, k, 1] = hermite(py, uy, ey, wy, rest_h, w)
                op[b, k, 2] = hermite(pz, uz, ez, wz, rest_h, w)
                ov[b, k, 0] = hermite(ux, bx, wx, fx, rest_h, w)
                ov[b, k, 1] = hermite(uy, by, wy, fy, rest_h, w)
                ov[b, k, 2] = hermite(uz, bz, wz, fz, rest_h, w)
    return ex, ey, ez, wx, wy, wz, fx, fy, fz, tau, flag


@numba.njit(cache=True, error_model="numpy")
def integrate(
    pos, vel, c, kind_f, kind_f0, kind_nf, weights, t_flag, t_in, steps, n_samples, left, lazy,
    out_pos, out_vel, bounce,
):  # fmt: skip
    """Predict every ball of ``pos, vel [B, 3]`` over the steps of ``steps`` (step kind
    indices) into ``out_pos, out_vel [B, T, 3]`` and ``bounce [B, T]`` (zeroed by the caller).

    Step kind ``s``: constants ``kind_f[s]`` (``K_*`` columns), interior samples
    ``f0 = kind_f0[s]`` to ``f0 + kind_nf[s]`` of the tables ``weights [F, 4]`` (Hermite
    basis), ``t_flag [F]`` (times for the bounce flags) and ``t_in [F]`` (times for the
    samples of the bounce branch). ``n_samples [S]``: output samples each step ends on.
    ``lazy``: ``left [B]`` counts the bounces still to resolve per ball; past them a bounce
    is flagged (the next one only) and the ball passes the plane.
    """
    zc, plane = c[ZC], c[PLANE]
    grav, drag, two = c[GRAV], c[DRAG], c[TWO]
    n_balls = pos.shape[0]
    st = np.empty((9, BLOCK), dtype=pos.dtype)  # p, v, a of the block's balls
    nxt = np.empty((9, BLOCK), dtype=pos.dtype)  # the same one step later
    todo = np.zeros(BLOCK, dtype=np.int64)
    # Balls in blocks, each block step by step: the plain RK4 steps of a block vectorise;
    # the (rare) crossings are then handled ball by ball.
    for b0 in range(0, n_balls, BLOCK):
        nb = min(BLOCK, n_balls - b0)
        for r in range(nb):
            b = b0 + r
            px, py, pz = pos[b, 0], pos[b, 1], pos[b, 2]
            vx, vy, vz = vel[b, 0], vel[b, 1], vel[b, 2]
            st[0, r], st[1, r], st[2, r], st[3, r], st[4, r], st[5, r] = px, py, pz, vx, vy, vz
            st[6, r], st[7, r], st[8, r] = _acc(vx, vy, vz, c)
            out_pos[b, 0, 0], out_pos[b, 0, 1], out_pos[b, 0, 2] = px, py, pz
            out_vel[b, 0, 0], out_vel[b, 0, 1], out_vel[b, 0, 2] = vx, vy, vz
            todo[r] = left[b] if lazy else 0
        i = 0  # last sample written
        for s in range(steps.shape[0]):
            kd = steps[s]
            h = kind_f[kd, K_H]
            gh, hh2 = kind_f[kd, K_GH], kind_f[kd, K_HH2]
            f0, nf = kind_f0[kd], kind_nf[kd]
            ns = n_samples[s]
            _plain_steps(
                st, nxt, nb, h, kind_f[kd, K_HALF], kind_f[kd, K_H2_6], kind_f[kd, K_H_6],
                grav, drag, two,
            )  # fmt: skip
            for r in range(nb):
                b = b0 + r
                px, py, pz, vx, vy, vz = st[0, r], st[1, r], st[2, r], st[3, r], st[4, r], st[5, r]
                ax, ay, az = st[6, r], st[7, r], st[8, r]
                nx, ny, nz, ux, uy, uz = nxt[0, r], nxt[1, r], nxt[2, r], nxt[3, r], nxt[4, r], nxt[5, r]  # fmt: skip  # noqa: E501
                bx, by, bz = nxt[6, r], nxt[7, r], nxt[8, r]
                for j in range(nf):
                    w = (
                        weights[f0 + j, 0],
                        weights[f0 + j, 1],
                        weights[f0 + j, 2],
                        weights[f0 + j, 3],
                    )
                    k = i + 1 + j
                    out_pos[b, k, 0] = hermite(px, vx, nx, ux, h, w)
                    out_pos[b, k, 1] = hermite(py, vy, ny, uy, h, w)
                    out_pos[b, k, 2] = hermite(pz, vz, nz, uz, h, w)
                    out_vel[b, k, 0] = hermite(vx, ax, ux, bx, h, w)
                    out_vel[b, k, 1] = hermite(vy, ay, uy, by, h, w)
                    out_vel[b, k, 2] = hermite(vz, az, uz, bz, h, w)
                # A crossing whose whole step lies off the footprint is no bounce: the plain
                # step.
                if (
                    pz >= plane
                    and nz < zc
                    and not _surely_off(px, py, vx, vy, vz, nx, ny, gh, hh2, c)
                ):
                    if lazy and todo[r] <= 0:
                        if todo[r] == 0:  # after an unresolved bounce nothing more is flagged
                            tau, flag = _crossing(px, py, pz, vx, vy, vz, ax, ay, az, h, c)
                            if flag:
                                bounce[b, i + 1 + _first_sample(t_flag, f0, nf, tau)] = True
                                todo[r] = -1
                    else:
                        nx, ny, nz, ux, uy, uz, bx, by, bz, tau, flag = _bounce(
                            px, py, pz, vx, vy, vz, ax, ay, az,
                            h, t_in, f0, nf, c, out_pos, out_vel, b, i,
                        )  # fmt: skip
                        if flag:
                            bounce[b, i + 1 + _first_sample(t_flag, f0, nf, tau)] = True
                            todo[r] -= 1
                        nxt[0, r], nxt[1, r], nxt[2, r] = nx, ny, nz
                        nxt[3, r], nxt[4, r], nxt[5, r] = ux, uy, uz
                        nxt[6, r], nxt[7, r], nxt[8, r] = bx, by, bz
                if ns:
                    k = i + ns
                    out_pos[b, k, 0], out_pos[b, k, 1], out_pos[b, k, 2] = nx, ny, nz
                    out_vel[b, k, 0], out_vel[b, k, 1], out_vel[b, k, 2] = ux, uy, uz
            st, nxt = nxt, st
            i += ns


# ---------------------------------------------------------------- plumbing (predict's)
def plain_input(
    pos: object,
    vel: object,
    horizon: object,
    dt: object,
    model: object,
    substeps: object,
    max_step: object,
) -> tuple[np.ndarray, np.ndarray] | None:
    """``pos, vel`` as contiguous numpy arrays if ``predict``'s arguments are the common
    valid case for the CPU kernel (CPU float tensors [B, 3] alike, finite, no autograd;
    Python floats > 0; a BallModel), else None: then the full checks run (and raise their
    errors). Tests of the exact types only: the full checks would be most of predict's
    time at B = 1 (benchmarks/README.md)."""
    if not (
        type(pos) is torch.Tensor
        and type(vel) is torch.Tensor
        and pos.is_cpu
        and vel.is_cpu
        and pos.dtype in _KERNEL_DTYPES
        and vel.dtype is pos.dtype
        and not pos.requires_grad
        and not vel.requires_grad
        and pos.ndim == 2
        and pos.shape[1] == 3
        and vel.shape == pos.shape
        and type(horizon) is float
        and type(dt) is float
        and type(max_step) is float
        and 0.0 < horizon < math.inf  # False for NaN
        and 0.0 < dt < math.inf
        and 0.0 < max_step < math.inf
        and type(model) is BallModel
        and (substeps is None or (type(substeps) is int and substeps >= 1))
    ):
        return None
    p, v = np.ascontiguousarray(pos.numpy()), np.ascontiguousarray(vel.numpy())
    return (p, v) if all_finite(p, v) else None


_KERNEL_DTYPES = (torch.float32, torch.float64)


def check_resolve(resolve: object, b: int) -> np.ndarray:
    """``predict``'s ``resolve`` (an int or [B] ints >= 0) as contiguous int64 [B];
    numpy (cheaper than torch's ops on a few entries)."""
    if isinstance(resolve, torch.Tensor):
        resolve = resolve.detach().cpu().numpy()
    resolve = np.asarray(resolve).astype(np.int64)
    if resolve.ndim > 1 or (resolve.ndim == 1 and resolve.shape[0] != b):
        raise ValueError(f"resolve: expected an int or [{b}], got shape {list(resolve.shape)}")
    if bool((resolve < 0).any()):
        raise ValueError("resolve: must be >= 0")
    return np.ascontiguousarray(np.broadcast_to(resolve, (b,)))


@functools.lru_cache(maxsize=64)
def _kernel_constants(model: BallModel, dtype: np.dtype) -> np.ndarray:
    """The constants vector ``c`` of the kernel (the indices above), in ``dtype``: computed
    in float64 like the Python floats of the torch loop, then rounded."""
    from ttrl.physics.flight import _PLANE_SLACK, _REST_SPEED

    zc, gm, tab = model.contact_height, model.gravity, model.table
    values = {
        ZERO: 0.0,
        HALF: 0.5,
        ONE: 1.0,
        TWO: 2.0,
        THREE: 3.0,
        SIX: 6.0,
        TINY: 1e-30,
        DRAG: model.drag,
        GRAV: gm,
        GZ: -gm,
        ZC: zc,
        PLANE: zc - _PLANE_SLACK,
        HL: tab.half_length,
        HW: tab.half_width,
        NEG_REST: -_REST_SPEED,
        KX: model.k_table[0],
        KY: model.k_table[1],
        KZ: model.k_table[2],
        BELOW_ONE: 1.0 - 1e-6,
        HALF_G: 0.5 * gm,
        MARGIN: 1e-6,
    }
    c = np.empty(N_CONSTANTS, dtype=dtype)
    for i, x in values.items():
        c[i] = x
    c.flags.writeable = False  # shared by every call (cached)
    return c


@functools.lru_cache(maxsize=256)
def _kernel_plan(
    n_out: int, dt: float, substeps: int | None, max_step: float, gravity: float, dtype: np.dtype
) -> tuple[np.ndarray, ...]:
    """``flight._schedule`` as the kernel's tables: the distinct step kinds ``(h, fracs)``
    with their constants and interior-sample tables, and per step its kind and the samples it
    ends on (see :func:`integrate`)."""
    from ttrl.physics.flight import _schedule

    kinds: dict[tuple[float, tuple[float, ...]], int] = {}
    steps, n_samples = [], []
    for h, fracs, n in _schedule(n_out, dt, substeps, max_step):
        steps.append(kinds.setdefault((h, fracs), len(kinds)))
        n_samples.append(n)
    kind_f = np.empty((len(kinds), 6), dtype=dtype)
    kind_f0 = np.empty(len(kinds), dtype=np.int64)
    kind_nf = np.empty(len(kinds), dtype=np.int64)
    weights, t_flag, t_in = [], [], []
    for (h, fracs), j in kinds.items():
        kind_f[j] = (h, 0.5 * h, h * h / 6.0, h / 6.0, gravity * h, 0.5 * h * h)
        kind_f0[j], kind_nf[j] = len(t_flag), len(fracs)
        weights += [hermite_weights(f) for f in fracs]
        t_flag += [f * h for f in fracs]  # rounded from float64, as the flags' times were
        # The bounce branch's sample times: fractions and h rounded first, then multiplied.
        t_in += list(np.asarray(fracs, dtype=dtype) * dtype.type(h))
    tables = (
        kind_f,
        kind_f0,
        kind_nf,
        np.asarray(weights, dtype=dtype).reshape(-1, 4),
        np.asarray(t_flag, dtype=dtype),
        np.asarray(t_in, dtype=dtype),
        np.asarray(steps, dtype=np.int64),
        np.asarray(n_samples, dtype=np.int64),
    )
    for x in tables:
        x.flags.writeable = False  # shared by every call (cached)
    return tables


def integrate_cpu(
    p: np.ndarray,
    v: np.ndarray,
    n_out: int,
    dt: float,
    substeps: int | None,
    max_step: float,
    model: BallModel,
    resolve: np.ndarray | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The torch loop of :func:`ttrl.physics.predict` by the compiled kernel
    (:func:`integrate`: the same steps per ball in scalar code, written straight into the
    batch-major outputs) on contiguous ``p, v [B, 3]``: ``(t, pos, vel, bounce)`` of a
    ``BallTrajectory``. ``resolve``: see ``predict``."""
    b = p.shape[0]
    tables, t, no_left = _kernel_inputs(model, n_out, dt, substeps, max_step, p.dtype)
    lazy = resolve is not None
    # numpy allocations (wrapped without copies): cheaper per call than torch's.
    out_pos = np.empty((b, n_out, 3), dtype=p.dtype)
    out_vel = np.empty((b, n_out, 3), dtype=p.dtype)
    bounce = np.zeros((b, n_out), dtype=np.bool_)
    integrate(
        p, v, *tables, resolve if lazy else no_left, lazy, out_pos, out_vel, bounce
    )  # fmt: skip
    return (
        torch.from_numpy(t.copy()),  # a copy: the caller may write into it
        torch.from_numpy(out_pos),
        torch.from_numpy(out_vel),
        torch.from_numpy(bounce),
    )


@functools.lru_cache(maxsize=256)
def _kernel_inputs(
    model: BallModel,
    n_out: int,
    dt: float,
    substeps: int | None,
    max_step: float,
    dtype: np.dtype,
) -> tuple[tuple[np.ndarray, ...], np.ndarray, np.ndarray]:
    """What a CPU kernel call takes that does not depend on the balls, per setting (one
    cache look-up per call; BallModel and its Table are frozen, so no entry goes stale):
    the kernel's constants and tables (its argument order), the sample times ``t [T]`` and
    an empty ``left`` for calls without ``resolve`` (the kernel does not write it)."""
    c = _kernel_constants(model, dtype)
    plan = _kernel_plan(n_out, dt, substeps, max_step, model.gravity, dtype)
    t = np.arange(n_out, dtype=dtype) * dt  # as torch.arange(n_out) * dt: dt rounded first
    t.flags.writeable = False  # shared by every call (cached; copied out)
    return (c, *plan), t, np.zeros(0, dtype=np.int64)


@numba.njit(cache=True, error_model="numpy")
def all_finite(pos: np.ndarray, vel: np.ndarray) -> bool:
    """True if ``pos, vel [B, 3]`` hold no NaN or inf: predict's fast path tests its input
    here (cheaper than numpy's test per array)."""
    for b in range(pos.shape[0]):
        for j in range(3):
            if not (np.isfinite(pos[b, j]) and np.isfinite(vel[b, j])):
                return False
    return True


refresh_kernel_caches(globals())
