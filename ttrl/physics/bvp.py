"""phi_bvp of section III-B: the launch velocity that takes the ball to a target in a given time."""

from __future__ import annotations

import torch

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
# Smallest line-search step fraction before a row gives up.
_MIN_SCALE = 1.0 / 256


def _accel(vel: torch.Tensor, g: torch.Tensor, drag: float) -> torch.Tensor:
    """Eq. (1) for row-major ``vel [B, 3]``: ``g - C_d |v| v``."""
    return torch.addcmul(g, vel.norm(dim=-1, keepdim=True), vel, value=-drag)


def _accel_jac(vel: torch.Tensor, drag: float) -> torch.Tensor:
    """d(acc)/d(vel) of eq. (1): ``-C_d (|v| I + v v^T / |v|)`` [B, 3, 3]."""
    speed = vel.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    eye = torch.eye(3, dtype=vel.dtype, device=vel.device)
    outer = vel.unsqueeze(-1) * (vel / speed).unsqueeze(-2)
    return -drag * (speed.unsqueeze(-1) * eye + outer)


def _shoot(
    start: torch.Tensor, vel: torch.Tensor, h: torch.Tensor, steps: int, model: BallModel
) -> tuple[torch.Tensor, torch.Tensor]:
    """RK4 of eq. (1) with forward sensitivities; returns (x(T) [B, 3], dx(T)/dv0 [B, 3, 3]).

    RK4 applied to the variational equations is the exact derivative of the RK4 map, so
    Newton converges quadratically to the discrete solution.
    """
    g = model.gravity_vector(start)
    cd = model.drag
    x, v = start, vel
    sx = torch.zeros(start.shape[0], 3, 3, dtype=start.dtype, device=start.device)
    sv = torch.eye(3, dtype=start.dtype, device=start.device).expand_as(sx)
    hm = h.unsqueeze(-1)  # [B, 1, 1]
    for _ in range(steps):
        a1, s1 = _accel(v, g, cd), _accel_jac(v, cd) @ sv
        v2, sv2 = v + 0.5 * h * a1, sv + 0.5 * hm * s1
        a2, s2 = _accel(v2, g, cd), _accel_jac(v2, cd) @ sv2
        v3, sv3 = v + 0.5 * h * a2, sv + 0.5 * hm * s2
        a3, s3 = _accel(v3, g, cd), _accel_jac(v3, cd) @ sv3
        v4, sv4 = v + h * a3, sv + hm * s3
        a4, s4 = _accel(v4, g, cd), _accel_jac(v4, cd) @ sv4
        x = x + (h / 6.0) * (v + 2.0 * v2 + 2.0 * v3 + v4)
        sx = sx + (hm / 6.0) * (sv + 2.0 * sv2 + 2.0 * sv3 + sv4)
        v = v + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        sv = sv + (hm / 6.0) * (s1 + 2.0 * s2 + 2.0 * s3 + s4)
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
    solution, Jacobian by forward sensitivity (exact for the RK4 map, so convergence is
    quadratic), with a per-row backtracking line search (a row whose trial step does not
    reduce the miss halves its step instead of diverging).

    Args:
        start: launch positions ``b_h`` [B, 3] [m], world frame.
        target: target positions ``b_tgt`` [B, 3] [m], world frame.
        flight_time: ``T_tgt`` [B] [s], > 0.
        model: the ball model (gravity, drag).
        steps: RK4 steps per flight (each row's time split evenly).
        max_iter: shooting evaluations after the initial guess, at most.
        tol: a row is converged when its end point is within ``tol`` [m] of the target;
            default 1e-6 m in float64, 1e-4 m in float32.

    Returns:
        ``(vel [B, 3] [m/s], converged [B] bool)``, dtype/device of ``start``. Rows that do
        not converge keep their best iterate and get ``converged = False``; no exception is
        raised for them (only for bad input).

    Raises:
        ValueError: naming the argument, for wrong shapes/dtypes, NaN/inf, ``flight_time <= 0``.
    """
    start = check_tensor("start", start, (None, 3))
    target = check_tensor("target", target, (None, 3))
    flight_time = check_tensor("flight_time", flight_time, (None,))
    names = ("start", "target", "flight_time")
    check_like(names, (start, target, flight_time))
    check_batch(names, (start, target, flight_time))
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
    eye = torch.eye(3, dtype=start.dtype, device=start.device)
    inf = torch.full_like(flight_time, float("inf"))
    best_vel, best_err = vel, inf
    direction = torch.zeros_like(vel)
    scale = torch.ones_like(flight_time)
    for _ in range(max_iter + 1):
        x, sx = _shoot(start, vel, h, steps, model)
        resid = x - target
        err = resid.norm(dim=-1)
        ok = torch.isfinite(err) & (vel.norm(dim=-1) <= _MAX_SPEED)
        err = torch.where(ok, err, inf)
        better = err < best_err
        best_err = torch.where(better, err, best_err)
        best_vel = torch.where(better.unsqueeze(-1), vel, best_vel)
        # Newton direction at a new best iterate; otherwise retry the old one, halved.
        jac = torch.where(better[:, None, None], sx.nan_to_num(), eye)
        step, info = torch.linalg.solve_ex(jac, resid.nan_to_num().unsqueeze(-1))
        step = step.squeeze(-1)
        good_step = better & (info == 0) & torch.isfinite(step).all(-1)
        direction = torch.where(good_step.unsqueeze(-1), step, direction)
        scale = torch.where(better, torch.ones_like(scale), 0.5 * scale)
        active = (best_err > tol) & (scale >= _MIN_SCALE) & ~(better & ~good_step)
        if not bool(active.any()):
            break
        trial = best_vel - scale.unsqueeze(-1) * direction
        vel = torch.where(active.unsqueeze(-1), trial, best_vel)
    return best_vel, best_err <= tol
