"""Ball trajectory prediction phi_ivp: free flight (eq. 1) plus table bounces (eq. 2).

The integrator is our own fixed-step RK4 in torch rather than scipy, so that it is
batched over balls and runs on the GPU inside the simulator and the agents.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ttrl.physics._checks import (
    check_batch,
    check_like,
    check_positive,
    check_positive_int,
    check_tensor,
)
from ttrl.physics.model import BallModel

# Default largest internal RK4 step [s]; at 5 ms RK4 is ~1e-9 m off over 1.5 s.
MAX_STEP = 0.005


@dataclass(frozen=True)
class BallTrajectory:
    """Sampled ball trajectories, world frame.

    Attributes:
        t: sample times [T] [s], ``t[0] = 0``.
        pos: ball centre positions [B, T, 3] [m].
        vel: ball velocities [B, T, 3] [m/s].
        bounce: [B, T] bool, True at the first sample after each table bounce.
    """

    t: torch.Tensor
    pos: torch.Tensor
    vel: torch.Tensor
    bounce: torch.Tensor


def _accel(vel: torch.Tensor, g: torch.Tensor, drag: float) -> torch.Tensor:
    """Eq. (1): ``g - C_d |v| v`` for component-major ``vel [3, N]`` and ``g [3, 1]``.

    Component-major layout keeps every op a contiguous elementwise kernel (a norm over a
    trailing dim of size 3 is several times slower on CPU).
    """
    return torch.addcmul(g, (vel * vel).sum(0).sqrt(), vel, value=-drag)


def _axpy(x: torch.Tensor, h: float | torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``x + h * y`` in one kernel; ``h`` a float or a per-column tensor [1, N]."""
    return torch.add(x, y, alpha=h) if isinstance(h, float) else torch.addcmul(x, h, y)


def _rk4(
    pos: torch.Tensor, vel: torch.Tensor, h: float | torch.Tensor, g: torch.Tensor, drag: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """One classical RK4 step of eq. (1) on component-major ``pos, vel [3, N]``.

    ``h`` is a float or a per-column tensor [1, N]. The acceleration depends on the
    velocity only, so the RK4 position average reduces to ``x + h v + h^2/6 (k1 + k2 + k3)``.
    """
    half = 0.5 * h
    k1 = _accel(vel, g, drag)
    k2 = _accel(_axpy(vel, half, k1), g, drag)
    k3 = _accel(_axpy(vel, half, k2), g, drag)
    k4 = _accel(_axpy(vel, h, k3), g, drag)
    s = k1 + k2
    s += k3
    new_pos = _axpy(_axpy(pos, h, vel), h * h / 6.0, s)
    new_vel = _axpy(vel, h / 6.0, torch.add(k4, s, alpha=2.0).sub_(k1))  # k1 + 2k2 + 2k3 + k4
    return new_pos, new_vel


def _step_with_table(
    pos: torch.Tensor,
    vel: torch.Tensor,
    h: float,
    g: torch.Tensor,
    k: torch.Tensor,
    model: BallModel,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """RK4 step of size ``h`` (component-major [3, B]) applying the table bounce (eq. 2)
    at its exact instant.

    Balls whose bottom crosses the table plane downward inside the step get the crossing
    time ``tau`` (secant guess, RK4 to it, one Newton step on z), are bounced there by
    ``diag(k_table)``, and are integrated for the remaining ``h - tau``. At most one
    bounce per internal step. Returns (pos, vel, bounced [B] bool).
    """
    zc = model.contact_height
    new_pos, new_vel = _rk4(pos, vel, h, g, model.drag)
    cand = (pos[2] >= zc) & (new_pos[2] < zc)
    if not bool(cand.any()):  # the common case: one cheap check per step
        return new_pos, new_vel, cand
    idx = cand.nonzero()[:, 0]
    p0, v0 = pos[:, idx], vel[:, idx]
    z0, z1 = p0[2:3], new_pos[2:3, idx]
    tau0 = h * (z0 - zc) / (z0 - z1)  # secant guess [1, n], O(g h^2 / |vz|) off
    p, v = _rk4(p0, v0, tau0, g, model.drag)
    a = _accel(v, g, model.drag)
    # Newton on z(tau) = zc with a second-order correction, then a Taylor move of the
    # state to the root: the left-over error is O(jerk d^3), far below 1e-12 m.
    vz = v[2:3].clamp(max=-1e-6)
    d = -(p[2:3] - zc) / vz
    d = -(p[2:3] - zc + 0.5 * a[2:3] * d * d) / vz
    tau = (tau0 + d).clamp(0.0, h)
    d = tau - tau0
    p = p + v * d + (0.5 * d * d) * a
    v = v + a * d
    # Outside the footprint the ball just passes the plane.
    on = (p[0].abs() <= model.table.half_length) & (p[1].abs() <= model.table.half_width)
    p, v = _rk4(p, v * k, h - tau, g, model.drag)
    hit = idx[on]
    new_pos[:, hit] = p[:, on]
    new_vel[:, hit] = v[:, on]
    bounced = torch.zeros_like(cand)
    bounced[hit] = True
    return new_pos, new_vel, bounced


def predict(
    pos: torch.Tensor,
    vel: torch.Tensor,
    horizon: float,
    dt: float,
    model: BallModel,
    *,
    substeps: int | None = None,
) -> BallTrajectory:
    """phi_ivp of section II-B-1: predict ball states with eq. (1) and table bounces by eq. (2).

    Args:
        pos: initial ball centre positions [B, 3] [m], world frame.
        vel: initial velocities [B, 3] [m/s], world frame.
        horizon: prediction horizon [s] (the paper uses T_pred = 1.5 s, III-B).
        dt: output sample period [s]; samples at t = 0, dt, ..., <= horizon.
        model: the ball model.
        substeps: RK4 steps per output sample; default ``ceil(dt / 5 ms)``.

    Returns:
        :class:`BallTrajectory` with ``T = floor(horizon / dt) + 1`` samples, dtype and
        device of ``pos``. A bounce happens when the ball's bottom (z - radius) meets the
        table top moving down inside the footprint; elsewhere the ball passes the plane.
    """
    pos = check_tensor("pos", pos, (None, 3))
    vel = check_tensor("vel", vel, (None, 3))
    check_like(("pos", "vel"), (pos, vel))
    check_batch(("pos", "vel"), (pos, vel))
    horizon = check_positive("horizon", horizon)
    dt = check_positive("dt", dt)
    if substeps is None:
        substeps = max(1, math.ceil(dt / MAX_STEP - 1e-9))
    n_sub = check_positive_int("substeps", substeps)

    n_out = math.floor(horizon / dt + 1e-9) + 1
    h = dt / n_sub
    g = model.gravity_vector(pos).unsqueeze(-1)  # [3, 1]
    k = model.k_table_tensor(pos).unsqueeze(-1)
    b = pos.shape[0]
    out_pos = pos.new_empty(n_out, 3, b)  # component-major inside, [B, T, 3] outside
    out_vel = pos.new_empty(n_out, 3, b)
    bounce = torch.zeros(n_out, b, dtype=torch.bool, device=pos.device)
    p, v = pos.T.contiguous(), vel.T.contiguous()
    out_pos[0], out_vel[0] = p, v
    for i in range(1, n_out):
        for _ in range(n_sub):
            p, v, hit = _step_with_table(p, v, h, g, k, model)
            bounce[i] |= hit
        out_pos[i], out_vel[i] = p, v
    t = torch.arange(n_out, dtype=pos.dtype, device=pos.device) * dt
    return BallTrajectory(
        t=t,
        pos=out_pos.permute(2, 0, 1).contiguous(),
        vel=out_vel.permute(2, 0, 1).contiguous(),
        bounce=bounce.T.contiguous(),
    )


def _free_flight_at(
    pos: torch.Tensor,
    vel: torch.Tensor,
    steps: torch.Tensor,
    model: BallModel,
    drag: float | None = None,
    substeps: int = 4,
) -> torch.Tensor:
    """Free-flight (eq. 1, no bounce) positions at irregular per-row sample times.

    ``pos, vel [S, 3]`` at each row's first sample; ``steps [S, K]`` the intervals to the
    next samples [s] (0 pads shorter rows: a zero step is the identity). Returns the
    positions [S, K + 1, 3]. Used offline by :func:`ttrl.physics.fit_parameters`.
    """
    g = model.gravity_vector(pos).unsqueeze(-1)
    cd = model.drag if drag is None else drag
    p, v = pos.T.contiguous(), vel.T.contiguous()
    steps = (steps / substeps).T.contiguous()  # [K, S]
    out = [p]
    for j in range(steps.shape[0]):
        h = steps[j : j + 1]
        for _ in range(substeps):
            p, v = _rk4(p, v, h, g, cd)
        out.append(p)
    return torch.stack(out, 0).permute(2, 0, 1)
