"""The arm's tracking of a planned swing (section IV-B): a 200 Hz waypoint stream, interpolated
by the motor controller, followed with a dead time and a first-order lag.

Model, per joint: the reference ``r(t)`` interpolates the ``SwingPlan`` waypoints (cubic
Hermite on positions and velocities, or linear), shifted by ``delay``; the joint obeys
``tau qd = r - q``. For a polynomial piece ``c(s)`` of the reference the lag has the exact
solution ``q(s) = p(s) + (q_0 - p(0)) exp(-s / tau)`` with the particular solution
``p = c - tau c' + tau^2 c'' - tau^3 c'''``, so the motion is evaluated exactly at any time
(no integration error, any time step). Both backends use this one model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ttrl.envs.config import TrackingConfig
from ttrl.planning import SwingPlan


@dataclass(frozen=True)
class ArmMotion:
    """Executed joint motion of a batch of swings, evaluable at any time.

    Times are since the episode's launch. Before ``start`` the arm rests at ``q_rest``.

    Attributes:
        start: ``[N]`` time the first waypoint is executed (plan start + delay) [s].
        h: waypoint period [s].
        coeffs: ``[N, K, 6, 4]`` reference polynomial of each waypoint interval in the local
            time ``s`` [s], powers 0..3.
        knots: ``[N, K + 1, 6]`` joint positions at the interval starts (after the lag) [rad].
        tau: lag time constant [s] (0: q = r).
        q_rest: ``[N, 6]`` rest configuration before and after the swing [rad].
        end: ``[N]`` time after which the joints are within 1e-9 rad of ``q_rest`` [s].
        max_speed: ``[N, 6]`` upper bound on ``|qd|`` over the whole motion [rad/s] (the lag
            never exceeds its reference's peak speed).
        max_accel: ``[N, 6]`` upper bound on ``|qdd|`` over the whole motion [rad/s^2].
    """

    start: torch.Tensor
    h: float
    coeffs: torch.Tensor
    knots: torch.Tensor
    tau: float
    q_rest: torch.Tensor
    end: torch.Tensor
    max_speed: torch.Tensor
    max_accel: torch.Tensor

    @property
    def batch_size(self) -> int:
        return self.q_rest.shape[0]

    def index(self, rows: torch.Tensor) -> ArmMotion:
        """The motions of ``rows`` (index tensor or bool mask)."""
        return ArmMotion(
            start=self.start[rows],
            h=self.h,
            coeffs=self.coeffs[rows],
            knots=self.knots[rows],
            tau=self.tau,
            q_rest=self.q_rest[rows],
            end=self.end[rows],
            max_speed=self.max_speed[rows],
            max_accel=self.max_accel[rows],
        )

    def state(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint positions and velocities at times ``t [N, T]`` (or ``[N]``) since launch.

        Returns ``(q, qd)``, each ``[N, T, 6]`` (``[N, 6]`` for ``t [N]``), rad and rad/s.
        """
        squeeze = t.ndim == 1
        if squeeze:
            t = t.unsqueeze(-1)
        n, m = t.shape
        rows = torch.arange(n, device=t.device).unsqueeze(-1).expand(n, m).reshape(-1)
        q, qd = self.state_of(rows, t.reshape(-1))
        q, qd = q.reshape(n, m, -1), qd.reshape(n, m, -1)
        if squeeze:
            return q[:, 0], qd[:, 0]
        return q, qd

    def state_of(self, rows: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint states ``(q, qd)`` ``[M, 6]`` of swings ``rows [M]`` (int64) at times ``t [M]``."""
        k = self.coeffs.shape[1]
        t = t.to(self.coeffs)
        s_all = t - self.start[rows]  # since the first waypoint
        idx = torch.floor(s_all / self.h).clamp(0, k).long()  # k: after the last waypoint
        s = (s_all - idx.to(s_all) * self.h).unsqueeze(-1)
        before = (s_all < 0).unsqueeze(-1)
        after = (idx >= k).unsqueeze(-1)
        c = self.coeffs[rows, idx.clamp(max=k - 1)]  # [M, 6, 4]
        q0 = self.knots[rows, idx]  # [M, 6]
        rest = self.q_rest[rows]
        # After the last waypoint the reference is q_rest (constant); inside, the cubic.
        c0 = torch.where(after, rest, c[..., 0])
        zero = torch.zeros_like(c0)
        c1 = torch.where(after, zero, c[..., 1])
        c2 = torch.where(after, zero, c[..., 2])
        c3 = torch.where(after, zero, c[..., 3])
        r = c0 + s * (c1 + s * (c2 + s * c3))
        rd = c1 + s * (2.0 * c2 + s * 3.0 * c3)
        if self.tau > 0.0:
            tau = self.tau
            rdd = 2.0 * c2 + 6.0 * c3 * s
            rddd = 6.0 * c3
            p = r - tau * rd + tau * tau * rdd - tau**3 * rddd
            pd = rd - tau * rdd + tau * tau * rddd
            p0 = c0 - tau * c1 + 2.0 * tau * tau * c2 - 6.0 * tau**3 * c3
            decay = torch.exp(-s / tau)
            q = p + (q0 - p0) * decay
            qd = pd - (q0 - p0) * decay / tau
        else:
            q, qd = r, rd
        q = torch.where(before, rest, q)
        qd = torch.where(before, zero, qd)
        return q, qd


def _hermite(
    q0: torch.Tensor, v0: torch.Tensor, q1: torch.Tensor, v1: torch.Tensor, h: float
) -> torch.Tensor:
    """Cubic Hermite coefficients ``[..., 4]`` (powers 0..3 in local time [s]) through
    ``(q0, v0)`` at 0 and ``(q1, v1)`` at ``h``."""
    dq = q1 - q0
    c2 = (3.0 * dq / h - 2.0 * v0 - v1) / h
    c3 = (-2.0 * dq / h + v0 + v1) / (h * h)
    return torch.stack([q0, v0, c2, c3], -1)


def _rate_limit(
    q: torch.Tensor, qd: torch.Tensor, vlim: torch.Tensor, h: float
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Motor speed saturation on a waypoint stream ``q, qd [N, K + 1, 6]`` (period ``h``).

    Each waypoint moves at most ``vlim h`` from the previous executed one (a rate limiter:
    the motor chases its target at full speed); velocities are clipped to ``vlim`` and,
    where the limiter acted, replaced by the executed slope. The stream is extended at its
    last value (the rest pose) until the limited motion has caught up. A stream already
    within the limits comes back unchanged. Returns ``(q, qd, extra waypoints)``.
    """
    step = vlim * h * (1.0 + 1e-9)
    if bool(((q[:, 1:] - q[:, :-1]).abs() <= step).all()):
        return q, qd, 0
    # Enough extra waypoints to cover the widest gap at full speed.
    extra = int(math.ceil(float(((q - q[:, -1:]).abs() / step).amax()))) + 1
    q = torch.cat([q, q[:, -1:].expand(-1, extra, -1)], 1)
    qd = torch.cat([qd, torch.zeros_like(qd[:, :1]).expand(-1, extra, -1)], 1)
    cur = q[:, 0]
    out = [cur]
    for j in range(1, q.shape[1]):
        cur = cur + (q[:, j] - cur).clamp(-step, step)
        out.append(cur)
    qs = torch.stack(out, 1)
    slope = torch.cat([qd[:, :1], (qs[:, 1:] - qs[:, :-1]) / h], 1)
    moved = (qs - q).abs() > 1e-12
    qd_s = torch.where(moved, slope, qd)
    return qs, torch.minimum(torch.maximum(qd_s, -vlim), vlim), extra


def track(
    plan: SwingPlan,
    start: torch.Tensor,
    cfg: TrackingConfig,
    until: float | None = None,
    velocity_limits: torch.Tensor | None = None,
) -> ArmMotion:
    """The executed motion of ``plan`` whose time 0 is at ``start [N]`` (since launch) [s].

    The plan is sampled at ``cfg.waypoint_rate`` (``plan.sample`` at the waypoint times, as
    ``SwingPlan.waypoints``), interpolated (``cfg.interpolation``), delayed by ``cfg.delay``
    and passed through the first-order lag ``cfg.time_constant``. Float64.

    ``until`` (time since launch [s]) truncates the waypoint stream once every row has passed
    it (the simulators need the arm only while the incoming ball is in play); the motion is
    exact up to ``until`` and must not be read beyond it.

    ``velocity_limits [6]`` (rad/s), when given and ``cfg.saturate_speed``, rate-limits the
    stream to them (:func:`_rate_limit`).
    """
    h = 1.0 / cfg.waypoint_rate
    dtype = torch.float64
    q_rest = plan.q_init.to(dtype)
    n = q_rest.shape[0]
    t0 = start.to(dtype) + cfg.delay
    end_plan = float(plan.duration.max()) if n else 0.0
    if until is not None and n:
        end_plan = min(end_plan, max(0.0, until - float(t0.min())))
    k = max(1, int(math.ceil(end_plan / h - 1e-9)) + 1)  # intervals; the last ends at rest
    tk = torch.arange(k + 1, dtype=dtype, device=q_rest.device) * h
    q, qd, _ = plan.sample(tk)  # [N, K + 1, 6], holds q_init after each row's end
    q, qd = q.to(dtype), qd.to(dtype)
    extra = 0
    if velocity_limits is not None and cfg.saturate_speed:
        q_lim, qd, extra = _rate_limit(q, qd, velocity_limits.to(q), h)
        k += extra
        # Rows the limiter changed are interpolated linearly: a cubic through clipped
        # velocities could overshoot the speed limit between waypoints.
        if extra:
            saturated = (q_lim[:, : q.shape[1]] - q).abs().flatten(1).amax(-1) > 1e-12
            saturated |= (q_lim[:, q.shape[1] :] - q[:, -1:]).abs().flatten(1).amax(-1) > 1e-12
        else:
            saturated = None
        q = q_lim
    else:
        saturated = None
    slope = (q[:, 1:] - q[:, :-1]) / h
    if cfg.interpolation == "cubic":
        coeffs = _hermite(q[:, :-1], qd[:, :-1], q[:, 1:], qd[:, 1:], h)
        # Exact extrema on each interval: c' is quadratic (ends or vertex), c'' linear (ends).
        c1, c2, c3 = coeffs[..., 1], coeffs[..., 2], coeffs[..., 3]
        s_v = (-c2 / torch.where(c3 != 0, 3.0 * c3, torch.ones_like(c3))).clamp(0.0, h)
        v_vertex = c1 + s_v * (2.0 * c2 + 3.0 * c3 * s_v)
        speed = torch.maximum(torch.maximum(qd[:, :-1].abs(), qd[:, 1:].abs()), v_vertex.abs())
        accel = torch.maximum((2.0 * c2).abs(), (2.0 * c2 + 6.0 * c3 * h).abs())
    else:
        speed = slope.abs()
        zero = torch.zeros_like(slope)
        coeffs = torch.stack([q[:, :-1], slope, zero, zero], -1)
        # Piecewise-linear reference: the lag smooths the velocity steps (|qdd| <= jump / tau).
        jumps = torch.cat([slope[:, :1], slope[:, 1:] - slope[:, :-1], -slope[:, -1:]], 1).abs()
        tau_ = max(cfg.time_constant, 1e-12)
        accel = torch.maximum(jumps[:, :-1], jumps[:, 1:]) / tau_
    if saturated is not None and bool(saturated.any()):
        zero = torch.zeros_like(slope)
        linear = torch.stack([q[:, :-1], slope, zero, zero], -1)
        coeffs = torch.where(saturated.view(-1, 1, 1, 1), linear, coeffs)
        jumps = torch.cat([slope[:, :1], slope[:, 1:] - slope[:, :-1], -slope[:, -1:]], 1).abs()
        accel_linear = torch.maximum(jumps[:, :-1], jumps[:, 1:]) / max(cfg.time_constant, 1e-12)
        speed = torch.where(saturated.view(-1, 1, 1), slope.abs(), speed)
        accel = torch.where(saturated.view(-1, 1, 1), accel_linear, accel)
    tau = cfg.time_constant
    if tau > 0.0:
        a = math.exp(-h / tau)
        c0, c1, c2, c3 = coeffs.unbind(-1)
        p_start = c0 - tau * c1 + 2.0 * tau**2 * c2 - 6.0 * tau**3 * c3
        r_end = c0 + h * (c1 + h * (c2 + h * c3))
        rd_end = c1 + h * (2.0 * c2 + h * 3.0 * c3)
        rdd_end = 2.0 * c2 + 6.0 * c3 * h
        p_end = r_end - tau * rd_end + tau**2 * rdd_end - 6.0 * tau**3 * c3
        # Exact propagation across the waypoint intervals, q_{j+1} = p_end_j + a (q_j - p_start_j),
        # time-major so that every step reads contiguous memory.
        u = (p_end - a * p_start).transpose(0, 1).contiguous()  # [K, N, 6]
        out = [q_rest]
        cur = q_rest
        for j in range(k):
            cur = torch.add(u[j], cur, alpha=a)
            out.append(cur)
        knots = torch.stack(out, 1)
        # The lag leaves q_rest + e exp(-t / tau) after the last waypoint: 1e-9 rad at the end.
        dev = (knots[:, -1] - q_rest).abs().amax(-1).clamp_min(1e-300)
        settle = torch.where(dev > 1e-9, tau * torch.log(dev / 1e-9), torch.zeros_like(dev))
    else:
        knots = torch.cat([q_rest.unsqueeze(1), q[:, 1:]], 1)
        settle = torch.zeros(n, dtype=dtype, device=q_rest.device)
    end = torch.where(plan.feasible, t0 + plan.duration.to(dtype) + extra * h + settle, t0)
    if until is not None:
        end = end.clamp(max=max(until, 0.0))
        end = torch.maximum(end, t0)
    return ArmMotion(
        start=t0,
        h=h,
        coeffs=coeffs,
        knots=knots,
        tau=tau,
        q_rest=q_rest,
        end=end,
        max_speed=speed.amax(1),
        max_accel=accel.amax(1),
    )
