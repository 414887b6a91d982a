"""phi_bvp of section III-B: the launch velocity that takes the ball to a target in a given time."""

from __future__ import annotations

import numpy as np
import torch

from ttrl.physics import _bvp_kernels
from ttrl.physics._checks import (
    check_batch,
    check_like,
    check_model,
    check_positive,
    check_positive_int,
    check_tensor,
)
from ttrl.physics.model import BallModel

# Launch speeds above this [m/s] mean Newton diverged (a table-tennis ball never gets near).
_MAX_SPEED = 1e3
# The dtypes solve_bvp takes (and its compiled CPU kernels run).
_KERNEL_DTYPES = (torch.float32, torch.float64)
# A chord step that shrinks the miss less than this factor asks for fresh sensitivities.
_SLOW = 0.1
# Smallest line-search step fraction before a row gives up.
_MIN_SCALE = 1.0 / 256


def _shoot(
    start: torch.Tensor,
    vel: torch.Tensor,
    h: torch.Tensor,
    steps: int,
    model: BallModel,
    sensitivities: bool = True,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """RK4 of eq. (1) with forward sensitivities; returns (x(T) [B, 3], dx(T)/dv0 [B, 3, 3]),
    or ``(x(T), None)`` without ``sensitivities`` (the same x(T), a third of the work).

    RK4 applied to the variational equations is the exact derivative of the RK4 map, so
    Newton converges quadratically to the discrete solution. The sensitivity ``S`` moves
    by ``d(acc)/d(vel) S = -C_d (|v| S + v (v^T S) / |v|)``, formed without the 3 x 3
    Jacobian; component-major ``[3, B]`` / ``[3, 3, B]`` layout keeps every op one
    contiguous elementwise kernel (a trailing dim of 3 is several times slower on CPU).
    On the CPU without autograd the loop runs in the compiled kernels of
    :mod:`ttrl.physics._bvp_kernels`: the numpy operators of :func:`_shoot_x` in the same
    order on scalars (the same x(T) and S bit for bit), without the ~2 us per array
    operation that dominates at these sizes.
    """
    grad = torch.is_grad_enabled() and (start.requires_grad or vel.requires_grad)
    if start.device.type == "cpu" and not grad and start.dtype in _KERNEL_DTYPES:
        args = (
            *(t.detach().contiguous().numpy() for t in (start, vel, h.reshape(-1))),
            model.gravity_vector(start).numpy(),
            _kernel_constants(model, start.dtype),
            steps,
        )
        if not sensitivities:
            return torch.from_numpy(_bvp_kernels.fly(*args)), None
        xs, sxs = _bvp_kernels.shoot(*args)
        return torch.from_numpy(xs), torch.from_numpy(sxs)
    b = start.shape[0]
    x, v = start.T.contiguous(), vel.T.contiguous()  # [3, B]
    hv = h.reshape(1, b)  # [1, B]
    g = model.gravity_vector(start).unsqueeze(-1)  # [3, 1]
    if not sensitivities:
        return _fly_x(x, v, hv, g, steps, model.drag, torch).T, None
    eye = torch.eye(3, dtype=start.dtype, device=start.device).unsqueeze(-1)
    xs, sxs = _shoot_x(x, v, hv, g, eye, steps, model.drag, torch)
    return xs.T, sxs.permute(2, 0, 1)


def _kernel_constants(model: BallModel, dtype: torch.dtype) -> np.ndarray:
    """The constants of :mod:`ttrl.physics._bvp_kernels` [7] in ``dtype``."""
    np_dtype = np.float64 if dtype == torch.float64 else np.float32
    big = np.finfo(np_dtype).max
    return np.array([-model.drag, 0.5, 6.0, 2.0, 1e-12, _SLOW**2, big], dtype=np_dtype)


def _fly_x(x, v, hv, g, steps: int, cd: float, xp):
    """:func:`_shoot_x` without the sensitivities (the same operators on ``x, v``)."""
    keep = {"keepdims": True} if xp is np else {"keepdim": True}
    half_v, sixth_v = 0.5 * hv, hv / 6.0

    def acc(vel_):
        return g + (-cd * xp.sqrt((vel_ * vel_).sum(0, **keep))) * vel_

    for _ in range(steps):
        a1 = acc(v)
        v2 = v + half_v * a1
        a2 = acc(v2)
        v3 = v + half_v * a2
        a3 = acc(v3)
        v4 = v + hv * a3
        a4 = acc(v4)
        x = x + sixth_v * ((v + v4) + 2.0 * (v2 + v3))
        v = v + sixth_v * ((a1 + a4) + 2.0 * (a2 + a3))
    return x


def _shoot_x(x, v, hv, g, eye, steps: int, cd: float, xp):
    """The loop of :func:`_shoot` on component-major ``x, v [3, B]`` (``hv [1, B]``,
    ``g [3, 1]``, ``eye [3, 3, 1]``) for ``xp`` = torch or numpy; ``(x [3, B], S [3, 3, B])``."""
    sx = 0.0 * eye * v[None]  # [3, 3, B] zeros
    sv = eye + sx
    hs = hv[None]  # [1, 1, B]
    keep = {"keepdims": True} if xp is np else {"keepdim": True}
    half_v, half_s, sixth_v, sixth_s = 0.5 * hv, 0.5 * hs, hv / 6.0, hs / 6.0

    def deriv(vel_, s_):
        speed = xp.sqrt((vel_ * vel_).sum(0, **keep))  # [1, B]
        ns = -cd * speed
        acc = g + ns * vel_
        # -C_d (v^T S) / |v| in one contraction, scaled on the small [1, 3, B] side.
        floor = np.maximum(speed, 1e-12) if xp is np else speed.clamp_min(1e-12)
        w = xp.einsum("ib,ijb->jb", vel_, s_)[None] * (-cd / floor)[None]
        return acc, ns[None] * s_ + vel_[:, None] * w

    for _ in range(steps):
        a1, s1 = deriv(v, sv)
        v2, sv2 = v + half_v * a1, sv + half_s * s1
        a2, s2 = deriv(v2, sv2)
        v3, sv3 = v + half_v * a2, sv + half_s * s2
        a3, s3 = deriv(v3, sv3)
        v4, sv4 = v + hv * a3, sv + hs * s3
        a4, s4 = deriv(v4, sv4)
        x = x + sixth_v * ((v + v4) + 2.0 * (v2 + v3))
        sx = sx + sixth_s * ((sv + sv4) + 2.0 * (sv2 + sv3))
        v = v + sixth_v * ((a1 + a4) + 2.0 * (a2 + a3))
        sv = sv + sixth_s * ((s1 + s4) + 2.0 * (s2 + s3))
    return x, sx


def solve_bvp(
    start: torch.Tensor,
    target: torch.Tensor,
    flight_time: torch.Tensor,
    model: BallModel,
    *,
    steps: int = 100,
    max_iter: int = 20,
    tol: float | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """phi_bvp (III-B): launch velocity taking the ball from ``start`` to ``target`` in free flight.

    Batched Newton shooting on eq. (1) (no bounce), started from the drag-free ballistic
    solution with a first-order drag correction, Jacobian by forward sensitivity (exact for
    the RK4 map), with a per-row backtracking line search (a row whose trial step does not
    reduce the miss halves its step instead of diverging). A row keeps its last Jacobian
    while that contracts the miss at least tenfold per step (chord steps: shots without
    sensitivities cost a third); a slower or failed step gets a fresh one. On the CPU
    without autograd the whole loop runs in one compiled kernel
    (``ttrl.physics._bvp_kernels.solve``: the same operations row by row, the same result
    as the batched torch loop bit for bit on the CPU); GPUs and autograd callers run the
    torch loop.

    Args:
        start: launch positions ``b_h`` [B, 3] [m], world frame.
        target: target positions ``b_tgt`` [B, 3] [m], world frame.
        flight_time: ``T_tgt`` [B] [s], > 0.
        model: the ball model (gravity, drag).
        steps: RK4 steps per flight (each row's time split evenly).
        max_iter: shooting evaluations after the initial guess, at most (re-evaluations of
            a best iterate for fresh sensitivities not counted).
        tol: a row is converged when its end point is within ``tol`` [m] of the target;
            default 1e-6 m in float64, 1e-4 m in float32.

    Returns:
        ``(vel [B, 3] [m/s], converged [B] bool)``, dtype/device of ``start``. Rows that do
        not converge keep their best iterate and get ``converged = False``; no exception is
        raised for them (only for bad input).

    Raises:
        ValueError: naming the argument, for wrong shapes/dtypes (float32 and float64 only),
            NaN/inf, ``flight_time <= 0``.
    """
    start = check_tensor("start", start, (None, 3))
    target = check_tensor("target", target, (None, 3))
    flight_time = check_tensor("flight_time", flight_time, (None,))
    names = ("start", "target", "flight_time")
    check_like(names, (start, target, flight_time))
    check_batch(names, (start, target, flight_time))
    if start.dtype not in _KERNEL_DTYPES:  # no LU in half precision on either device
        raise ValueError(f"start: expected float32 or float64, got {start.dtype}")
    if not bool((flight_time > 0).all()):
        raise ValueError("flight_time: must be > 0")
    model = check_model(model)
    steps = check_positive_int("steps", steps)
    max_iter = check_positive_int("max_iter", max_iter)
    if tol is None:
        tol = 1e-4 if start.dtype == torch.float32 else 1e-6
    tol = check_positive("tol", tol)

    h = (flight_time / steps).unsqueeze(-1)  # [B, 1]
    g = model.gravity_vector(start)
    ft = flight_time.unsqueeze(-1)
    vel = (target - start) / ft - 0.5 * g * ft  # exact without drag
    # First-order drag correction of the guess: drag takes about C_d |v| v t of velocity by
    # time t; 0.4 T of it (measured on the launch ranges) halves the guess's miss.
    corrected = vel + (0.4 * model.drag) * vel.norm(dim=-1, keepdim=True) * vel * ft
    vel = torch.where(torch.isfinite(corrected), corrected, vel)
    grad = torch.is_grad_enabled() and any(t.requires_grad for t in (start, target, h))
    if start.device.type == "cpu" and not grad:
        return _newton_kernel(start, target, h, vel, model, steps, max_iter, tol)
    return _newton_torch(start, target, h, vel, model, steps, max_iter, tol)


def _newton_kernel(
    start: torch.Tensor,
    target: torch.Tensor,
    h: torch.Tensor,
    vel: torch.Tensor,
    model: BallModel,
    steps: int,
    max_iter: int,
    tol: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`_newton_torch` in one compiled CPU kernel (float32/float64, no autograd):
    ~20 iterations of a few dozen small torch ops cost more than the shots themselves."""
    arrays = [t.detach().contiguous().numpy() for t in (start, target, h.reshape(-1), vel)]
    dtype = arrays[0].dtype
    best_vel, best_err = _bvp_kernels.solve(
        *arrays,
        model.gravity_vector(start).numpy(),
        _kernel_constants(model, start.dtype),
        steps,
        max_iter,
        dtype.type(tol * tol),
        dtype.type(_MAX_SPEED**2),
        dtype.type(_MIN_SCALE),
    )
    return torch.from_numpy(best_vel), torch.from_numpy(best_err <= dtype.type(tol * tol))


def _sq_norm3(a: torch.Tensor) -> torch.Tensor:
    """|a|^2 [N] of ``a`` [N, 3] in the CPU kernel's order of operations. The loops compare
    squared misses: torch's norm fuses multiply-adds and its float32 square root is not
    always correctly rounded, either of which would let the two loops decide differently."""
    return (a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1]) + a[:, 2] * a[:, 2]


def _solve3(a: torch.Tensor, r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Solves ``a x = r`` for ``a`` [N, 3, 3], ``r`` [N, 3]: ``(x [N, 3], solved [N])``,
    ``solved`` False where a pivot is exactly zero (LAPACK getrf's ``info > 0``).

    Gaussian elimination with partial pivoting, elementwise and in the order of the CPU
    kernel's ``_solve3`` (ttrl.physics._bvp_kernels) rather than ``torch.linalg.solve``:
    the two loops then take the same steps bit for bit on the CPU, where LAPACK's last
    bits would steer float32 rows near the tolerance to different converged flags.
    """
    rows = [a[:, i] for i in range(3)]  # [N, 3] each
    rhs = [r[:, i] for i in range(3)]  # [N] each
    solved = torch.ones_like(r[:, 0], dtype=torch.bool)
    for k in range(3):
        pivot, best = torch.zeros_like(solved, dtype=torch.long) + k, rows[k][:, k].abs()
        for i in range(k + 1, 3):  # the first largest |a_ik|, as idamax (NaN never wins)
            cand = rows[i][:, k].abs()
            wins = cand > best
            pivot, best = torch.where(wins, i, pivot), torch.where(wins, cand, best)
        for i in range(k + 1, 3):
            swap = pivot == i
            rows[k], rows[i] = (
                torch.where(swap[:, None], rows[i], rows[k]),
                torch.where(swap[:, None], rows[k], rows[i]),
            )
            rhs[k], rhs[i] = torch.where(swap, rhs[i], rhs[k]), torch.where(swap, rhs[k], rhs[i])
        solved = solved & (rows[k][:, k] != 0)
        for i in range(k + 1, 3):
            factor = rows[i][:, k] / rows[k][:, k]
            rows[i] = rows[i] - factor[:, None] * rows[k]  # columns <= k are not read again
            rhs[i] = rhs[i] - factor * rhs[k]
    x: list[torch.Tensor] = [rhs[0]] * 3
    for i in range(2, -1, -1):
        xi = rhs[i]
        for j in range(i + 1, 3):
            xi = xi - rows[i][:, j] * x[j]
        x[i] = xi / rows[i][:, i]
    return torch.stack(x, -1), solved


def _newton_torch(
    start: torch.Tensor,
    target: torch.Tensor,
    h: torch.Tensor,
    vel: torch.Tensor,
    model: BallModel,
    steps: int,
    max_iter: int,
    tol: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The batched shooting loop of :func:`solve_bvp` from the guess ``vel`` [B, 3] with
    steps ``h`` [B, 1]: ``(best_vel [B, 3], converged [B])``."""
    like = h.squeeze(-1)  # [B]: the per-row state's shape, dtype and device
    tol2 = tol * tol
    eye = torch.eye(3, dtype=start.dtype, device=start.device)
    inf = torch.full_like(like, float("inf"))
    best_vel, best_err = vel, inf
    direction = torch.zeros_like(vel)
    scale = torch.ones_like(like)
    # Only rows whose trial changed are shot again: a row left at its best iterate would
    # reproduce its best miss (no improvement), so its update is known without the flight.
    shoot = torch.ones_like(like, dtype=torch.bool)
    # Per row: the Jacobian of its last shot with sensitivities at a best iterate, and
    # whether the next shot needs fresh ones.
    jac_best = eye.expand(start.shape[0], 3, 3).clone()
    fresh = torch.ones_like(shoot)
    regrab = torch.zeros_like(shoot)
    newton = torch.ones_like(shoot)  # the current direction is Newton's at the best iterate
    tries = torch.zeros(start.shape[0], dtype=torch.long, device=start.device)
    for _ in range(2 * max_iter + 2):  # re-shots of a best iterate do not count as tries
        idx = shoot.nonzero().squeeze(-1)
        sens = fresh[idx]
        x = start.new_empty(idx.shape[0], 3)
        i_s, i_p = idx[sens], idx[~sens]
        sx = None
        if i_s.numel():
            x[sens], sx = _shoot(start[i_s], vel[i_s], h[i_s], steps, model)
        if i_p.numel():
            x[~sens] = _shoot(start[i_p], vel[i_p], h[i_p], steps, model, False)[0]
        resid = x - target[idx]
        err_i = _sq_norm3(resid)  # squared misses [m^2], as best_err
        ok = torch.isfinite(err_i) & (_sq_norm3(vel[idx]) <= _MAX_SPEED**2)
        err = best_err.index_copy(0, idx, torch.where(ok, err_i, inf[idx]))
        better = err < best_err
        b_i = better[idx]
        again_i = regrab[idx]  # a shot of the best iterate itself, for its sensitivities
        tries = tries.index_add(0, idx, (~again_i).long())
        # Newton's step needs the Jacobian at the best iterate: a new best shot with
        # sensitivities has it; a new best from a chord step keeps the old one (chord step
        # next) and asks for fresh sensitivities at its next shot when the miss shrank less
        # than tenfold; a failed chord step goes back to the best iterate for them (from
        # there on it is Newton's line search, as if no chord step had been tried).
        slow = b_i & ~sens & (err_i > _SLOW**2 * best_err[idx])
        failed = ~b_i & ~again_i & ~newton[idx]
        best_err = torch.where(better, err, best_err)
        best_vel = torch.where(better.unsqueeze(-1), vel, best_vel)
        at_best = b_i | again_i
        if sx is not None:
            upd = at_best[sens]
            jac_best[i_s[upd]] = sx[upd].nan_to_num()
        newton = newton.index_copy(0, idx, torch.where(at_best, sens, newton[idx]))
        fresh = fresh.index_copy(0, idx, failed | slow)
        # Newton (or chord) direction at a new best iterate; otherwise retry the old one,
        # halved.
        jac = torch.where(at_best[:, None, None], jac_best[idx], eye)
        step, solved = _solve3(jac, resid.nan_to_num())
        good_i = at_best & solved & torch.isfinite(step).all(-1)
        good_step = torch.zeros_like(better).index_copy(0, idx, good_i)
        direction = direction.index_copy(
            0, idx, torch.where(good_i.unsqueeze(-1), step, direction[idx])
        )
        fail = torch.zeros_like(better).index_copy(0, idx, failed)
        new_dir = torch.zeros_like(better).index_copy(0, idx, at_best)
        scale = torch.where(new_dir, torch.ones_like(scale), 0.5 * scale)
        active = (best_err > tol2) & ((scale >= _MIN_SCALE) | fail) & ~(new_dir & ~good_step)
        active &= tries <= max_iter
        if not bool(active.any()):
            break
        trial = best_vel - scale.unsqueeze(-1) * direction
        vel = torch.where((active & ~fail).unsqueeze(-1), trial, best_vel)
        regrab = fail
        shoot = active
    return best_vel, best_err <= tol2
