"""Ball trajectory prediction phi_ivp: free flight (eq. 1) plus table bounces (eq. 2).

The integrator is our own fixed-step RK4 rather than scipy's ``solve_ivp``: it is batched
over balls and runs on the GPU inside the simulator and the agents
(``benchmarks/bench_physics.py`` measures it against a loop of ``solve_ivp`` calls). Eq. (1)
and eq. (2) come from :mod:`ttrl.physics.dynamics`. Where :func:`ttrl.numerics.use_fast`
allows (CPU, no autograd) the same algorithm runs as a compiled numba kernel per ball
(:mod:`ttrl.physics._fast.flight`); elsewhere it is the torch loop below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ttrl.numerics import hermite, hermite_weights, use_fast
from ttrl.physics import dynamics
from ttrl.physics._checks import (
    check_batch,
    check_like,
    check_model,
    check_positive,
    check_positive_int,
    check_tensor,
)
from ttrl.physics._fast import flight as fast
from ttrl.physics._fast import spin as fast_spin
from ttrl.physics.model import BallModel

# Default largest internal RK4 step [s]: over 1.5 s at 10 ms RK4 is ~2e-8 m off (float64,
# tests/physics/test_ball_flight.py). Output samples inside a step come from the cubic
# Hermite dense output of the step (O(h^4)), as in scipy's solvers; at dt = 5 ms that halves
# the work.
MAX_STEP = 0.01
# The simulators' and the hit-point predictor's step (``max_step=COARSE_STEP``): 20 ms is
# ~3e-7 m and ~4e-6 m/s off the exact flight over 1.5 s (the test bounds: 1e-6 m, 1e-5 m/s),
# far below the mm the environment resolves, at a fraction of the 10 ms steps' cost (the
# loop is per-step overhead) and half as many bounce branches.
COARSE_STEP = 0.02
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
        spin: ball angular velocities [B, T, 3] [rad/s] when :func:`predict` was given a
            spin, else None.
    """

    t: torch.Tensor
    pos: torch.Tensor
    vel: torch.Tensor
    bounce: torch.Tensor
    spin: torch.Tensor | None = None


def _accel(
    vel: torch.Tensor, gravity: float, drag: float, lift: float = 0.0, decay: float = 0.0
) -> torch.Tensor:
    """Eq. (1) (:func:`ttrl.physics.dynamics.acceleration`) for component-major ``vel [3, N]``.

    A spinning ball's state is ``vel [6, N]`` (velocity, then spin): the rate is then
    :func:`ttrl.physics.dynamics.spin_acceleration` and :func:`~ttrl.physics.dynamics.spin_rate`
    stacked ``[6, N]``, and everything below that integrates ``vel`` carries the spin along.
    Component-major layout keeps every op a contiguous elementwise kernel (a norm over a
    trailing dim of size 3 is several times slower on CPU).
    """
    if vel.shape[0] == 3:
        return torch.stack(dynamics.acceleration(vel[0], vel[1], vel[2], gravity, drag))
    v, w = vel.unbind(0)[:3], vel.unbind(0)[3:]
    return torch.stack(
        (*dynamics.spin_acceleration(*v, *w, gravity, drag, lift), *dynamics.spin_rate(*w, decay))
    )


def _table_bounce(vel: torch.Tensor, k: torch.Tensor, model: BallModel) -> torch.Tensor:
    """Eq. (2) for the table on component-major ``vel [3, N]``, ``k = k_table [3, 1]``; a
    spinning ``vel [6, N]`` bounces by :func:`ttrl.physics.dynamics.table_bounce_state`
    (the friction contact when the model is spin-aware, else eq. 2 with the spin kept)."""
    if vel.shape[0] == 3:
        return torch.stack(dynamics.table_bounce(vel[0], vel[1], vel[2], k[0], k[1], k[2]))
    return torch.stack(dynamics.table_bounce_state(*vel.unbind(0), model))


def _lin(vel: torch.Tensor) -> torch.Tensor:
    """The linear velocity rows of a (possibly spinning, ``[6, N]``) state ``vel``."""
    return vel if vel.shape[0] == 3 else vel[:3]


def _rk4(pos, vel, h, gravity: float, drag: float, k1=None, lift: float = 0.0, decay=0.0):
    """One classical RK4 step of eq. (1) on component-major ``pos, vel [3, N]`` (or a
    spinning ``vel [6, N]``, :func:`_accel`); ``h`` a float or a per-column tensor [1, N],
    ``k1`` the rate at ``vel`` if known. The rate depends on the velocity (and spin) only,
    so the RK4 position average reduces to ``x + h v + h^2/6 (k1 + k2 + k3)``."""
    k1 = _accel(vel, gravity, drag, lift, decay) if k1 is None else k1
    k2 = _accel(vel + (0.5 * h) * k1, gravity, drag, lift, decay)
    k3 = _accel(vel + (0.5 * h) * k2, gravity, drag, lift, decay)
    k4 = _accel(vel + h * k3, gravity, drag, lift, decay)
    new_pos = pos + h * _lin(vel) + (h * h / 6.0) * _lin(k1 + k2 + k3)
    new_vel = vel + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    return new_pos, new_vel


def _lo(x: torch.Tensor, lo: float) -> torch.Tensor:
    """``max(x, lo)`` elementwise."""
    return x.clamp_min(lo)


def _hi(x: torch.Tensor, hi: float) -> torch.Tensor:
    """``min(x, hi)`` elementwise."""
    return x.clamp_max(hi)


def _down_crossing(c, vz, az):
    """Time [1, n] at which ``c + vz t + az t^2 / 2`` (height over the contact plane) falls
    through 0: the later root when rising first (``vz > 0``, so ``az < 0``), else the first;
    written without cancellation. Not meaningful for columns that do not cross.
    """
    sq = torch.sqrt(_lo(vz * vz - 2.0 * az * c, 0.0))
    falling_t = 2.0 * c / _lo(sq - vz, 1e-30)
    rising_t = (vz + sq) / _lo(-az, 1e-30)
    return torch.where(vz > 0, rising_t, falling_t)


def _hops(p, v, r, k, model: BallModel):
    """State after ``r [1, n]`` (or ``[F, 1, n]``) s of the hops that follow a bounce so
    slow that the ball meets the table again within the same step (it is coming to rest;
    eq. 2 applied infinitely often converges in finite, Zeno, time).

    ``p [3, n]`` is at the contact height, ``v [3, n]`` just after the bounce. Closed form
    of eq. (1) without drag (the ball moves at most a few cm/s vertically, so drag is far
    below 1 um here): hop ``j`` lasts ``2 vz q^j / g`` (``q = -k_z``) with tangential
    velocity ``v_t k_t^j``; after the last hop the ball rests on the table (v = 0).
    """
    zc, gm = model.contact_height, model.gravity
    q = _hi(-k[2:3], 1.0 - 1e-6)  # [1, 1]
    kt = k[:2]
    kq = _hi(kt * q, 1.0 - 1e-6)  # [2, 1]
    vz = _lo(v[2:3], 0.0)
    period = 2.0 * vz / gm  # first hop [1, n]
    rest = r >= period / (1.0 - q)  # all hops done
    ratio = _hi(_lo(1.0 - r * (1.0 - q) / _lo(period, 1e-30), 1e-30), 1.0)
    n = torch.where(rest, 0.0 * r, torch.floor(torch.log(ratio) / torch.log(q)))  # whole hops in r
    # A spinning ball's spin rows ride along unchanged through the hops (a ball coming to
    # rest within a step; its spin no longer moves it measurably).
    qn = q**n
    s = _lo(r - period * (1.0 - qn) / (1.0 - q), 0.0)  # time into the current hop
    vt = v[:2]
    xy = p[:2] + vt * period * (1.0 - kq**n) / (1.0 - kq) + vt * kt**n * s
    vz_n = vz * qn
    z = zc + vz_n * s - 0.5 * gm * s * s
    xy = torch.where(rest, p[:2] + vt * period / (1.0 - kq), xy)
    z = torch.where(rest, 0.0 * z + zc, z)
    # axis -2: r may carry a leading dim of sample times ([F, 1, n] -> [F, 3, n]).
    rows = [vt * kt**n, vz_n - gm * s]
    if v.shape[0] == 6:
        rows.append(v[3:] + 0.0 * s)
    new_v = torch.where(rest, 0.0 * v, torch.concatenate(rows, axis=-2))
    return torch.concatenate([xy, z], axis=-2), new_v


def _surely_off(p0, v0, p1, h: float, model: BallModel):
    """Columns ``[n]`` of a step from ``p0`` (velocity ``v0``) to ``p1`` ``[3, n]`` whose
    whole path lies off the table's footprint in x or y: a plane crossing there cannot be a
    bounce. The path leaves the chord by at most ``|a| h^2 / 8``; ``|a|`` is bounded by
    :func:`ttrl.physics.dynamics.acceleration_bound` at ``|v0| + g h`` (the forces only
    slow the ball, gravity adds at most ``g h``), taken four times over as slack."""
    v = _lin(v0)
    speed = torch.sqrt((v * v).sum(0)) + model.gravity * h
    bound = dynamics.acceleration_bound(speed, model)
    if v0.shape[0] == 6:  # + |lift w x v| <= lift |w| |v| (the spin only decays)
        bound = bound + model.lift * torch.sqrt((v0[3:] * v0[3:]).sum(0)) * speed
    margin = bound * (0.5 * h * h) + 1e-6
    half = (model.table.half_length, model.table.half_width)
    off = None
    for c in (0, 1):
        lo, hi = torch.minimum(p0[c], p1[c]), torch.maximum(p0[c], p1[c])
        out = (lo > half[c] + margin) | (hi < -half[c] - margin)
        off = out if off is None else off | out
    return off


def _bounce_in_step(p0, v0, a0, h: float, fracs: tuple[float, ...], g, k, model):
    """Columns ``p0, v0 [3, n]`` (acceleration ``a0``) that cross the contact plane
    downwards within a step of ``h`` s.

    Finds the crossing time ``tau`` (the downward root of the quadratic in time at the step
    start, RK4 to it, the same on the local quadratic there, a Taylor move of the state
    onto the root: the left-over error is O(jerk d^3), far below 1e-12 m, and none without
    drag), applies eq. (2) with ``K_table`` there when the contact point lies in the table
    footprint, and integrates the remaining ``h - tau`` (by :func:`_hops` if the ball would
    meet the table again within the step). Balls off the footprint just pass the plane
    (free flight split at ``tau``).

    Returns ``(pos, vel, acc)`` [3, n] at the step end, ``tau [n]``, ``flag [n]`` (a bounce
    worth reporting: eq. 2 applied to a ball that arrived moving, not resting) and the
    samples ``[(pos, vel)]`` at the interior fractions ``fracs`` of the step (cubic Hermite
    on the side of ``tau`` they fall on).
    """
    zc, drag, sp = model.contact_height, model.drag, (model.lift, model.spin_decay)
    tau0 = _hi(_lo(_down_crossing(p0[2:3] - zc, v0[2:3], a0[2:3]), 0.0), h)
    p, v = _rk4(p0, v0, tau0, g, drag, a0, *sp)
    a = _accel(v, g, drag, *sp)
    tau = _hi(_lo(tau0 + _down_crossing(p[2:3] - zc, v[2:3], a[2:3]), 0.0), h)
    d = tau - tau0
    p = p + _lin(v) * d + (0.5 * d * d) * _lin(a)
    v_in = v + a * d
    on = (torch.abs(p[0]) <= model.table.half_length) & (torch.abs(p[1]) <= model.table.half_width)
    flag = on & (v_in[2] < -_REST_SPEED)
    v_out = torch.where(on, _table_bounce(v_in, k, model), v_in)
    a_out = _accel(v_out, g, drag, *sp)
    rest_h = h - tau
    p_end, v_end = _rk4(p, v_out, rest_h, g, drag, a_out, *sp)
    again = on & (p_end[2] < zc)
    # Skip the (rare) hop branch when nothing needs it, except on accelerators (no sync).
    hopping = p.device.type != "cpu" or bool(again.any())
    if hopping:
        p_c = torch.concatenate([p[:2], 0.0 * p[2:3] + zc])
        p_hop, v_hop = _hops(p_c, v_out, rest_h, k, model)
        p_end = torch.where(again, p_hop, p_end)
        v_end = torch.where(again, v_hop, v_end)
    a_end = _accel(v_end, g, drag, *sp)
    samples = []
    if fracs:
        a_in = _accel(v_in, g, drag, *sp)
        t_pre = _lo(tau, 1e-30)
        t_post = _lo(rest_h, 1e-30)
        # All interior samples at once: times [F, 1, 1] broadcast to [F, 3, n] samples.
        t = torch.tensor(fracs, dtype=p0.dtype, device=p0.device).mul(h).view(-1, 1, 1)
        w = hermite_weights(_hi(t / t_pre, 1.0))
        pre = (
            hermite(p0, _lin(v0), p, _lin(v_in), tau, w),
            hermite(v0, a0, v_in, a_in, tau, w),
        )
        w = hermite_weights(_lo((t - tau) / t_post, 0.0))
        post_p = hermite(p, _lin(v_out), p_end, _lin(v_end), rest_h, w)
        post_v = hermite(v_out, a_out, v_end, a_end, rest_h, w)
        if hopping:
            p_hop, v_hop = _hops(p_c, v_out, _lo(t - tau, 0.0), k, model)
            post_p = torch.where(again, p_hop, post_p)
            post_v = torch.where(again, v_hop, post_v)
        before = t < tau
        sp, sv = torch.where(before, pre[0], post_p), torch.where(before, pre[1], post_v)
        samples = [(sp[j], sv[j]) for j in range(len(fracs))]
    return p_end, v_end, a_end, tau[0], flag, samples


def _step_with_table(
    p: torch.Tensor,
    v: torch.Tensor,
    a: torch.Tensor,
    h: float,
    fracs: tuple[float, ...],
    g: float,
    k: torch.Tensor,
    model: BallModel,
    sync_free: bool,
) -> tuple[
    torch.Tensor, torch.Tensor, torch.Tensor, list[tuple[torch.Tensor, torch.Tensor]], object
]:
    """One RK4 step of ``h`` s of component-major ``p, v [3, B]`` (``a`` = eq. 1 at ``v``)
    with the table bounce at its exact instant (:func:`_bounce_in_step`), and the samples
    at the interior step fractions ``fracs`` (Hermite dense output).

    Returns ``(pos, vel, acc)`` at the step end, the interior samples ``[(pos, vel)]`` and
    the bounces: None (none), or ``(columns [n], tau [n])`` with the balls that bounced and
    when (s into the step), as a tensor pair on the accelerator path (``tau = inf`` where
    no bounce).

    ``sync_free`` (used on accelerators) computes the bounce branch for every column and
    selects with ``torch.where``: no host synchronisation. Otherwise (CPU with autograd;
    without autograd :func:`predict` runs the compiled kernel) only the crossing columns
    are gathered and handled.
    """
    zc, drag, sp = model.contact_height, model.drag, (model.lift, model.spin_decay)
    new_p, new_v = _rk4(p, v, h, g, drag, a, *sp)
    new_a = _accel(new_v, g, drag, *sp)
    samples = [
        (hermite(p, _lin(v), new_p, _lin(new_v), h, w), hermite(v, a, new_v, new_a, h, w))
        for w in map(hermite_weights, fracs)
    ]
    if sync_free:
        cand = (p[2] >= zc - _PLANE_SLACK) & (new_p[2] < zc)
        bp, bv, ba, tau, flag, bs = _bounce_in_step(p, v, a, h, fracs, g, k, model)
        sel = cand  # off-footprint crossings came back as free flight split at tau: as good
        samples = [
            (torch.where(sel, sp, s0), torch.where(sel, sv, s1))
            for (s0, s1), (sp, sv) in zip(samples, bs, strict=True)
        ]
        tau = torch.where(cand & flag, tau, torch.full_like(tau, math.inf))
        return (
            torch.where(sel, bp, new_p),
            torch.where(sel, bv, new_v),
            torch.where(sel, ba, new_a),
            samples,
            tau,
        )
    cand = (p[2] >= zc - _PLANE_SLACK) & (new_p[2] < zc)
    if not bool(cand.any()):
        return new_p, new_v, new_a, samples, None
    idx = cand.nonzero()[:, 0]
    # Crossings whose whole step lies off the footprint keep the plain step (a crossing
    # there is no bounce, and the same path to RK4's ~1e-12 m as the free flight split at
    # the crossing); the rest get the exact in-step bounce.
    idx = idx[~_surely_off(p[:, idx], v[:, idx], new_p[:, idx], h, model)]
    if idx.numel() == 0:
        return new_p, new_v, new_a, samples, None
    sub = [x.index_select(1, idx) for x in (p, v, a)]
    bp, bv, ba, tau, flag, bs = _bounce_in_step(*sub, h, fracs, g, k, model)
    samples = [
        (s0.index_copy(1, idx, sp), s1.index_copy(1, idx, sv))
        for (s0, s1), (sp, sv) in zip(samples, bs, strict=True)
    ]
    out = [x.index_copy(1, idx, y) for x, y in ((new_p, bp), (new_v, bv), (new_a, ba))]
    return *out, samples, (idx[flag], tau[flag])


def predict(
    pos: torch.Tensor,
    vel: torch.Tensor,
    horizon: float,
    dt: float,
    model: BallModel,
    *,
    substeps: int | None = None,
    resolve: torch.Tensor | int | None = None,
    max_step: float = MAX_STEP,
    spin: torch.Tensor | None = None,
) -> BallTrajectory:
    """phi_ivp of section II-B-1: predict ball states with eq. (1) and table bounces by eq. (2).

    Args:
        pos: initial ball centre positions [B, 3] [m], world frame.
        vel: initial velocities [B, 3] [m/s], world frame (same dtype/device as ``pos``;
            float32 or float64, any device).
        horizon: prediction horizon [s] (the paper uses T_pred = 1.5 s, III-B).
        dt: output sample period [s]; samples at t = 0, dt, ..., <= horizon.
        model: the ball model.
        substeps: RK4 steps per output sample. Default: one RK4 step of at most
            ``max_step`` spanning ``floor(max_step / dt)`` samples, those inside it from
            the step's cubic Hermite dense output, or ``ceil(dt / max_step)`` steps per
            sample when ``dt > max_step``.
        max_step: largest RK4 step [s] (default ``MAX_STEP``, 10 ms; ``COARSE_STEP``, 20 ms,
            for the simulators).
        spin: initial angular velocities [B, 3] [rad/s] (None: the spinless model). Given,
            the state carries the spin: the Magnus force (``model.lift``) and spin decay in
            flight, the friction contact of the table bounce
            (:func:`ttrl.physics.dynamics.contact_bounce`), and the trajectory has ``spin``;
            it runs the torch loop (no compiled kernel). With zero spin and ``lift = 0`` or
            no bounce it equals the spinless prediction (to round-off).
        resolve: None (default: every bounce), or the number of table bounces to apply per
            ball (an int or ``[B]`` int64, >= 0), for callers that stop reading a ball at a
            later bounce. Such a bounce is still flagged in ``bounce`` (its instant from the
            local quadratic of the step, ~1e-9 s off the exact one), but the ball's states
            from that step on are unspecified (on the CPU it passes through the table, and
            no further bounce is flagged; elsewhere it may be resolved as usual).

    Returns:
        :class:`BallTrajectory` with ``T = floor(horizon / dt) + 1`` samples, dtype and
        device of ``pos``. A bounce happens when the ball's bottom (z - radius) meets the
        table top moving down with the contact point inside the footprint; the bounce
        instant is solved inside the step, so detection adds no error. Elsewhere the ball
        passes the plane (it fell past the table's edge). A ball that comes to rest on
        the table (its hops shorter than a step) stays on it.

    Raises:
        ValueError: naming the argument, for wrong shapes, dtypes, NaN/inf or non-positive
            ``horizon``/``dt``/``substeps``.
    """
    if spin is not None:
        spin = _check_finite("spin", check_tensor("spin", spin, (None, 3), finite=False))
    plain = (
        fast.plain_input(pos, vel, horizon, dt, model, substeps, max_step)
        if use_fast() and spin is None
        else None
    )
    if plain is None:  # anything but the common case, bad input included: the full checks
        pos = _check_finite("pos", check_tensor("pos", pos, (None, 3), finite=False))
        vel = _check_finite("vel", check_tensor("vel", vel, (None, 3), finite=False))
        check_like(("pos", "vel"), (pos, vel))
        check_batch(("pos", "vel"), (pos, vel))
        horizon = check_positive("horizon", horizon)
        dt = check_positive("dt", dt)
        model = check_model(model)
        if substeps is not None:
            substeps = check_positive_int("substeps", substeps)
        max_step = check_positive("max_step", max_step)
        if spin is not None:
            check_like(("pos", "spin"), (pos, spin))
            check_batch(("pos", "spin"), (pos, spin))
    n_out = math.floor(horizon / dt + 1e-9) + 1
    if resolve is not None:
        resolve = fast.check_resolve(resolve, pos.shape[0])
    if plain is None and spin is None and use_fast(pos, vel):
        plain = tuple(np.ascontiguousarray(x.detach().numpy()) for x in (pos, vel))
    if plain is not None:
        out = fast.integrate_cpu(*plain, n_out, dt, substeps, max_step, model, resolve)
        return BallTrajectory(*out)
    schedule = _schedule(n_out, dt, substeps, max_step)
    state = vel if spin is None else torch.cat((vel, spin), 1)
    return _integrate(pos, state, n_out, dt, schedule, model, sync_free=pos.device.type != "cpu")


# Longest query time predict_at takes [s]: a ball flight lasts about a second, so larger
# times are a unit slip (milliseconds) rather than a request.
MAX_QUERY_TIME = 10.0


@dataclass(frozen=True)
class BallStates:
    """Ball states at query times (:func:`predict_at`), world frame.

    Attributes:
        pos: positions [B, Q, 3] [m]; vel: velocities [B, Q, 3] [m/s].
        spin: angular velocities [B, Q, 3] [rad/s] when a spin was given, else None.
    """

    pos: torch.Tensor
    vel: torch.Tensor
    spin: torch.Tensor | None = None


def predict_at(
    pos: torch.Tensor,
    vel: torch.Tensor,
    times: torch.Tensor,
    model: BallModel,
    *,
    spin: torch.Tensor | None = None,
    max_step: float = MAX_STEP,
) -> BallStates:
    """Ball states at arbitrary times (e.g. a camera's time stamps): :func:`predict` on a
    ``max_step`` grid, then the cubic Hermite interpolant of each step (O(h^4): ~1e-8 m at
    10 ms), or, in a step holding a table bounce, the second-order Taylor expansion from the
    side of the bounce the query falls on (the bounce instant from the step's local
    quadratic; ~1e-6 m at 10 ms).

    Args:
        pos, vel: initial states [B, 3] (m, m/s), world frame, at time 0.
        times: query times [B, Q] or [Q] (shared) [s] after the initial state, in
            ``[0, MAX_QUERY_TIME]``, any order.
        model: the ball model; spin: initial spins [B, 3] [rad/s] or None (spinless).
        max_step: largest RK4 step of the underlying :func:`predict`.

    Returns:
        :class:`BallStates` [B, Q, 3].

    Raises:
        ValueError: naming the argument, for bad shapes, NaN/inf, negative times, or times
            beyond ``MAX_QUERY_TIME`` (milliseconds given for seconds).
    """
    pos = check_tensor("pos", pos, (None, 3))
    times = check_tensor("times", times)
    if times.dim() == 1:
        times = times.expand(pos.shape[0], -1)
    times = check_tensor("times", times, (pos.shape[0], None))
    check_like(("pos", "times"), (pos, times))
    if times.numel() and float(times.min()) < 0:
        raise ValueError("times: must be >= 0 (seconds after the initial state)")
    if times.numel() and float(times.max()) > MAX_QUERY_TIME:
        raise ValueError(
            f"times: up to {MAX_QUERY_TIME} s expected, got {float(times.max()):.4g} "
            "(milliseconds instead of seconds?)"
        )
    max_step = check_positive("max_step", max_step)
    model = check_model(model)
    if spin is not None:
        spin = check_tensor("spin", spin, (pos.shape[0], 3))
        if use_fast(pos, vel, spin, times):
            return _spin_states_at(pos, vel, spin, times, model, max_step)
    dt = max_step
    horizon = (float(times.max()) if times.numel() else 0.0) + 2 * dt
    traj = predict(pos, vel, horizon, dt, model, max_step=max_step, spin=spin)
    n = traj.t.shape[0]
    idx = torch.clamp(torch.floor(times / dt).long(), 0, n - 2)  # [B, Q]
    s = times - idx.to(times.dtype) * dt
    state = traj.vel if traj.spin is None else torch.cat((traj.vel, traj.spin), -1)
    rows = torch.arange(pos.shape[0], device=pos.device).unsqueeze(1)
    p0, p1 = traj.pos[rows, idx], traj.pos[rows, idx + 1]  # [B, Q, 3]
    v0, v1 = state[rows, idx], state[rows, idx + 1]  # [B, Q, 3 or 6]
    g, drag, sp = model.gravity, model.drag, (model.lift, model.spin_decay)

    def rate(v: torch.Tensor) -> torch.Tensor:
        flat = v.reshape(-1, v.shape[-1]).T
        return _accel(flat, g, drag, *sp).T.reshape(v.shape)

    a0, a1 = rate(v0), rate(v1)
    w = hermite_weights((s / dt).unsqueeze(-1))
    out_p = hermite(p0, v0[..., :3], p1, v1[..., :3], dt, w)
    out_v = hermite(v0, a0, v1, a1, dt, w)
    hit = traj.bounce[rows, idx + 1]
    if bool(hit.any()):
        tau = _down_crossing(p0[..., 2] - model.contact_height, v0[..., 2], a0[..., 2])  # [B, Q]
        before = (s < tau).unsqueeze(-1)
        r = torch.where(before, s.unsqueeze(-1), (s - dt).unsqueeze(-1))
        pb, vb, ab = (torch.where(before, x0, x1) for x0, x1 in ((p0, p1), (v0, v1), (a0, a1)))
        tp = pb + vb[..., :3] * r + 0.5 * ab[..., :3] * r * r
        tv = vb + ab * r
        out_p = torch.where(hit.unsqueeze(-1), tp, out_p)
        out_v = torch.where(hit.unsqueeze(-1), tv, out_v)
    return BallStates(
        out_p, out_v[..., :3], None if traj.spin is None else out_v[..., 3:].contiguous()
    )


def _spin_states_at(
    pos: torch.Tensor,
    vel: torch.Tensor,
    spin: torch.Tensor,
    times: torch.Tensor,
    model: BallModel,
    max_step: float,
) -> BallStates:
    """:func:`predict_at` with spin by the compiled kernel (:mod:`ttrl.physics._fast.spin`)."""
    vel = check_tensor("vel", vel, (pos.shape[0], 3))
    check_like(("pos", "vel", "spin"), (pos, vel, spin))
    k = model.k_table
    c = np.array(
        [
            model.gravity, model.drag, model.lift, model.spin_decay, model.contact_height,
            model.table.half_length, model.table.half_width, k[0], k[1], k[2],
            model.friction_inv(), model.radius, model.inertia, float(model.spinning), max_step,
        ]
    )  # fmt: skip
    state = torch.cat((pos, vel, spin), 1).to(torch.float64).numpy()
    tq = np.ascontiguousarray(times.to(torch.float64).numpy())
    order = np.ascontiguousarray(np.argsort(tq, axis=1, kind="stable"))
    out = np.empty((*tq.shape, 9))
    fast_spin.states_at(np.ascontiguousarray(state), tq, order, c, out)
    o = torch.as_tensor(out, dtype=pos.dtype)
    return BallStates(o[..., :3], o[..., 3:6], o[..., 6:])


def _check_finite(name: str, x: torch.Tensor) -> torch.Tensor:
    """``x`` if it has no NaN/inf, else ValueError naming ``name``; numpy's test on the CPU
    costs a fraction of torch's two kernels on these small tensors."""
    if x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64):
        ok = np.isfinite(x.detach().numpy()).all()
    else:
        ok = torch.isfinite(x).all()
    if not bool(ok):
        raise ValueError(f"{name}: contains NaN or inf")
    return x


def chunk_samples(dt: float, seconds: float, max_step: float = MAX_STEP) -> int:
    """Samples of ``dt`` in a prediction chunk of about ``seconds`` that ends on an RK4 step
    end: predicting chunk after chunk, each from the last chunk's final state, repeats the
    steps of one long :func:`predict` call (same ``max_step``) exactly (it takes
    ``floor(max_step / dt)`` samples per step when ``dt <= max_step``, one step or more per
    sample otherwise)."""
    per_step = max(1, math.floor(max_step / dt + 1e-9)) if dt <= max_step else 1
    return per_step * max(1, round(seconds / (per_step * dt)))


def _schedule(
    n_out: int, dt: float, substeps: int | None, max_step: float = MAX_STEP
) -> list[tuple[float, tuple[float, ...], int]]:
    """RK4 steps as ``(h, interior sample fractions, samples ending here)``: each step ends
    on an output sample (``samples`` of them passed, 0 for a substep)."""
    if substeps is None and dt <= max_step:
        m = max(1, math.floor(max_step / dt + 1e-9))  # samples per step
        steps, left = [], n_out - 1
        while left > 0:
            r = min(m, left)
            steps.append((r * dt, tuple(j / r for j in range(1, r)), r))
            left -= r
        return steps
    n_sub = substeps if substeps is not None else math.ceil(dt / max_step - 1e-9)
    one = [(dt / n_sub, (), 0)] * (n_sub - 1) + [(dt / n_sub, (), 1)]
    return one * (n_out - 1)


def _integrate(
    pos: torch.Tensor,
    vel: torch.Tensor,
    n_out: int,
    dt: float,
    schedule: list[tuple[float, tuple[float, ...], int]],
    model: BallModel,
    sync_free: bool,
) -> BallTrajectory:
    """The loop of :func:`predict` on checked input; ``sync_free`` picks the accelerator path."""
    g = model.gravity
    k = model.k_table_tensor(pos).unsqueeze(-1)
    b = pos.shape[0]
    out_pos = pos.new_empty(n_out, 3, b)  # component-major inside, [B, T, 3] outside
    out_vel = pos.new_empty(n_out, vel.shape[1], b)  # [T, 6, B] for a spinning state
    bounce = torch.zeros(n_out, b, dtype=torch.bool, device=pos.device)
    p, v = pos.T.contiguous(), vel.T.contiguous()
    a = _accel(v, g, model.drag, model.lift, model.spin_decay)
    out_pos[0], out_vel[0] = p, v
    i = 0  # last sample written
    times_of: dict[tuple[float, tuple[float, ...]], torch.Tensor] = {}
    for h, fracs, n_samples in schedule:
        end = i + n_samples
        p, v, a, samples, hits = _step_with_table(p, v, a, h, fracs, g, k, model, sync_free)
        for j, (sp, sv) in enumerate(samples):
            out_pos[i + 1 + j], out_vel[i + 1 + j] = sp, sv
        if hits is not None:
            # Flag the first sample at or after each bounce: an interior one, the step's
            # last, or (after a substep that ends on no sample) the next one.
            key = (h, fracs)
            if key not in times_of:  # built once per step kind: no host-device copies later
                times_of[key] = torch.tensor([f * h for f in fracs], dtype=a.dtype, device=a.device)
            times = times_of[key]
            if sync_free:  # hits = tau [B], inf where no bounce
                first = torch.searchsorted(times, hits.contiguous())
                rows = torch.arange(max(n_samples, 1), device=a.device).unsqueeze(1)
                bounce[i + 1 : i + 1 + rows.shape[0]] |= (first == rows) & torch.isfinite(hits)
            else:
                cols, tau = (torch.as_tensor(x, device=a.device) for x in hits)
                first = torch.searchsorted(times, tau.to(a.dtype).contiguous())
                bounce[i + 1 + first, cols] = True
        if n_samples:
            i = end
            out_pos[i], out_vel[i] = p, v
    t = torch.arange(n_out, dtype=pos.dtype, device=pos.device) * dt
    vel_all = _to_batch_major(out_vel)
    return BallTrajectory(
        t=t,
        pos=_to_batch_major(out_pos),
        vel=vel_all[..., :3] if vel.shape[1] == 6 else vel_all,
        bounce=bounce.T.contiguous(),
        spin=vel_all[..., 3:] if vel.shape[1] == 6 else None,
    )


def _to_batch_major(x: torch.Tensor) -> torch.Tensor:
    """[T, C, B] -> contiguous [B, T, C]; one 2-D transpose (faster on CPU than the
    equivalent 3-D permute copy)."""
    t, c, b = x.shape
    return x.view(t * c, b).t().contiguous().view(b, t, c)
