"""Ball trajectory prediction phi_ivp: free flight (eq. 1) plus table bounces (eq. 2).

The integrator is our own fixed-step RK4 in torch rather than scipy's ``solve_ivp``:
it is batched over balls, differentiable, and runs on the GPU inside the simulator and
the agents (``benchmarks/bench_physics.py`` measures it against a loop of ``solve_ivp``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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

# Default largest internal RK4 step [s]; at 5 ms RK4 is ~1e-10 m off over 1.5 s (float64).
MAX_STEP = 0.005
# A ball whose centre starts a step up to this far [m] below the contact plane still counts
# as on it: float32 rounding after a bounce must not let a slow ball sink through the table.
_PLANE_SLACK = 1e-6
# Balls meeting the table slower than this [m/s] are resting on it: not flagged as bounces.
_REST_SPEED = 1e-3


@dataclass(frozen=True)
class BallTrajectory:
    """Sampled ball trajectories, world frame.

    Attributes:
        t: sample times [T] [s], ``t[0] = 0``.
        pos: ball centre positions [B, T, 3] [m].
        vel: ball velocities [B, T, 3] [m/s].
        bounce: [B, T] bool, True at the first sample after each table bounce (a bounce in
            ``(t[i-1], t[i]]`` flags sample ``i``).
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


def _hops(
    p: torch.Tensor, v: torch.Tensor, r: torch.Tensor, k: torch.Tensor, model: BallModel
) -> tuple[torch.Tensor, torch.Tensor]:
    """State after ``r [1, n]`` s of the hops that follow a bounce so slow that the ball
    meets the table again within the same step (it is coming to rest; eq. 2 applied
    infinitely often converges in finite, Zeno, time).

    ``p [3, n]`` is at the contact height, ``v [3, n]`` just after the bounce. Closed form
    of eq. (1) without drag (the ball moves at most a few cm/s vertically, so drag is far
    below 1 um here): hop ``j`` lasts ``2 vz q^j / g`` (``q = -k_z``) with tangential
    velocity ``v_t k_t^j``; after the last hop the ball rests on the table (v = 0).
    """
    zc = model.contact_height
    gm = model.gravity
    q = (-k[2:3]).clamp(max=1.0 - 1e-6)  # [1, 1]
    kq = (k[:2] * q).clamp(max=1.0 - 1e-6)  # [2, 1]
    vz = v[2:3].clamp(min=0.0)
    period = 2.0 * vz / gm  # first hop [1, n]
    zeno = period / (1.0 - q)  # all hops
    rest = r >= zeno
    ratio = (1.0 - r * (1.0 - q) / period.clamp(min=1e-30)).clamp(min=1e-30, max=1.0)
    n = torch.where(rest, torch.zeros_like(r), torch.floor(torch.log(ratio) / torch.log(q)))
    qn = q**n
    s = (r - period * (1.0 - qn) / (1.0 - q)).clamp(min=0.0)  # into the current hop
    vt = v[:2]
    xy = p[:2] + vt * period * (1.0 - kq**n) / (1.0 - kq) + vt * k[:2] ** n * s
    vz_n = vz * qn
    z = zc + vz_n * s - 0.5 * gm * s * s
    new_v = torch.cat([vt * k[:2] ** n, vz_n - gm * s])
    xy = torch.where(rest, p[:2] + vt * period / (1.0 - kq), xy)
    z = torch.where(rest, torch.full_like(z, zc), z)
    new_v = torch.where(rest, torch.zeros_like(new_v), new_v)
    return torch.cat([xy, z]), new_v


def _bounce_in_step(
    p0: torch.Tensor,
    v0: torch.Tensor,
    z1: torch.Tensor,
    h: float,
    g: torch.Tensor,
    k: torch.Tensor,
    model: BallModel,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Columns ``p0, v0 [3, n]`` that cross the contact plane (``z1 [1, n]`` after the step).

    Finds the crossing time ``tau`` in the step (secant guess, RK4 to it, a second-order
    Newton correction on z, a Taylor move of the state onto the root: the left-over error
    is O(jerk d^3), far below 1e-12 m), applies eq. (2) with ``K_table`` there when the
    contact point lies in the table footprint, and integrates the remaining ``h - tau``
    (by :func:`_hops` if the ball would meet the table again within the step).
    Returns the state at the end of the step ``(pos, vel) [3, n]``, ``on [n]`` (eq. 2 was
    applied) and ``flag [n]`` (a bounce worth reporting: the ball arrived moving, not
    resting on the table). Balls off the footprint just pass the plane (their returned
    state is the free flight to the end of the step, split at ``tau``).
    """
    zc = model.contact_height
    z0 = p0[2:3]
    gap = z0 - z1
    gap = torch.where(gap > 0, gap, torch.ones_like(gap))  # only crossing columns matter
    tau0 = (h * (z0 - zc) / gap).clamp(0.0, h)  # secant guess [1, n], O(g h^2 / |vz|) off
    p, v = _rk4(p0, v0, tau0, g, model.drag)
    a = _accel(v, g, model.drag)
    vz = v[2:3].clamp(max=-1e-6)
    d = -(p[2:3] - zc) / vz
    d = -(p[2:3] - zc + 0.5 * a[2:3] * d * d) / vz
    tau = (tau0 + d).clamp(0.0, h)
    d = tau - tau0
    p = p + v * d + (0.5 * d * d) * a
    v = v + a * d
    on = (p[0].abs() <= model.table.half_length) & (p[1].abs() <= model.table.half_width)
    flag = on & (v[2] < -_REST_SPEED)
    v = torch.where(on, v * k, v)
    p_end, v_end = _rk4(p, v, h - tau, g, model.drag)
    again = on & (p_end[2] < zc)
    if bool(again.any()) if p.device.type == "cpu" else True:
        p_hop, v_hop = _hops(torch.cat([p[:2], torch.full_like(p[2:3], zc)]), v, h - tau, k, model)
        p_end = torch.where(again, p_hop, p_end)
        v_end = torch.where(again, v_hop, v_end)
    return p_end, v_end, on, flag


def _step_with_table(
    pos: torch.Tensor,
    vel: torch.Tensor,
    h: float,
    g: torch.Tensor,
    k: torch.Tensor,
    model: BallModel,
    sync_free: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """RK4 step of size ``h`` (component-major [3, B]) with the table bounce at its exact
    instant (:func:`_bounce_in_step`).

    ``sync_free`` (used on accelerators) computes the bounce branch for every column and
    selects with ``torch.where``: no host synchronisation. Otherwise (CPU) only the
    crossing columns are gathered, after one cheap ``any`` check. Returns (pos, vel,
    bounced [B] bool).
    """
    zc = model.contact_height
    new_pos, new_vel = _rk4(pos, vel, h, g, model.drag)
    cand = (pos[2] >= zc - _PLANE_SLACK) & (new_pos[2] < zc)
    if sync_free:
        p, v, on, flag = _bounce_in_step(pos, vel, new_pos[2:3], h, g, k, model)
        hit = cand & on
        return torch.where(hit, p, new_pos), torch.where(hit, v, new_vel), cand & flag
    if not bool(cand.any()):  # the common case: one cheap check per step
        return new_pos, new_vel, cand
    idx = cand.nonzero()[:, 0]
    p, v, on, flag = _bounce_in_step(pos[:, idx], vel[:, idx], new_pos[2:3, idx], h, g, k, model)
    hit = idx[on]
    new_pos[:, hit] = p[:, on]
    new_vel[:, hit] = v[:, on]
    bounced = torch.zeros_like(cand)
    bounced[idx[flag]] = True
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
        vel: initial velocities [B, 3] [m/s], world frame (same dtype/device as ``pos``;
            float32 or float64, any device).
        horizon: prediction horizon [s] (the paper uses T_pred = 1.5 s, III-B).
        dt: output sample period [s]; samples at t = 0, dt, ..., <= horizon.
        model: the ball model.
        substeps: RK4 steps per output sample; default ``ceil(dt / 5 ms)``.

    Returns:
        :class:`BallTrajectory` with ``T = floor(horizon / dt) + 1`` samples, dtype and
        device of ``pos``. A bounce happens when the ball's bottom (z - radius) meets the
        table top moving down with the contact point inside the footprint; the bounce
        instant is solved inside the step, so detection adds no error. Elsewhere the ball
        passes the plane (it fell past the table's edge).

    Raises:
        ValueError: naming the argument, for wrong shapes, dtypes, NaN/inf or non-positive
            ``horizon``/``dt``.
    """
    pos = check_tensor("pos", pos, (None, 3))
    vel = check_tensor("vel", vel, (None, 3))
    check_like(("pos", "vel"), (pos, vel))
    check_batch(("pos", "vel"), (pos, vel))
    horizon = check_positive("horizon", horizon)
    dt = check_positive("dt", dt)
    model = check_model(model)
    if substeps is None:
        substeps = max(1, math.ceil(dt / MAX_STEP - 1e-9))
    n_sub = check_positive_int("substeps", substeps)

    n_out = math.floor(horizon / dt + 1e-9) + 1
    return _integrate(pos, vel, n_out, dt, n_sub, model, sync_free=pos.device.type != "cpu")


def _integrate(
    pos: torch.Tensor,
    vel: torch.Tensor,
    n_out: int,
    dt: float,
    n_sub: int,
    model: BallModel,
    sync_free: bool,
) -> BallTrajectory:
    """The loop of :func:`predict` on checked input; ``sync_free`` picks the accelerator path."""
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
            p, v, hit = _step_with_table(p, v, h, g, k, model, sync_free)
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
