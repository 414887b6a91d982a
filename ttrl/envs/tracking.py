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
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numba
import numpy as np
import torch

from ttrl.envs.config import TrackingConfig
from ttrl.envs.geometry import use_kernels
from ttrl.numerics import hermite_coefficients
from ttrl.planning import SwingPlan

if TYPE_CHECKING:
    from ttrl.envs.actuator import Motor

# Rows per block of the per-waypoint arithmetic: a block's [rows, K, 6] float64 arrays stay
# in the CPU cache, several times faster than whole-batch passes over them at K ~ 200.
_BLOCK = 64
# Rows per block of the cubic path (joint-major [rows, 12, K] arrays): measured best at 128.
_CUBIC_BLOCK = 128


@dataclass(frozen=True)
class ArmMotion:
    """Executed joint motion of a batch of swings, evaluable at any time.

    Times are since the episode's launch. Before ``start`` the arm rests at ``q_rest``.

    Attributes:
        start: ``[N]`` time the first waypoint is executed (plan start + delay) [s].
        h: waypoint period [s].
        table: ``[N0, K + 3, 12]`` per waypoint, packed so that :meth:`state_of` reads one
            contiguous record per waypoint: the executed waypoint stream (after the motor
            speed saturation), i.e. the reference's joint positions at the interval starts
            [rad] (0:6) and its joint velocities [rad/s] (6:12, the cubic reference's); then
            two rest records ``(q_rest, 0)``: the interval read after the last waypoint (a
            constant reference q_rest, no branch needed). Rows of swings ``table_rows`` (all
            N0 swings when None).
        lag: ``[N0, K + 3, 6]`` the joint positions after the lag at the interval starts
            [rad], rows as ``table`` (the two rest records hold knot K); unread and may be
            empty (``[N0, 0, 6]``) without a lag (``tau`` 0, e.g. the motor model's
            motion). Apart from ``table`` so that neither exceeds glibc's 32 MiB mmap
            threshold at N = 1024: a larger block is mapped fresh on every allocation, and
            its first write then pays a page fault per 4 KiB.
        linear: ``[N]`` bool, rows whose reference interpolates the waypoints linearly
            (``interpolation: linear``, or saturated by the speed limiter); cubic Hermite
            on positions and velocities otherwise.
        tau: lag time constant [s] (0: q = r).
        q_rest: ``[N, 6]`` rest configuration before and after the swing [rad].
        end: ``[N]`` time after which the joints are within 1e-9 rad of ``q_rest`` [s].
        max_speed: ``[N, 6]`` upper bound on ``|qd|`` over the motion (up to ``track``'s
            ``until``) [rad/s] (the lag never exceeds its reference's peak speed).
        max_accel: ``[N, 6]`` upper bound on ``|qdd|`` over the motion [rad/s^2].
        table_rows: ``[N]`` int64 row of ``table`` of each swing, or None (row i is swing i):
            :meth:`index` shares the table instead of copying it.
        planned_speed, planned_accel: ``[N, 6]`` the commanded stream's largest joint speed
            (at its waypoints) and mean acceleration over a waypoint interval [rad/s,
            rad/s^2], before the motors (the motor model's motions; None otherwise).
    """

    start: torch.Tensor
    h: float
    table: torch.Tensor
    lag: torch.Tensor
    linear: torch.Tensor
    tau: float
    q_rest: torch.Tensor
    end: torch.Tensor
    max_speed: torch.Tensor
    max_accel: torch.Tensor
    table_rows: torch.Tensor | None = None
    planned_speed: torch.Tensor | None = None
    planned_accel: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        return self.q_rest.shape[0]

    def _rows_table(self) -> torch.Tensor:
        return self.table if self.table_rows is None else self.table[self.table_rows]

    @property
    def waypoints(self) -> torch.Tensor:
        """``[N, K + 1, 6]`` executed waypoint stream: reference joint positions [rad]."""
        return self._rows_table()[:, :-2, 0:6]

    @property
    def waypoint_vel(self) -> torch.Tensor:
        """``[N, K + 1, 6]`` the waypoints' joint velocities [rad/s]."""
        return self._rows_table()[:, :-2, 6:12]

    @property
    def knots(self) -> torch.Tensor:
        """``[N, K + 1, 6]`` joint positions at the interval starts after the lag [rad]."""
        if self.tau == 0.0 and self.lag.shape[1] == 0:
            return self.waypoints
        lag = self.lag if self.table_rows is None else self.lag[self.table_rows]
        return lag[:, :-2]

    @property
    def coeffs(self) -> torch.Tensor:
        """``[N, K, 6, 4]`` reference polynomial of each waypoint interval in the local time
        ``s`` [s], powers 0..3 (built on demand; :meth:`state_of` needs only its rows)."""
        q, qd, h = self.waypoints, self.waypoint_vel, self.h
        cubic = _hermite(q[:, :-1], qd[:, :-1], q[:, 1:], qd[:, 1:], h)
        slope = (q[:, 1:] - q[:, :-1]) / h
        zero = torch.zeros_like(slope)
        lin = torch.stack([q[:, :-1], slope, zero, zero], -1)
        return torch.where(self.linear.view(-1, 1, 1, 1), lin, cubic)

    def index(self, rows: torch.Tensor) -> ArmMotion:
        """The motions of ``rows`` (index tensor or bool mask); the waypoint table is shared."""
        if rows.dtype == torch.bool:
            rows = rows.nonzero().squeeze(-1)
        table_rows = rows if self.table_rows is None else self.table_rows[rows]
        return ArmMotion(
            start=self.start[rows],
            h=self.h,
            table=self.table,
            lag=self.lag,
            linear=self.linear[rows],
            tau=self.tau,
            q_rest=self.q_rest[rows],
            end=self.end[rows],
            max_speed=self.max_speed[rows],
            max_accel=self.max_accel[rows],
            table_rows=table_rows,
            planned_speed=None if self.planned_speed is None else self.planned_speed[rows],
            planned_accel=None if self.planned_accel is None else self.planned_accel[rows],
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

    def state_of(
        self, rows: torch.Tensor, t: torch.Tensor, velocity: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Joint states ``(q, qd)`` ``[M, 6]`` of swings ``rows [M]`` (int64) at times ``t [M]``
        (``qd`` None with ``velocity=False``)."""
        if use_kernels(self.table, t):
            return self._state_of_cpu(rows, t, velocity)
        return self._state_of_torch(rows, t, velocity)

    def _state_of_torch(
        self, rows: torch.Tensor, t: torch.Tensor, velocity: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """:meth:`state_of` in torch ops (any device)."""
        k = self.table.shape[1] - 3  # intervals; records k + 1, k + 2 are the rest records
        h = self.h
        t = t.to(self.table)
        s_all = t - self.start[rows]  # since the first waypoint
        idx = torch.floor(s_all / h).clamp(0, k).long()  # k: after the last waypoint
        s = (s_all - idx.to(s_all) * h).unsqueeze(-1)
        before = (s_all < 0).unsqueeze(-1)
        # Flat indices of the interval's two waypoint records: one index_select each; after
        # the last waypoint, the two rest records.
        t_rows = rows if self.table_rows is None else self.table_rows[rows]
        flat = t_rows * (k + 3) + idx + (idx >= k).long()
        tab = self.table.view(-1, self.table.shape[-1])
        rec0, rec1 = tab.index_select(0, flat), tab.index_select(0, flat + 1)
        p0, v0, p1, v1 = rec0[:, 0:6], rec0[:, 6:12], rec1[:, 0:6], rec1[:, 6:12]
        rest = self.q_rest[rows]
        # The interval's reference polynomial c (as _hermite, or the linear piece).
        slope = (p1 - p0).div_(h)
        m = torch.add(v0 + v1, slope, alpha=-2.0)  # c3 h^2
        c1, c2, c3 = v0, (slope - v0).sub_(m).div_(h), m.div_(h * h)
        zero = torch.zeros_like(p0)
        if bool(self.linear.any()):
            lin = self.linear[rows].unsqueeze(-1)
            c1 = torch.where(lin, slope, c1)
            c2, c3 = torch.where(lin, zero, c2), torch.where(lin, zero, c3)
        c0 = p0  # after the last waypoint: q_rest, c1 = c2 = c3 = 0 from the rest records
        qd = None
        if self.tau > 0.0:
            tau = self.tau
            # The particular solution p = c - tau c' + tau^2 c'' - tau^3 c''' is the cubic
            # P0 + P1 s + P2 s^2 + P3 s^3 (P3 = c3); q = p + (q_0 - p(0)) exp(-s / tau).
            # The knot at idx (the rest record holds knot k).
            q0 = self.lag.view(-1, 6).index_select(0, flat)
            pp2 = torch.add(c2, c3, alpha=-3.0 * tau)
            pp1 = torch.add(c1, c2, alpha=-2.0 * tau).add_(c3, alpha=6.0 * tau * tau)
            pp0 = torch.add(c0, c1, alpha=-tau).add_(c2, alpha=2.0 * tau * tau)
            pp0 = pp0.add_(c3, alpha=-6.0 * tau**3)
            e = (q0 - pp0).mul_(torch.exp(s * (-1.0 / tau)))
            horner = torch.addcmul(pp1, s, torch.addcmul(pp2, s, c3))
            q = torch.addcmul(pp0, s, horner).add_(e)
            if velocity:
                qd = torch.addcmul(pp1, s, torch.addcmul(2.0 * pp2, s, c3, value=3.0))
                qd = qd.sub_(e, alpha=1.0 / tau)
        else:
            q = torch.addcmul(c0, s, torch.addcmul(c1, s, torch.addcmul(c2, s, c3)))
            if velocity:
                qd = torch.addcmul(c1, s, torch.addcmul(2.0 * c2, s, c3, value=3.0))
        q = torch.where(before, rest, q)
        if qd is not None:
            qd = torch.where(before, zero, qd)
        return q, qd

    def _state_of_cpu(
        self, rows: torch.Tensor, t: torch.Tensor, velocity: bool
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """:meth:`state_of` on the CPU by :func:`_state_kernel` (the same formulas per sample,
        one pass instead of ~40 whole-array torch ops: ~2.5x faster at M ~ 50k)."""
        m = rows.shape[0]
        t_rows = rows if self.table_rows is None else self.table_rows[rows]
        q = np.empty((m, 6))
        qd = np.empty((m, 6)) if velocity else np.empty((0, 6))
        _state_kernel(
            _np(self.table),
            _np(self.lag),
            _np(self.start),
            _np(self.q_rest),
            _np(self.linear),
            _np(rows),
            _np(t_rows),
            _np(t.to(self.table)),
            self.h,
            _lag_weights(self.tau),
            velocity,
            q,
            qd,
        )
        return torch.from_numpy(q), torch.from_numpy(qd) if velocity else None


def _lag_weights(tau: float) -> np.ndarray:
    """The scalars of :meth:`ArmMotion.state_of`'s particular solution, computed as there:
    ``(tau, -3 tau, -2 tau, 6 tau^2, -tau, 2 tau^2, -6 tau^3, -1 / tau, 1 / tau)``."""
    if tau <= 0.0:
        return np.zeros(9)
    return np.array(
        [tau, -3.0 * tau, -2.0 * tau, 6.0 * tau * tau, -tau, 2.0 * tau * tau, -6.0 * tau**3,
         -1.0 / tau, 1.0 / tau]
    )  # fmt: skip


def _np(x: torch.Tensor) -> np.ndarray:
    """A contiguous numpy view (or copy) of the CPU tensor ``x``, for the kernels below."""
    return np.ascontiguousarray(x.detach().numpy())


@numba.njit(cache=True, error_model="numpy")
def _state_kernel(table, lag, start, q_rest, linear, rows, t_rows, t, h, w, velocity, q, qd):
    """:meth:`ArmMotion.state_of`'s torch formulas per sample, in the same order (to
    round-off: torch's vectorised kernels may fuse multiply-adds; ``w``:
    :func:`_lag_weights`), into ``q, qd [M, 6]``."""
    k = table.shape[1] - 3
    tau = w[0]
    for i in range(rows.shape[0]):
        r, tr = rows[i], t_rows[i]
        s_all = t[i] - start[r]
        if s_all < 0.0:
            for j in range(6):
                q[i, j] = q_rest[r, j]
                if velocity:
                    qd[i, j] = 0.0
            continue
        fi = math.floor(s_all / h)
        idx = int(min(max(fi, 0.0), float(k))) if fi == fi else 0
        s = s_all - idx * h
        rec = idx + (1 if idx >= k else 0)
        lin = linear[r]
        ex = math.exp(s * w[7]) if tau > 0.0 else 0.0
        r0, r1 = table[tr, rec], table[tr, rec + 1]  # views: cheaper
        knot = lag[tr, rec] if tau > 0.0 else r0  # no lag: ``lag`` may be empty
        for j in range(6):
            p0, v0, p1, v1 = r0[j], r0[6 + j], r1[j], r1[6 + j]
            slope = (p1 - p0) / h
            mm = (v0 + v1) + (-2.0) * slope
            c1, c2, c3 = v0, ((slope - v0) - mm) / h, mm / (h * h)
            if lin:
                c1, c2, c3 = slope, 0.0, 0.0
            c0 = p0
            if tau > 0.0:
                pp2 = c2 + w[1] * c3
                pp1 = c1 + w[2] * c2 + w[3] * c3
                pp0 = c0 + w[4] * c1 + w[5] * c2 + w[6] * c3
                e = (knot[j] - pp0) * ex
                q[i, j] = pp0 + s * (pp1 + s * (pp2 + s * c3)) + e
                if velocity:
                    qd[i, j] = (pp1 + s * (2.0 * pp2 + (3.0 * s) * c3)) - w[8] * e
            else:
                q[i, j] = c0 + s * (c1 + s * (c2 + s * c3))
                if velocity:
                    qd[i, j] = c1 + s * (2.0 * c2 + (3.0 * s) * c3)


def _hermite(
    q0: torch.Tensor, v0: torch.Tensor, q1: torch.Tensor, v1: torch.Tensor, h: float
) -> torch.Tensor:
    """Cubic Hermite coefficients ``[..., 4]`` (powers 0..3 in local time [s]) through
    ``(q0, v0)`` at 0 and ``(q1, v1)`` at ``h`` (:func:`ttrl.numerics.hermite_coefficients`)."""
    return torch.stack(hermite_coefficients(q0, v0, q1, v1, h), -1)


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


def _peak(x: torch.Tensor) -> torch.Tensor:
    """``max |x|`` over dim 1 of ``x [B, K, 6]`` -> ``[B, 6]`` (``max(1).values``: about twice
    as fast as ``amax(1)`` over a middle dim on the CPU)."""
    return x.abs().max(1).values


def _intervals(
    q: torch.Tensor,
    qd: torch.Tensor,
    linear: torch.Tensor,
    h: float,
    tau: float,
    w: tuple[float, float, float, float],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Per-row bounds and lag inputs of the waypoint intervals of ``q, qd [B, K + 1, 6]``.

    Returns ``max_speed [B, 6]``, ``max_accel [B, 6]`` over all intervals (exact extrema of
    the cubic: ``c'`` is quadratic, ends or vertex, ``c''`` linear, ends; for the linear
    reference the lag smooths the velocity steps, ``|qdd| <= jump / tau``) and
    ``u = p_end - a p_start`` ``[K, B, 6]`` time-major (None without a lag; ``w`` its weights
    on the coefficients ``c0..c3``).
    """
    q0, q1, v0, v1 = q[:, :-1], q[:, 1:], qd[:, :-1], qd[:, 1:]
    dq = q1 - q0
    lin_rows = linear.view(-1, 1, 1)
    speed = accel = u = None
    if not bool(linear.all()):
        # _hermite's c2, c3 with fewer passes: m = v0 + v1 - 2 dq / h = c3 h^2.
        slope = dq / h
        m = torch.add(v0 + v1, slope, alpha=-2.0)
        c3 = m / (h * h)
        c2 = (slope - v0).sub_(m).div_(h)
        # Vertex of c' (c3 = 0: no vertex, any point of the interval will do).
        s_v = torch.nan_to_num(c2 / (-3.0 * c3), nan=0.0).clamp_(0.0, h)
        v_vertex = torch.addcmul(v0, s_v, torch.addcmul(2.0 * c2, c3, s_v, value=3.0))
        speed = torch.maximum(_peak(qd), _peak(v_vertex))
        c2x2 = 2.0 * c2
        accel = torch.maximum(_peak(c2x2), _peak(torch.add(c2x2, c3, alpha=6.0 * h)))
        if tau > 0.0:
            u = torch.add(q0 * w[0], v0, alpha=w[1]).add_(c2, alpha=w[2]).add_(c3, alpha=w[3])
    if bool(linear.any()):
        slope = dq / h
        jumps = torch.cat([slope[:, :1], slope[:, 1:] - slope[:, :-1], -slope[:, -1:]], 1).abs()
        speed_l = _peak(slope)
        accel_l = jumps.max(1).values / max(tau, 1e-12)
        lin = linear.view(-1, 1)
        speed = speed_l if speed is None else torch.where(lin, speed_l, speed)
        accel = accel_l if accel is None else torch.where(lin, accel_l, accel)
        if tau > 0.0:
            u_l = q0 * w[0] + slope * w[1]
            u = u_l if u is None else torch.where(lin_rows, u_l, u)
    assert speed is not None and accel is not None
    return speed, accel, None if u is None else u.transpose(0, 1).contiguous()


def _sample_joint_major(plan: SwingPlan, tk: torch.Tensor) -> torch.Tensor:
    """``plan.sample(tk, derivatives=1)`` joint-major: ``[B, 12, T]``, rows 0-5 the joint
    positions [rad], 6-11 the velocities [rad/s] at the times ``tk [T]`` since plan start.

    One batched product of the coefficients ``[B, 12, 13]`` (both phases and the rest pose)
    with phase-masked powers of the phase time ``[B, 13, T]``: the powers are [B, T] rows
    instead of [B, T, 6] stacks, about twice as fast as ``plan.sample`` here (same values
    to round-off; tests/envs/test_tracking.py compares them).
    """
    b, t = plan.q_init.shape[0], tk.shape[0]
    c = plan.coeffs.to(torch.float64)  # [B, 2, 6 joints, 6 powers]
    feasible = plan.feasible
    tp = torch.where(feasible, plan.phase_time, torch.ones_like(plan.phase_time)).to(c)
    s = tk.unsqueeze(0) / tp.unsqueeze(-1)  # [B, T], in units of one phase
    moving = (s <= 2.0) & feasible.unsqueeze(-1)  # tk >= 0
    back = s >= 1.0
    basis = s.new_empty(b, 13, t)
    basis[:, 0] = (moving & ~back).to(s)
    basis[:, 6] = (moving & back).to(s)
    basis[:, 12] = (~moving).to(s)
    e_f, e_b = s.clamp(0.0, 1.0), (s - 1.0).clamp(0.0, 1.0)
    for p in range(1, 6):
        torch.mul(basis[:, p - 1], e_f, out=basis[:, p])
        torch.mul(basis[:, 5 + p], e_b, out=basis[:, 6 + p])
    coef = c.new_zeros(b, 12, 13)
    coef[:, :6, :6], coef[:, :6, 6:12] = c[:, 0], c[:, 1]
    coef[:, :6, 12] = plan.q_init.to(c)
    # d/dt of eta^p is p eta^(p - 1) / T_p: the velocity rows use the same powers.
    dc = c[..., 1:] * torch.arange(1, 6, dtype=c.dtype, device=c.device) / tp.view(-1, 1, 1, 1)
    coef[:, 6:, :5], coef[:, 6:, 6:11] = dc[:, 0], dc[:, 1]
    return torch.bmm(coef, basis)


def lag_knots(u: torch.Tensor, q0: torch.Tensor, a: float) -> torch.Tensor:
    """The linear recurrence ``q_{j+1} = a q_j + u_j`` of the lag across the waypoint
    intervals, vectorised: ``u [..., K]``, ``q0 [...]``, ``0 <= a < 1`` -> ``q [..., K + 1]``.

    ``q_j = a^j (q_0 + sum_{i<j} a^-(i+1) u_i)``: one cumulative sum per chunk of intervals
    short enough that ``a^-len`` stays far from overflow (the terms grow geometrically, so
    the sum's rounding stays relative to its last terms: round-off as the loop's). Where
    even one interval would overflow (``a < e^-500``), the plain loop.
    """
    k = u.shape[-1]
    out = u.new_empty(*u.shape[:-1], k + 1)
    out[..., 0] = q0
    lam = -math.log(a) if a > 0.0 else math.inf
    if lam > 500.0:
        for j in range(k):
            out[..., j + 1] = torch.add(u[..., j], out[..., j], alpha=a)
        return out
    chunk = max(1, min(k, int(500.0 / lam)))
    ramp = torch.arange(1, chunk + 1, dtype=u.dtype, device=u.device) * lam
    grow, decay = torch.exp(ramp), torch.exp(-ramp)
    for j0 in range(0, k, chunk):
        m = min(chunk, k - j0)
        acc = torch.cumsum(u[..., j0 : j0 + m] * grow[:m], -1)
        acc += out[..., j0 : j0 + 1]
        out[..., j0 + 1 : j0 + m + 1] = acc * decay[:m]
    return out


def _track_cubic(
    plan: SwingPlan,
    tk: torch.Tensor,
    h: float,
    tau: float,
    w: tuple[float, float, float, float],
    step: torch.Tensor | None,
) -> tuple[torch.Tensor, ...] | None:
    """:func:`track` for the cubic reference, blockwise: ``(table [N, K + 3, 12], lag
    [N, K + 3, 6] as ``ArmMotion``'s, max_speed, max_accel [N, 6])``; None when a waypoint
    step exceeds ``step [6]`` (the rate limiter must act: :func:`_track_general`).

    Bounds per interval of the cubic ``c`` (``m = v0 + v1 - 2 dq / h = c3 h^2``): ``c'`` is
    a quadratic from v0 to v1 bent by ``c''' = 6 c3``, so ``|c'| <= max(|v0|, |v1|) + 0.75
    |m|``; ``c''`` is linear, its peak exactly ``(|v1 - v0| + 3 |m|) / h``.
    """
    if use_kernels(tk, plan.coeffs):
        return _track_cubic_cpu(plan, tk, h, tau, w, step)
    return _track_cubic_torch(plan, tk, h, tau, w, step)


def _track_cubic_torch(
    plan: SwingPlan,
    tk: torch.Tensor,
    h: float,
    tau: float,
    w: tuple[float, float, float, float],
    step: torch.Tensor | None,
) -> tuple[torch.Tensor, ...] | None:
    """:func:`_track_cubic` in torch ops (any device)."""
    n, k1 = plan.q_init.shape[0], tk.shape[0]
    dev, dtype = tk.device, torch.float64
    table = torch.empty(n, k1 + 2, 12, dtype=dtype, device=dev)
    lag = torch.empty(n, k1 + 2, 6, dtype=dtype, device=dev)
    speed = torch.empty(n, 6, dtype=dtype, device=dev)
    accel = torch.empty_like(speed)
    a = 1.0 - w[0]
    # u = w0 q0 + w1 v0 + w2 c2 + w3 c3 with c2 = (3 dq / h - 2 v0 - v1) / h, c3 = m / h^2,
    # written on the interval ends.
    g_q1 = 3.0 * w[2] / h**2 - 2.0 * w[3] / h**3
    g_q0 = w[0] - g_q1
    g_v0 = w[1] - 2.0 * w[2] / h + w[3] / h**2
    g_v1 = -w[2] / h + w[3] / h**2
    lim = None if step is None else step.to(dtype)
    for i in range(0, n, _CUBIC_BLOCK):
        r = slice(i, min(i + _CUBIC_BLOCK, n))
        qv = _sample_joint_major(plan.select(r), tk)  # [b, 12, K + 1]
        qj, vj = qv[:, :6], qv[:, 6:]
        dq = qj[..., 1:] - qj[..., :-1]
        if lim is not None and not bool((dq.abs().amax(-1) <= lim).all()):
            return None
        v0, v1 = vj[..., :-1], vj[..., 1:]
        m_abs = torch.add(v0 + v1, dq, alpha=-2.0 / h).abs_()
        speed[r] = vj.abs().amax(-1).add_(m_abs.amax(-1), alpha=0.75)
        accel[r] = (v1 - v0).abs_().add_(m_abs, alpha=3.0).amax(-1).div_(h)
        rest = plan.q_init[r].to(dtype)
        if tau > 0.0:
            u = (qj[..., :-1] * g_q0).add_(qj[..., 1:], alpha=g_q1)
            u = u.add_(v0, alpha=g_v0).add_(v1, alpha=g_v1)
            knots = lag_knots(u, rest, a)
        else:
            knots = torch.cat([rest.unsqueeze(-1), qj[..., 1:]], -1)
        table[r, :k1] = qv.transpose(1, 2)
        lag[r, :k1] = knots.transpose(1, 2)
    _rest_records(table, lag, plan.q_init.to(dtype))
    return table, lag, speed, accel


def _track_cubic_cpu(
    plan: SwingPlan,
    tk: torch.Tensor,
    h: float,
    tau: float,
    w: tuple[float, float, float, float],
    step: torch.Tensor | None,
) -> tuple[torch.Tensor, ...] | None:
    """:func:`_track_cubic` on the CPU by :func:`_cubic_kernel`: one pass per row instead of
    ~60 torch ops per block of rows (several times faster at N = 1024, K ~ 220)."""
    n, k1 = plan.q_init.shape[0], tk.shape[0]
    dtype = torch.float64
    table = torch.empty(n, k1 + 2, 12, dtype=dtype)
    lag = torch.empty(n, k1 + 2, 6, dtype=dtype)
    speed = torch.empty(n, 6, dtype=dtype)
    accel = torch.empty_like(speed)
    a = 1.0 - w[0]
    g_q1 = 3.0 * w[2] / h**2 - 2.0 * w[3] / h**3
    g = np.array([w[0] - g_q1, g_q1, w[1] - 2.0 * w[2] / h + w[3] / h**2, -w[2] / h + w[3] / h**2])
    coef = plan.coeffs.detach().to(dtype)
    tp = torch.where(plan.feasible, plan.phase_time, torch.ones_like(plan.phase_time)).to(dtype)
    # d/dt of eta^p is p eta^(p - 1) / T_p, as _sample_joint_major's coefficients.
    powers = torch.arange(1, 6, dtype=dtype)
    dcoef = coef[..., 1:] * powers / tp.view(-1, 1, 1, 1)
    lim = np.zeros(0) if step is None else _np(step.to(dtype))  # empty: no step check
    ok = _cubic_kernel(
        _np(coef),
        _np(dcoef),
        _np(tp),
        _np(plan.feasible),
        _np(plan.q_init.to(dtype)),
        _np(tk),
        h,
        g,
        a,
        tau > 0.0,
        lim,
        table.numpy(),
        lag.numpy(),
        speed.numpy(),
        accel.numpy(),
    )
    if not ok:
        return None
    return table, lag, speed, accel


@numba.njit(cache=True, error_model="numpy")
def _cubic_kernel(
    coef, dcoef, tp, feasible, q_init, tk, h, g, a, lagged, lim, table, lag, speed, accel
):
    """:func:`_track_cubic`'s formulas per row (the same operation order as its torch ops up
    to the summation order of the quintic's terms): waypoints ``table [N, K + 3, 12]`` from
    the quintic ``coef [N, 2, 6, 6]`` (``dcoef [N, 2, 6, 5]``: its derivative's, per s),
    phase time ``tp [N]`` (1 where infeasible), the speed and acceleration bounds and the
    lag knots ``lag [N, K + 3, 6]`` (``q_{j+1} = a q_j + u_j`` as :func:`lag_knots`' loop;
    ``g``: the weights of ``u`` on ``q0, q1, v0, v1``). False (the outputs then partly
    written) as soon as a waypoint step exceeds ``lim [6]`` (no check for an empty ``lim``)."""
    n, k1 = coef.shape[0], tk.shape[0]
    for i in range(n):
        for j in range(k1):
            sv = tk[j] / tp[i]
            row = table[i, j]  # views and scalar powers: about 1.4x faster than arrays
            if not (sv <= 2.0 and feasible[i]):
                for jj in range(6):
                    row[jj] = q_init[i, jj]
                    row[6 + jj] = 0.0
                continue
            ph = 1 if sv >= 1.0 else 0
            e = min(max(sv - ph, 0.0), 1.0)
            e2 = e * e
            e3 = e2 * e
            e4 = e3 * e
            e5 = e4 * e
            c, dc = coef[i, ph], dcoef[i, ph]
            for jj in range(6):
                cj, dj = c[jj], dc[jj]
                row[jj] = cj[0] + cj[1] * e + cj[2] * e2 + cj[3] * e3 + cj[4] * e4 + cj[5] * e5
                row[6 + jj] = dj[0] + dj[1] * e + dj[2] * e2 + dj[3] * e3 + dj[4] * e4
        tab, knots = table[i], lag[i]
        # The bounds joint by joint (scalar maxima), then the lag with the joints innermost
        # (six independent recurrences side by side).
        for jj in range(6):
            vmax = abs(tab[0, 6 + jj])
            mmax = 0.0
            amax = 0.0
            for j in range(k1 - 1):
                dq = tab[j + 1, jj] - tab[j, jj]
                if lim.shape[0] and not (abs(dq) <= lim[jj]):
                    return False
                v0, v1 = tab[j, 6 + jj], tab[j + 1, 6 + jj]
                m_abs = abs((v0 + v1) + (-2.0 / h) * dq)
                vmax = max(vmax, abs(v1))
                mmax = max(mmax, m_abs)
                amax = max(amax, abs(v1 - v0) + 3.0 * m_abs)
            speed[i, jj] = vmax + 0.75 * mmax
            accel[i, jj] = amax / h
            knots[0, jj] = q_init[i, jj]
        for j in range(k1 - 1):
            r0, r1 = tab[j], tab[j + 1]
            for jj in range(6):
                if lagged:
                    u = r0[jj] * g[0] + g[1] * r1[jj] + g[2] * r0[6 + jj] + g[3] * r1[6 + jj]
                    knots[j + 1, jj] = a * knots[j, jj] + u
                else:
                    knots[j + 1, jj] = r1[jj]
        for j in range(k1, k1 + 2):
            for jj in range(6):
                tab[j, jj] = q_init[i, jj]
                tab[j, 6 + jj] = 0.0
                knots[j, jj] = knots[k1 - 1, jj]
    return True


def _track_general(
    plan: SwingPlan,
    tk: torch.Tensor,
    h: float,
    tau: float,
    w: tuple[float, float, float, float],
    interpolation: str,
    vlim: torch.Tensor | None,
) -> tuple[torch.Tensor, ...]:
    """:func:`track` with the linear reference or the motor speed limiter: ``(table, lag (as
    ``ArmMotion``'s), max_speed, max_accel, linear, extra waypoints)``."""
    q_rest = plan.q_init.to(torch.float64)
    n, dev, dtype = q_rest.shape[0], tk.device, torch.float64
    k = tk.shape[0] - 1
    blocks = [slice(i, min(i + _BLOCK, n)) for i in range(0, n, _BLOCK)]
    q = torch.empty(n, k + 1, 6, dtype=dtype, device=dev)
    qd = torch.empty_like(q)
    for r in blocks:
        q[r], qd[r] = plan.select(r).sample(tk, derivatives=1)  # q_init after each row's end
    linear = torch.full((n,), interpolation == "linear", dtype=torch.bool, device=dev)
    extra = 0
    if vlim is not None:
        q_lim, qd, extra = _rate_limit(q, qd, vlim, h)
        k += extra
        # Rows the limiter changed are interpolated linearly: a cubic through clipped
        # velocities could overshoot the speed limit between waypoints.
        if extra:
            saturated = (q_lim[:, : q.shape[1]] - q).abs().flatten(1).amax(-1) > 1e-12
            saturated |= (q_lim[:, q.shape[1] :] - q[:, -1:]).abs().flatten(1).amax(-1) > 1e-12
            linear |= saturated
        q = q_lim
    speed = torch.empty(n, 6, dtype=dtype, device=dev)
    accel = torch.empty_like(speed)
    u = torch.empty(k, n, 6, dtype=dtype, device=dev) if tau > 0.0 else None
    for r in blocks:
        speed[r], accel[r], ub = _intervals(q[r], qd[r], linear[r], h, tau, w)
        if u is not None:
            u[:, r] = ub
    if u is not None:
        # Exact propagation across the waypoint intervals, q_{j+1} = u_j + a q_j.
        knots = lag_knots(u.permute(1, 2, 0), q_rest, 1.0 - w[0]).transpose(1, 2)
    else:
        knots = torch.cat([q_rest.unsqueeze(1), q[:, 1:]], 1)
    table = torch.cat([q, qd], -1)
    table = torch.cat([table, table[:, -1:].expand(-1, 2, -1)], 1)
    lag = torch.cat([knots, knots[:, -1:].expand(-1, 2, -1)], 1)
    _rest_records(table, lag, q_rest)
    return table, lag, speed, accel, linear, extra


def _rest_records(table: torch.Tensor, lag: torch.Tensor, q_rest: torch.Tensor) -> None:
    """Fills the two last records of ``table [N, K + 3, 12]`` with ``(q_rest, 0)`` and those
    of ``lag [N, K + 3, 6]`` with knot K."""
    table[:, -2:, 0:6] = q_rest.unsqueeze(1)
    table[:, -2:, 6:12] = 0.0
    lag[:, -2:] = lag[:, -3:-2]


def track(
    plan: SwingPlan,
    start: torch.Tensor,
    cfg: TrackingConfig,
    until: float | None = None,
    velocity_limits: torch.Tensor | None = None,
    motor: Motor | None = None,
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

    ``motor`` (``actuator.enabled``): the joints are integrated through the motors' speed,
    acceleration and position limits instead (:meth:`ttrl.envs.actuator.Motor.execute`),
    with the lag ``motor.tau``, towards this reference without lag or speed limiter; the
    motion has the motor's step as ``h`` and no lag of its own.
    """
    if motor is not None:
        ref_cfg = replace(cfg, time_constant=0.0, saturate_speed=False)
        return motor.execute(track(plan, start, ref_cfg, until=until), until=until)
    h = 1.0 / cfg.waypoint_rate
    dtype = torch.float64
    q_rest = plan.q_init.to(dtype)
    n = q_rest.shape[0]
    dev = q_rest.device
    t0 = start.to(dtype) + cfg.delay
    end_plan = float(plan.duration.max()) if n else 0.0
    if until is not None and n:
        end_plan = min(end_plan, max(0.0, until - float(t0.min())))
    k = max(1, int(math.ceil(end_plan / h - 1e-9)) + 1)  # intervals; the last ends at rest
    tk = torch.arange(k + 1, dtype=dtype, device=dev) * h
    limit = velocity_limits is not None and cfg.saturate_speed
    vlim = velocity_limits.to(device=dev, dtype=dtype) if velocity_limits is not None else None
    step = vlim * h * (1.0 + 1e-9) if vlim is not None else None
    tau = cfg.time_constant
    a = math.exp(-h / tau) if tau > 0.0 else 0.0
    # The lag's u = p_end - a p_start per interval, p_start = p(0), p_end = p(h) of the
    # particular solution: both linear in the coefficients c0..c3, so fixed weights.
    w = (
        1.0 - a,
        h - tau + a * tau,
        h * h - 2.0 * tau * h + 2.0 * tau**2 * (1.0 - a),
        h**3 - 3.0 * tau * h * h + 6.0 * tau**2 * h - 6.0 * tau**3 * (1.0 - a),
    )
    fast = None
    if cfg.interpolation == "cubic":
        fast = _track_cubic(plan, tk, h, tau, w, step if limit else None)
    extra = 0
    if fast is not None:
        table, lag, speed, accel = fast
        linear = torch.zeros(n, dtype=torch.bool, device=dev)
    else:
        table, lag, speed, accel, linear, extra = _track_general(
            plan, tk, h, tau, w, cfg.interpolation, vlim if limit else None
        )
        k += extra
    if tau > 0.0:
        # The lag leaves q_rest + e exp(-t / tau) after the last waypoint: 1e-9 rad at the end.
        dev_end = (lag[:, -3] - q_rest).abs().amax(-1).clamp_min(1e-300)
        settle = torch.where(
            dev_end > 1e-9, tau * torch.log(dev_end / 1e-9), torch.zeros_like(dev_end)
        )
    else:
        settle = torch.zeros(n, dtype=dtype, device=dev)
    end = torch.where(plan.feasible, t0 + plan.duration.to(dtype) + extra * h + settle, t0)
    if until is not None:
        end = end.clamp(max=max(until, 0.0))
        end = torch.maximum(end, t0)
    return ArmMotion(
        start=t0,
        h=h,
        table=table,
        lag=lag,
        linear=linear,
        tau=tau,
        q_rest=q_rest,
        end=end,
        max_speed=speed,
        max_accel=accel,
    )
