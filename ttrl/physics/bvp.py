"""phi_bvp of section III-B: the launch velocity that takes the ball to a target in a given time."""

from __future__ import annotations

import torch

from ttrl.numerics import KERNEL_DTYPES, use_fast
from ttrl.physics import dynamics
from ttrl.physics._checks import (
    check_batch,
    check_like,
    check_model,
    check_positive,
    check_positive_int,
    check_tensor,
)
from ttrl.physics._fast import bvp as fast
from ttrl.physics.model import BallModel

# Launch speeds above this [m/s] mean Newton diverged (a table-tennis ball never gets near).
_MAX_SPEED = 1e3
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
    Newton converges quadratically to the discrete solution. The sensitivity ``S`` moves by
    ``J S`` (:func:`ttrl.physics.dynamics.force_acceleration_tangent`, column by column);
    component-major ``[3, B]`` / ``[3, 3, B]`` layout keeps every op one contiguous
    elementwise kernel (a trailing dim of 3 is several times slower on CPU). Where
    :func:`ttrl.numerics.use_fast` allows, the compiled kernels of
    :mod:`ttrl.physics._fast.bvp` run the same loop per row.
    """
    if use_fast(start, vel, h):
        return fast.shots(start, vel, h, model, steps, sensitivities, _SLOW)
    b = start.shape[0]
    x, v = start.T.contiguous(), vel.T.contiguous()  # [3, B]
    hv = h.reshape(1, b)  # [1, B]
    if not sensitivities:
        return _fly_x(x, v, hv, steps, model).T, None
    eye = torch.eye(3, dtype=start.dtype, device=start.device).unsqueeze(-1)
    xs, sxs = _shoot_x(x, v, hv, eye, steps, model)
    return xs.T, sxs.permute(2, 0, 1)


def _acc(v: torch.Tensor, model: BallModel) -> torch.Tensor:
    """Eq. (1) on component-major ``v [3, B]``."""
    return torch.stack(dynamics.acceleration(v[0], v[1], v[2], model.gravity, model.drag))


def _acc_tangent(v: torch.Tensor, s: torch.Tensor, model: BallModel) -> torch.Tensor:
    """``J S`` for ``v [3, B]`` and ``S [3, 3, B]`` (``S[i, j] = dv_i / dv0_j``): the three
    columns at once, ``v`` broadcast over them."""
    return torch.stack(dynamics.force_acceleration_tangent(*v[:, None], *s, model.drag))


def _fly_x(x, v, hv, steps: int, model: BallModel):
    """:func:`_shoot_x` without the sensitivities (the same operators on ``x, v``)."""
    half_v, sixth_v = 0.5 * hv, hv / 6.0
    for _ in range(steps):
        a1 = _acc(v, model)
        v2 = v + half_v * a1
        a2 = _acc(v2, model)
        v3 = v + half_v * a2
        a3 = _acc(v3, model)
        v4 = v + hv * a3
        a4 = _acc(v4, model)
        x = x + sixth_v * ((v + v4) + 2.0 * (v2 + v3))
        v = v + sixth_v * ((a1 + a4) + 2.0 * (a2 + a3))
    return x


def _shoot_x(x, v, hv, eye, steps: int, model: BallModel):
    """The loop of :func:`_shoot` on component-major ``x, v [3, B]`` (``hv [1, B]``,
    ``eye [3, 3, 1]``): ``(x [3, B], S [3, 3, B])``."""
    sx = 0.0 * eye * v[None]  # [3, 3, B] zeros
    sv = eye + sx
    hs = hv[None]  # [1, 1, B]
    half_v, half_s, sixth_v, sixth_s = 0.5 * hv, 0.5 * hs, hv / 6.0, hs / 6.0

    def deriv(vel_, s_):
        return _acc(vel_, model), _acc_tangent(vel_, s_, model)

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
    sensitivities cost a third); a slower or failed step gets a fresh one. Where
    :func:`ttrl.numerics.use_fast` allows (CPU, no autograd) the whole loop runs in one
    compiled kernel (:mod:`ttrl.physics._fast.bvp`: the same operations row by row, the
    torch loop's result to round-off); elsewhere the batched torch loop runs.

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
    if start.dtype not in KERNEL_DTYPES:  # no LU in half precision on either device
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
    if use_fast(start, target, h):
        return fast.newton(
            start, target, h, vel, model, steps, max_iter, tol, _MAX_SPEED, _MIN_SCALE, _SLOW
        )
    return _newton_torch(start, target, h, vel, model, steps, max_iter, tol)


def solve_bvp_spinning(
    start: torch.Tensor,
    target: torch.Tensor,
    flight_time: torch.Tensor,
    model: BallModel,
    spin: torch.Tensor,
    *,
    steps: int = 100,
    iterations: int = 8,
    tol: float = 1e-4,
) -> tuple[torch.Tensor, torch.Tensor]:
    """phi_bvp for a spinning ball: the launch velocity taking a ball launched with ``spin``
    [B, 3] [rad/s] from ``start`` to ``target`` in ``flight_time`` under ``model``'s
    Magnus force and spin decay (beyond the paper).

    Fixed point on the aim of :func:`solve_bvp` (the spinless flight): aim the spinless
    solution at ``aim``, fly it with the spin (:func:`ttrl.physics.predict_at`), move the
    aim by the miss, ``aim += target - x(T)``. The spin's effect on x(T) hardly depends
    on the aim (Magnus ``lift w x v`` is ~5 % of gravity at 30 rad/s), so the miss shrinks
    by about that factor per step. Without spin (or with ``lift = 0``) the first step is
    :func:`solve_bvp` itself. The flight is free (no table bounce, as in
    :func:`solve_bvp`): it is flown over a table without footprint.

    Returns:
        ``(vel [B, 3], converged [B])``: converged where :func:`solve_bvp` converged and the
        spinning flight ends within ``tol`` [m] of ``target``.
    """
    from dataclasses import replace

    from ttrl.physics.flight import predict_at

    spin = check_tensor("spin", spin, (start.shape[0], 3))
    tol = check_positive("tol", tol)
    iterations = check_positive_int("iterations", iterations)
    # The ball passes the table plane of a table without footprint: free flight.
    free = replace(model, table=replace(model.table, length=0.0, width=0.0))
    aim = target
    vel, ok = solve_bvp(start, aim, flight_time, model, steps=steps)
    for _ in range(iterations):
        x = predict_at(start, vel, flight_time.unsqueeze(-1), free, spin=spin).pos[:, 0]
        miss = target - x
        if bool((miss.norm(dim=-1) <= tol).all()):
            break
        aim = aim + miss
        vel, ok = solve_bvp(start, aim, flight_time, model, steps=steps)
    x = predict_at(start, vel, flight_time.unsqueeze(-1), free, spin=spin).pos[:, 0]
    return vel, ok & ((target - x).norm(dim=-1) <= tol)


def _sq_norm3(a: torch.Tensor) -> torch.Tensor:
    """|a|^2 [N] of ``a`` [N, 3] in the CPU kernel's order of operations (the loops compare
    squared misses, so that they decide alike on rows near the tolerance)."""
    return (a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1]) + a[:, 2] * a[:, 2]


def _solve3(a: torch.Tensor, r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Solves ``a x = r`` for ``a`` [N, 3, 3], ``r`` [N, 3]: ``(x [N, 3], solved [N])``,
    ``solved`` False where a pivot is exactly zero (LAPACK getrf's ``info > 0``).

    Gaussian elimination with partial pivoting, elementwise and in the order of the CPU
    kernel's ``_solve3`` (:mod:`ttrl.physics._fast.bvp`) rather than ``torch.linalg.solve``,
    whose last bits would steer float32 rows near the tolerance to different converged
    flags than the kernel's.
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
