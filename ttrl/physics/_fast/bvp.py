"""Compiled CPU kernels of :func:`ttrl.physics.solve_bvp` (numba): the shots, and the whole solve.

Each kernel runs plain scalar loops per row with the algorithm of ``bvp.py``'s torch loop and
the maths of :mod:`ttrl.physics.dynamics` compiled in (the acceleration of eq. 1 and its
velocity derivative for the forward sensitivities); tested against the torch loop to a
tolerance (``tests/physics/test_ball_bvp_kernels.py``). ``error_model="numpy"`` gives IEEE
results where Python would raise (no exception can stop a batch midway). Numbers come in as
arrays of the working dtype (``c`` below) because a Python float literal would promote
float32 arithmetic to float64 in numba.

Constants ``c`` [7], the working dtype: ``(C_d, 0.5, 6.0, 2.0, 0.01, largest finite, gravity)``
(0.01: the squared chord-step contraction of ``bvp._SLOW``).
"""

from __future__ import annotations

import numba
import numpy as np
import torch

from ttrl.numerics.dispatch import refresh_kernel_caches
from ttrl.physics.dynamics import acceleration, force_acceleration_tangent
from ttrl.physics.model import BallModel

_DRAG, _HALF, _SIX, _TWO, _SLOW2, _BIG, _GRAV = range(7)


@numba.njit(cache=True, error_model="numpy")
def _fly_cols(x0, x1, x2, v0, v1, v2, hv, m, c, steps):  # noqa: ANN001, ANN202
    """x(T) of the first ``m`` rows held component by component (``x0 .. v2``, ``hv``: 1-D
    arrays, the state updated in place): ``_fly_x`` of bvp.py on scalars.

    The row loop is inside the step loop and every component is its own contiguous array,
    so LLVM vectorises the rows (faster than finishing one row before the next).
    """
    drag, grav, two, half, six = c[_DRAG], c[_GRAV], c[_TWO], c[_HALF], c[_SIX]
    for _ in range(steps):
        for b in range(m):
            h = hv[b]
            half_v, sixth_v = half * h, h / six
            p0, p1, p2 = v0[b], v1[b], v2[b]
            a10, a11, a12 = acceleration(p0, p1, p2, grav, drag)
            u0, u1, u2 = p0 + half_v * a10, p1 + half_v * a11, p2 + half_v * a12
            a20, a21, a22 = acceleration(u0, u1, u2, grav, drag)
            w0, w1, w2 = p0 + half_v * a20, p1 + half_v * a21, p2 + half_v * a22
            a30, a31, a32 = acceleration(w0, w1, w2, grav, drag)
            z0, z1, z2 = p0 + h * a30, p1 + h * a31, p2 + h * a32
            a40, a41, a42 = acceleration(z0, z1, z2, grav, drag)
            x0[b] = x0[b] + sixth_v * ((p0 + z0) + two * (u0 + w0))
            x1[b] = x1[b] + sixth_v * ((p1 + z1) + two * (u1 + w1))
            x2[b] = x2[b] + sixth_v * ((p2 + z2) + two * (u2 + w2))
            v0[b] = p0 + sixth_v * ((a10 + a40) + two * (a20 + a30))
            v1[b] = p1 + sixth_v * ((a11 + a41) + two * (a21 + a31))
            v2[b] = p2 + sixth_v * ((a12 + a42) + two * (a22 + a32))


@numba.njit(cache=True, error_model="numpy")
def _deriv(v0, v1, v2, s, ds, c):  # noqa: ANN001, ANN202
    """Eq. (1)'s acceleration at ``v`` (returned) and ``dS/dt = J S`` [9] of ``S`` [9] into
    ``ds`` (row-major ``S[i, j] = dv_i/dv0_j``, ``J`` the acceleration's velocity derivative,
    gravity's being 0)."""
    drag = c[_DRAG]
    for j in range(3):
        ds[j], ds[3 + j], ds[6 + j] = force_acceleration_tangent(
            v0, v1, v2, s[j], s[3 + j], s[6 + j], drag
        )
    return acceleration(v0, v1, v2, c[_GRAV], drag)


@numba.njit(cache=True, error_model="numpy")
def _shoot_row(p, v, h, c, steps, out_x, out_s, work):  # noqa: ANN001, ANN202
    """x(T) [3] and S = dx(T)/dv0 [3, 3] of one row into ``out_x, out_s``: ``_shoot_x`` of
    bvp.py on scalars; ``work`` [8, 9] scratch."""
    two = c[_TWO]
    half_v, sixth_v = c[_HALF] * h, h / c[_SIX]
    sv, sv2, sv3, sv4 = work[0], work[1], work[2], work[3]
    s1, s2, s3, s4 = work[4], work[5], work[6], work[7]
    sx = out_s.reshape(9)
    for k in range(9):
        sx[k] = 0.0
        sv[k] = 1.0 if k % 4 == 0 else 0.0
    x0, x1, x2 = p[0], p[1], p[2]
    v0, v1, v2 = v[0], v[1], v[2]
    for _ in range(steps):
        a10, a11, a12 = _deriv(v0, v1, v2, sv, s1, c)
        u0, u1, u2 = v0 + half_v * a10, v1 + half_v * a11, v2 + half_v * a12
        for k in range(9):
            sv2[k] = sv[k] + half_v * s1[k]
        a20, a21, a22 = _deriv(u0, u1, u2, sv2, s2, c)
        w0, w1, w2 = v0 + half_v * a20, v1 + half_v * a21, v2 + half_v * a22
        for k in range(9):
            sv3[k] = sv[k] + half_v * s2[k]
        a30, a31, a32 = _deriv(w0, w1, w2, sv3, s3, c)
        z0, z1, z2 = v0 + h * a30, v1 + h * a31, v2 + h * a32
        for k in range(9):
            sv4[k] = sv[k] + h * s3[k]
        a40, a41, a42 = _deriv(z0, z1, z2, sv4, s4, c)
        x0 = x0 + sixth_v * ((v0 + z0) + two * (u0 + w0))
        x1 = x1 + sixth_v * ((v1 + z1) + two * (u1 + w1))
        x2 = x2 + sixth_v * ((v2 + z2) + two * (u2 + w2))
        for k in range(9):
            sx[k] = sx[k] + sixth_v * ((sv[k] + sv4[k]) + two * (sv2[k] + sv3[k]))
        v0 = v0 + sixth_v * ((a10 + a40) + two * (a20 + a30))
        v1 = v1 + sixth_v * ((a11 + a41) + two * (a21 + a31))
        v2 = v2 + sixth_v * ((a12 + a42) + two * (a22 + a32))
        for k in range(9):
            sv[k] = sv[k] + sixth_v * ((s1[k] + s4[k]) + two * (s2[k] + s3[k]))
    out_x[0], out_x[1], out_x[2] = x0, x1, x2


@numba.njit(cache=True, error_model="numpy")
def fly(start, vel, h, c, steps):  # noqa: ANN001, ANN201
    """x(T) [B, 3] from ``start, vel`` [B, 3], steps ``h`` [B] (no sensitivities)."""
    n = start.shape[0]
    cols = np.empty((6, n), start.dtype)
    for i in range(3):
        cols[i] = start[:, i]
        cols[3 + i] = vel[:, i]
    _fly_cols(cols[0], cols[1], cols[2], cols[3], cols[4], cols[5], h, n, c, steps)
    return np.ascontiguousarray(cols[:3].T)


@numba.njit(cache=True, error_model="numpy")
def shoot(start, vel, h, c, steps):  # noqa: ANN001, ANN201
    """x(T) [B, 3] and S = dx(T)/dv0 [B, 3, 3] from ``start, vel`` [B, 3], ``h`` [B]."""
    n = start.shape[0]
    out_x = np.empty_like(start)
    out_s = np.empty((n, 3, 3), start.dtype)
    work = np.empty((8, 9), start.dtype)
    for b in range(n):
        _shoot_row(start[b], vel[b], h[b], c, steps, out_x[b], out_s[b], work)
    return out_x, out_s


@numba.njit(cache=True, error_model="numpy")
def _sq_norm3(a0, a1, a2):  # noqa: ANN001, ANN202
    """|a|^2 of a 3-vector, as ``bvp._sq_norm3``."""
    return (a0 * a0 + a1 * a1) + a2 * a2


@numba.njit(cache=True, error_model="numpy")
def _clean(a, big):  # noqa: ANN001, ANN202
    """``torch.nan_to_num`` of a scalar: NaN -> 0, +-inf -> +-largest finite."""
    if np.isnan(a):
        return big - big
    if a > big:
        return big
    if a < -big:
        return -big
    return a


@numba.njit(cache=True, error_model="numpy")
def _solve3(a, r, out):  # noqa: ANN001, ANN202
    """Solves ``a x = r`` (``a`` [3, 3], overwritten by its LU factors; ``r`` [3]) into
    ``out`` [3] by Gaussian elimination with partial pivoting (LAPACK getrf's pivot choice,
    division by the pivot rather than its reciprocal); False (as getrf's info > 0) when a
    pivot is exactly zero. ``bvp._solve3`` repeats these operations on torch tensors."""
    for i in range(3):
        out[i] = r[i]
    for k in range(3):
        p = k
        m = abs(a[k, k])
        for i in range(k + 1, 3):
            if abs(a[i, k]) > m:  # the first largest, as idamax
                m = abs(a[i, k])
                p = i
        if a[p, k] == 0.0:
            return False
        if p != k:
            for j in range(3):
                a[k, j], a[p, j] = a[p, j], a[k, j]
            out[k], out[p] = out[p], out[k]
        for i in range(k + 1, 3):
            a[i, k] = a[i, k] / a[k, k]
            for j in range(k + 1, 3):
                a[i, j] = a[i, j] - a[i, k] * a[k, j]
            out[i] = out[i] - a[i, k] * out[k]
    for i in range(2, -1, -1):
        for j in range(i + 1, 3):
            out[i] = out[i] - a[i, j] * out[j]
        out[i] = out[i] / a[i, i]
    return True


@numba.njit(cache=True, error_model="numpy")
def solve(start, target, h, vel, c, steps, max_iter, tol2, max_speed2, min_scale):  # noqa: ANN001, ANN201
    """``solve_bvp``'s Newton/chord/line-search state machine, every row in one kernel.

    The rows advance in lockstep, iteration by iteration, so each one takes the batched
    loop's decisions (that loop stops for all rows once none is active, which a row
    waiting for a usable step notices). Shots are :func:`_shoot_row` / :func:`_fly_cols`,
    the 3 x 3 steps :func:`_solve3` (``bvp._solve3`` in the same order). Misses are
    compared squared (``tol2``, ``max_speed2``: the squared tolerance [m^2] and speed
    bound). Returns ``(best_vel [B, 3], best squared miss [B])``; ``vel`` [B, 3] is the
    initial guess.
    """
    n = start.shape[0]
    big, slow2, half = c[_BIG], c[_SLOW2], c[_HALF]
    inf = big * c[_TWO]  # overflows to inf of the working dtype
    one = half + half
    best_vel = vel.copy()
    vel = vel.copy()
    best_err = np.full(n, inf, start.dtype)
    direction = np.zeros_like(vel)
    scale = np.ones(n, start.dtype)
    shoot = np.ones(n, np.bool_)
    fresh = np.ones(n, np.bool_)
    regrab = np.zeros(n, np.bool_)
    newton = np.ones(n, np.bool_)
    active = np.zeros(n, np.bool_)
    fail = np.zeros(n, np.bool_)
    tries = np.zeros(n, np.int64)
    jac_best = np.zeros((n, 3, 3), start.dtype)
    for b in range(n):
        for i in range(3):
            jac_best[b, i, i] = one
    xs = np.empty((n, 3), start.dtype)  # this iteration's shots
    ss = np.empty((n, 3, 3), start.dtype)
    cols = np.empty((7, n), start.dtype)  # the shots without S, component by component
    rows = np.empty(n, np.int64)
    work = np.empty((8, 9), start.dtype)
    jac = np.empty((3, 3), start.dtype)
    resid = np.empty(3, start.dtype)
    step = np.empty(3, start.dtype)
    for _ in range(2 * max_iter + 2):  # re-shots of a best iterate do not count as tries
        m = 0
        for b in range(n):
            if shoot[b] and fresh[b]:
                _shoot_row(start[b], vel[b], h[b], c, steps, xs[b], ss[b], work)
            elif shoot[b]:
                rows[m] = b
                for i in range(3):
                    cols[i, m] = start[b, i]
                    cols[3 + i, m] = vel[b, i]
                cols[6, m] = h[b]
                m += 1
        _fly_cols(cols[0], cols[1], cols[2], cols[3], cols[4], cols[5], cols[6], m, c, steps)
        for k in range(m):
            for i in range(3):
                xs[rows[k], i] = cols[i, k]
        any_active = False
        for b in range(n):
            new_dir = good = False
            fail[b] = False
            if shoot[b]:
                sens = fresh[b]
                x, sx = xs[b], ss[b]
                for i in range(3):
                    resid[i] = x[i] - target[b, i]
                err_i = _sq_norm3(resid[0], resid[1], resid[2])  # squared, as best_err
                speed2 = _sq_norm3(vel[b, 0], vel[b, 1], vel[b, 2])
                err = err_i if np.isfinite(err_i) and speed2 <= max_speed2 else inf
                better = err < best_err[b]
                again = regrab[b]
                if not again:
                    tries[b] += 1
                slow = better and not sens and err_i > slow2 * best_err[b]
                failed = not better and not again and not newton[b]
                if better:
                    best_err[b] = err
                    for i in range(3):
                        best_vel[b, i] = vel[b, i]
                at_best = better or again
                if sens and at_best:
                    for i in range(3):
                        for j in range(3):
                            jac_best[b, i, j] = _clean(sx[i, j], big)
                if at_best:
                    newton[b] = sens
                fresh[b] = failed or slow
                if at_best:
                    for i in range(3):
                        resid[i] = _clean(resid[i], big)
                        for j in range(3):
                            jac[i, j] = jac_best[b, i, j]
                    good = _solve3(jac, resid, step)
                    good = good and np.isfinite(step[0]) and np.isfinite(step[1])
                    good = good and np.isfinite(step[2])
                    if good:
                        for i in range(3):
                            direction[b, i] = step[i]
                fail[b] = failed
                new_dir = at_best
            scale[b] = one if new_dir else half * scale[b]
            act = best_err[b] > tol2 and (scale[b] >= min_scale or fail[b])
            act = act and not (new_dir and not good) and tries[b] <= max_iter
            active[b] = act
            any_active = any_active or act
        if not any_active:
            break
        for b in range(n):
            move = active[b] and not fail[b]
            for i in range(3):
                if move:
                    vel[b, i] = best_vel[b, i] - scale[b] * direction[b, i]
                else:
                    vel[b, i] = best_vel[b, i]
            regrab[b] = fail[b]
            shoot[b] = active[b]
    return best_vel, best_err


# ---------------------------------------------------------------- plumbing (solve_bvp's)
def constants(model: BallModel, dtype: torch.dtype, slow: float) -> np.ndarray:
    """The constants ``c`` [7] in ``dtype`` (``slow``: ``bvp._SLOW``)."""
    np_dtype = np.float64 if dtype == torch.float64 else np.float32
    big = np.finfo(np_dtype).max
    return np.array([model.drag, 0.5, 6.0, 2.0, slow**2, big, model.gravity], dtype=np_dtype)


def shots(
    start: torch.Tensor,
    vel: torch.Tensor,
    h: torch.Tensor,
    model: BallModel,
    steps: int,
    sensitivities: bool,
    slow: float,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``bvp._shoot`` by :func:`shoot` / :func:`fly` (CPU tensors without autograd)."""
    args = (
        *(t.detach().contiguous().numpy() for t in (start, vel, h.reshape(-1))),
        constants(model, start.dtype, slow),
        steps,
    )
    if not sensitivities:
        return torch.from_numpy(fly(*args)), None
    xs, sxs = shoot(*args)
    return torch.from_numpy(xs), torch.from_numpy(sxs)


def newton(
    start: torch.Tensor,
    target: torch.Tensor,
    h: torch.Tensor,
    vel: torch.Tensor,
    model: BallModel,
    steps: int,
    max_iter: int,
    tol: float,
    max_speed: float,
    min_scale: float,
    slow: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``bvp._newton_torch`` by :func:`solve` (CPU tensors without autograd): ~20
    iterations of a few dozen small torch ops would cost more than the shots."""
    arrays = [t.detach().contiguous().numpy() for t in (start, target, h.reshape(-1), vel)]
    dtype = arrays[0].dtype
    best_vel, best_err = solve(
        *arrays,
        constants(model, start.dtype, slow),
        steps,
        max_iter,
        dtype.type(tol * tol),
        dtype.type(max_speed**2),
        dtype.type(min_scale),
    )
    return torch.from_numpy(best_vel), torch.from_numpy(best_err <= dtype.type(tol * tol))


refresh_kernel_caches(globals())
