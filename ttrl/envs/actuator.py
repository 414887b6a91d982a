"""The motors' limits on the executed motion (section IV-B): speed, acceleration and position.

The closed-form tracking of :mod:`ttrl.envs.tracking` follows any reference through a
first-order lag; a plan beyond the motors' speed would then only lag and catch up for free.
A real joint cannot: it turns at most at its speed limit, changes speed at most at its
acceleration (torque) limit and stops on its position limit. :class:`Motor` integrates that
per joint at ``actuator.rate`` (400 Hz: two substeps of the 200 Hz stream), batched over the
swings, and returns the executed motion as an :class:`~ttrl.envs.tracking.ArmMotion` (the
states at the steps, interpolated exactly in between), which both backends read.

One step of ``dt``, per joint, from the state ``(q, v)`` and the reference ``r`` at the step's
end (the 200 Hz stream, cubic, delayed as in ``tracking``):

1. Velocity command of the lag ``tau qd = r - q`` by the trapezoidal rule (second order,
   stable for any ``dt``): ``v_c = (r - q - v dt / 2) / (tau + dt / 2)``. Within the limits
   the joints follow the lag to 3e-6 rad at 400 Hz (``tests/envs/test_actuator.py``).
2. Speed: ``|v_c| <= V``.
3. Position limits (``stop_at_limits``): the joint must be able to stop on the limit at the
   acceleration limit ``A``. With ``q' = q + (v + v') dt / 2`` and braking distance
   ``v'^2 / (2 A)``, the largest ``v' >= 0`` is ``A (sqrt(dt^2 / 4 + 2 D / A) - dt / 2)``,
   ``D = q_max - q - v dt / 2``; where ``D < 0`` (the joint must turn within the step) the
   step's own peak ``q + v^2 dt / (2 (v - v'))`` must stay below the limit:
   ``v' <= v - v^2 dt / (2 (q_max - q))``. The lower limit mirrors it. By induction the
   bounds always admit a ``v'`` within ``A dt`` of ``v``, so 4. never breaks them.
4. Acceleration: ``|v' - v| <= A dt``; the acceleration is constant within the step, so
   ``q`` is quadratic there and the step's cubic Hermite (``ArmMotion``'s) is exact:
   ``|qd| <= V``, ``|qdd| <= A`` and ``lower <= q <= upper`` hold at every time, not only at
   the steps. Pinned on a limit by a command beyond it, the discrete brake dithers within
   ``A dt^2`` (~4e-4 rad at 400 Hz) of the limit at up to ``A dt`` (~0.2 rad/s) in speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import torch

from ttrl.envs.config import ActuatorConfig
from ttrl.envs.geometry import use_kernels
from ttrl.envs.tracking import ArmMotion
from ttrl.kinematics import Arm

# Steps per chunk of reference samples (one ``state_of`` call per chunk).
_CHUNK = 100
# A motion is at rest once every joint is this close to q_rest, at this speed [rad, rad/s].
_SETTLED = 1e-9


@dataclass(frozen=True)
class Motor:
    """Per-joint limits of the motors and the integration step.

    Attributes:
        velocity: ``[6]`` speed limits V [rad/s] (the robot's ``velocity_limits_deg_s``).
        accel: ``[6]`` acceleration limits A [rad/s^2].
        lower, upper: ``[6]`` position limits [rad] (+-inf: not enforced).
        dt: integration step [s].
        tau: first-order lag time constant [s] (``tracking.time_constant``).
    """

    velocity: torch.Tensor
    accel: torch.Tensor
    lower: torch.Tensor
    upper: torch.Tensor
    dt: float
    tau: float

    @classmethod
    def from_config(cls, arm: Arm, cfg: ActuatorConfig, time_constant: float) -> Motor:
        """The motors of ``arm``: ``V_i`` its limits times ``cfg.velocity_scale``, ``A_i``
        its motors' acceleration limits (``robot.acceleration_limits_deg_s2``) times that
        scale or, where the arm has none, ``V_i / cfg.accel_time`` (the assumption); the
        arm's position limits (``cfg.stop_at_limits``), step ``1 / cfg.rate``."""
        vel = arm.velocity_limits.to(torch.float64) * cfg.velocity_scale
        known = arm.acceleration_limits
        if known is None:
            accel = vel / cfg.accel_time
        else:
            accel = known.to(torch.float64) * cfg.velocity_scale
            if bool((vel / accel < 2.0 / cfg.rate * (1.0 - 1e-9)).any()):
                raise ValueError(
                    "robot.acceleration_limits_deg_s2: a joint would reach full speed within "
                    f"two steps of actuator.rate ({cfg.rate} Hz), which the motor model does "
                    "not resolve: raise actuator.rate or check the limits, got "
                    f"{torch.rad2deg(known).tolist()} deg/s^2"
                )
        lim = arm.position_limits.to(torch.float64)
        if not cfg.stop_at_limits:
            lim = torch.stack([torch.full_like(vel, -math.inf), torch.full_like(vel, math.inf)], -1)
        return cls(
            velocity=vel,
            accel=accel,
            lower=lim[:, 0].clone(),
            upper=lim[:, 1].clone(),
            dt=1.0 / cfg.rate,
            tau=float(time_constant),
        )

    def step(
        self, q: torch.Tensor, v: torch.Tensor, r: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One step from the joint state ``q, v [..., 6]`` towards the reference ``r [..., 6]``
        at the step's end: ``(q', v')`` (the module docstring's rule, torch ops)."""
        dt, half = self.dt, 0.5 * self.dt
        like = q
        vmax, amax = self.velocity.to(like), self.accel.to(like)
        lo, hi = self.lower.to(like), self.upper.to(like)
        vc = (r - q - v * half) / (self.tau + half)
        # Braking onto the upper limit.
        d_up = (hi - q).clamp_min(0.0)
        big_d = d_up - v * half
        b_up = amax * (torch.sqrt((half * half + 2.0 * big_d / amax).clamp_min(0.0)) - half)
        turn = v - v * v * half / d_up.clamp_min(1e-300)
        upper = torch.where(big_d >= 0.0, b_up, turn)
        # Braking onto the lower limit (the mirror image).
        d_lo = (q - lo).clamp_min(0.0)
        big_d = d_lo + v * half
        b_lo = -amax * (torch.sqrt((half * half + 2.0 * big_d / amax).clamp_min(0.0)) - half)
        turn = v + v * v * half / d_lo.clamp_min(1e-300)
        lower = torch.where(big_d >= 0.0, b_lo, turn)
        v1 = torch.clamp(vc, torch.maximum(lower, -vmax), torch.minimum(upper, vmax))
        v1 = torch.clamp(v1, v - amax * dt, v + amax * dt)
        return q + (v + v1) * half, v1

    def execute(self, reference: ArmMotion, until: float | None = None) -> ArmMotion:
        """The motion the motors make of ``reference`` (the tracking reference without lag:
        ``time_constant`` 0, no speed limiter), from its start to ``until`` since launch (or
        until every joint is at rest), as an ``ArmMotion`` with the step ``dt`` (tau 0: the
        lag is in the integration). Float64; not to be read beyond ``until``."""
        n = reference.batch_size
        dt = self.dt
        t0 = reference.start
        q_rest = reference.q_rest
        dev, dtype = q_rest.device, torch.float64
        ref_end = float(reference.end.max()) if n else 0.0
        stop = ref_end + 10.0 if until is None else until  # at rest long before without until
        m_max = max(1, int(math.ceil((stop - float(t0.min())) / dt - 1e-9))) if n else 1
        steps_per_wp = reference.h / dt
        if (
            until is not None
            and n
            and reference.tau == 0.0
            and abs(steps_per_wp - round(steps_per_wp)) < 1e-9
            and use_kernels(q_rest, t0, reference.table)
        ):
            return self._execute_cpu(reference, m_max, int(round(steps_per_wp)), until)
        # The executed states in ArmMotion's table layout: (q, v) per step, then two rest
        # records after the last step written.
        table = torch.empty(n, m_max + 3, 12, dtype=dtype, device=dev)
        table[:, 0, 0:6], table[:, 0, 6:12] = q_rest, 0.0
        rows = torch.arange(n, device=dev)
        kernel = use_kernels(q_rest, t0)
        done = 0
        while done < m_max and n:
            c = min(_CHUNK, m_max - done)
            steps = torch.arange(done + 1, done + c + 1, dtype=dtype, device=dev) * dt
            t = (t0.unsqueeze(-1) + steps).reshape(-1)
            r, _ = reference.state_of(rows.repeat_interleave(c), t, velocity=False)
            r = r.reshape(n, c, 6)
            if kernel:
                _motor_kernel(_np(r), table.numpy(), done, *self._kernel_limits(), dt, self.tau)
            else:
                q, v = table[:, done, 0:6], table[:, done, 6:12]
                for j in range(c):
                    q, v = self.step(q, v, r[:, j])
                    table[:, done + j + 1, 0:6], table[:, done + j + 1, 6:12] = q, v
            done += c
            # Without a cut-off, stop once every swing is over and at rest.
            t_last = float((t0 + done * dt).min())
            if until is None and t_last > ref_end:
                last = table[:, done]
                dev_q = float((last[:, 0:6] - q_rest).abs().amax())
                if dev_q <= _SETTLED and float(last[:, 6:12].abs().amax()) <= _SETTLED:
                    break
        if done + 3 < table.shape[1]:
            table = table[:, : done + 3].contiguous()
        table[:, done + 1 :, 0:6] = q_rest.unsqueeze(1)
        table[:, done + 1 :, 6:12] = 0.0
        q, v = table[:, : done + 1, 0:6], table[:, : done + 1, 6:12]
        moving = ((q - q_rest.unsqueeze(1)).abs() > _SETTLED) | (v.abs() > _SETTLED)
        moving = moving.any(-1)  # [N, M + 1]
        idx = torch.arange(done + 1, device=dev)
        last_moving = torch.where(moving, idx, torch.zeros_like(idx)).amax(-1) if n else idx[:0]
        end = t0 + (last_moving + moving.any(-1).long()).to(dtype) * dt
        if until is not None:
            end = torch.maximum(end.clamp(max=max(until, 0.0)), t0)
        speed = v.abs().amax(1)
        accel = (v[:, 1:] - v[:, :-1]).abs().amax(1) / dt
        return ArmMotion(
            start=t0,
            h=dt,
            table=table,
            lag=table.new_empty(n, 0, 6),
            linear=torch.zeros(n, dtype=torch.bool, device=dev),
            tau=0.0,
            q_rest=q_rest,
            end=end,
            max_speed=speed,
            max_accel=accel,
            **_planned(reference),
        )

    def _execute_cpu(
        self, reference: ArmMotion, m_max: int, steps_per_wp: int, until: float
    ) -> ArmMotion:
        """:meth:`execute` on the CPU in one pass per joint (:func:`_execute_kernel`): the
        reference's cubic pieces evaluated at the steps, the motor steps and the bounds
        together (no reference samples, no passes over the result)."""
        n, dt = reference.batch_size, self.dt
        t0, q_rest = reference.start, reference.q_rest.to(torch.float64)
        table = torch.empty(n, m_max + 3, 12, dtype=torch.float64)
        speed = torch.empty(n, 6, dtype=torch.float64)
        accel = torch.empty_like(speed)
        last = torch.empty(n, dtype=torch.int64)
        p_speed, p_dv = torch.empty_like(speed), torch.empty_like(speed)
        t_rows = reference.table_rows if reference.table_rows is not None else torch.arange(n)
        _execute_kernel(
            _np(reference.table), _np(t_rows), _np(reference.linear), _np(q_rest),
            steps_per_wp, reference.table.shape[1] - 3, reference.h, m_max, dt, self.tau,
            *self._kernel_limits(), table.numpy(), speed.numpy(), accel.numpy(), last.numpy(),
            p_speed.numpy(), p_dv.numpy(),
        )  # fmt: skip
        end = t0 + (last + (last > 0).long()).to(torch.float64) * dt
        end = torch.maximum(end.clamp(max=max(until, 0.0)), t0)
        return ArmMotion(
            start=t0,
            h=dt,
            table=table,
            lag=table.new_empty(n, 0, 6),
            linear=torch.zeros(n, dtype=torch.bool),
            tau=0.0,
            q_rest=q_rest,
            end=end,
            max_speed=speed,
            max_accel=accel / dt,
            planned_speed=p_speed,
            planned_accel=p_dv / reference.h,
        )

    def _kernel_limits(self) -> tuple[np.ndarray, ...]:
        """``(V, A, lower, upper, skip_up, skip_lo)`` for :func:`_motor_kernel`: the limits,
        and per joint the distance to a position limit beyond which its braking bound is
        above ``V`` (no square root needed: ``D >= V^2 / (2 A) + V dt / 2``)."""
        v, a = self.velocity.to(torch.float64), self.accel.to(torch.float64)
        skip = v * v / (2.0 * a) + v * (0.5 * self.dt)
        return tuple(_np(x) for x in (v, a, self.lower.double(), self.upper.double(), skip))


def _planned(reference: ArmMotion) -> dict[str, torch.Tensor]:
    """``planned_speed``, ``planned_accel`` of :class:`ArmMotion` from the reference stream."""
    v = reference.waypoint_vel
    acc = (v[:, 1:] - v[:, :-1]).abs().amax(1) / reference.h if v.shape[1] > 1 else v[:, 0] * 0
    return {"planned_speed": v.abs().amax(1), "planned_accel": acc}


def _np(x: torch.Tensor) -> np.ndarray:
    """A contiguous numpy view (or copy) of the CPU tensor ``x``."""
    return np.ascontiguousarray(x.detach().numpy())


@numba.njit(cache=True, error_model="numpy")
def _joint_step(q, v, r, vm, am, qlo, qhi, sk, dt, inv):
    """One joint's :meth:`Motor.step` in scalars, shared by both CPU kernels: ``(q', v')``
    towards the reference ``r`` (``inv = tau + dt / 2``; bound V without the braking
    formula where the limit is farther than ``sk``)."""
    half = 0.5 * dt
    vc = (r - q - v * half) / inv
    d_up = max(qhi - q, 0.0)
    big_d = d_up - v * half
    if big_d >= sk:
        upper = vm
    elif big_d >= 0.0:
        upper = am * (math.sqrt(max(half * half + 2.0 * big_d / am, 0.0)) - half)
    else:
        upper = v - v * v * half / max(d_up, 1e-300)
    d_lo = max(q - qlo, 0.0)
    big_d = d_lo + v * half
    if big_d >= sk:
        lower = -vm
    elif big_d >= 0.0:
        lower = -am * (math.sqrt(max(half * half + 2.0 * big_d / am, 0.0)) - half)
    else:
        lower = v + v * v * half / max(d_lo, 1e-300)
    lo_v, hi_v = max(lower, -vm), min(upper, vm)
    v1 = min(max(vc, lo_v), hi_v) if lo_v <= hi_v else hi_v
    a_lo, a_hi = v - am * dt, v + am * dt
    v1 = min(max(v1, a_lo), a_hi) if a_lo <= a_hi else a_hi
    return q + (v + v1) * half, v1


@numba.njit(cache=True, error_model="numpy")
def _motor_kernel(r, table, done, vmax, amax, lo, hi, skip, dt, tau):
    """:meth:`Motor.step` per joint for the ``c`` steps of the reference chunk ``r [N, c,
    6]``, from the states at step ``done`` of ``table [N, M + 3, 12]`` (q at 0:6, v at 6:12)
    into the next ``c`` steps. Where a position limit is farther than ``skip`` (the braking
    bound is then above V) the bound is V without computing it; otherwise the same formulas
    as the torch ops (to round-off)."""
    n, c = r.shape[0], r.shape[1]
    half = 0.5 * dt
    inv = tau + half
    for i in range(n):
        for jj in range(6):
            q = table[i, done, jj]
            v = table[i, done, 6 + jj]
            vm, am, qlo, qhi, sk = vmax[jj], amax[jj], lo[jj], hi[jj], skip[jj]
            for j in range(c):
                q, v = _joint_step(q, v, r[i, j, jj], vm, am, qlo, qhi, sk, dt, inv)
                table[i, done + j + 1, jj] = q
                table[i, done + j + 1, 6 + jj] = v


@numba.njit(cache=True, error_model="numpy")
def _execute_kernel(
    ref, t_rows, linear, q_rest, sub, k, h, m_max, dt, tau, vmax, amax, lo, hi, skip,
    table, speed, dv_max, last, p_speed, p_dv,
):  # fmt: skip
    """:meth:`Motor.execute` per row and joint: the reference ``ref [N0, K + 3, 12]``
    (``ArmMotion``'s waypoint records, no lag; ``sub`` steps per waypoint interval) at the
    end of each step by ``ArmMotion.state_of``'s cubic (q_rest after the last interval),
    :func:`_motor_kernel`'s step, into ``table [N, m_max + 3, 12]`` with the rest records;
    ``speed``, ``dv_max [N, 6]`` the largest ``|v|`` and ``|v' - v|``; ``last [N]`` the last
    step at which any joint is away from rest (``_SETTLED``); ``p_speed``, ``p_dv [N, 6]``
    the reference's largest waypoint speed and velocity change over an interval (the
    intervals the steps reach: :func:`_planned`'s)."""
    n = q_rest.shape[0]
    half = 0.5 * dt
    inv = tau + half
    tol = 1e-9
    for i in range(n):
        tr = t_rows[i]
        lin = linear[i]
        lm = 0
        for jj in range(6):
            rest = q_rest[i, jj]
            q, v = rest, 0.0
            table[i, 0, jj] = rest
            table[i, 0, 6 + jj] = 0.0
            vm, am, qlo, qhi, sk = vmax[jj], amax[jj], lo[jj], hi[jj], skip[jj]
            smax, dmax = 0.0, 0.0
            cur = -1
            p0, c1, c2, c3 = rest, 0.0, 0.0, 0.0
            ps, pd = 0.0, 0.0
            for j in range(1, m_max + 1):
                idx = j // sub
                if idx != cur:  # the interval's cubic, once per interval
                    cur = idx
                    if idx >= k:
                        p0, c1, c2, c3 = rest, 0.0, 0.0, 0.0
                    else:
                        p0, v0 = ref[tr, idx, jj], ref[tr, idx, 6 + jj]
                        p1, v1 = ref[tr, idx + 1, jj], ref[tr, idx + 1, 6 + jj]
                        ps = max(ps, abs(v0), abs(v1))
                        pd = max(pd, abs(v1 - v0))
                        slope = (p1 - p0) / h
                        mm = (v0 + v1) + (-2.0) * slope
                        c1, c2, c3 = v0, ((slope - v0) - mm) / h, mm / (h * h)
                        if lin:
                            c1, c2, c3 = slope, 0.0, 0.0
                s = (j - idx * sub) * dt
                r = p0 + s * (c1 + s * (c2 + s * c3))
                v_prev = v
                q, v = _joint_step(q, v, r, vm, am, qlo, qhi, sk, dt, inv)
                dmax = max(dmax, abs(v - v_prev))
                smax = max(smax, abs(v))
                table[i, j, jj] = q
                table[i, j, 6 + jj] = v
                if j > lm and (abs(q - rest) > tol or abs(v) > tol):
                    lm = j
            for j in range(m_max + 1, m_max + 3):
                table[i, j, jj] = rest
                table[i, j, 6 + jj] = 0.0
            speed[i, jj] = smax
            dv_max[i, jj] = dmax
            p_speed[i, jj] = ps
            p_dv[i, jj] = pd
        last[i] = lm
