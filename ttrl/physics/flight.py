"""Ball trajectory prediction phi_ivp: free flight (eq. 1) plus table bounces (eq. 2).

The integrator is our own fixed-step RK4 rather than scipy's ``solve_ivp``: it is batched
over balls and runs on the GPU inside the simulator and the agents
(``benchmarks/bench_physics.py`` measures it against a loop of ``solve_ivp`` calls). On the
CPU without autograd the same algorithm runs as a compiled numba kernel, per ball in scalar
code (:mod:`ttrl.physics._flight_kernels`); elsewhere it is the torch loop below.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch

from ttrl.physics import _flight_kernels as kernels
from ttrl.physics._checks import (
    check_batch,
    check_like,
    check_model,
    check_positive,
    check_positive_int,
    check_tensor,
)
from ttrl.physics.model import BallModel

# Default largest internal RK4 step [s]: over 1.5 s at 10 ms RK4 is ~2e-8 m off (float64,
# tests/physics/test_ball_flight.py). Output samples inside a step come from the cubic
# Hermite dense output of the step (O(h^4)), as in scipy's solvers; at dt = 5 ms that halves
# the work.
MAX_STEP = 0.01
# The simulators' and the hit-point predictor's step (``max_step=COARSE_STEP``): 20 ms is
# ~3e-7 m and ~4e-6 m/s off the exact flight over 1.5 s (the test bounds: 1e-6 m, 1e-5 m/s),
# far below the mm the environment resolves, at about 60 % of the 10 ms steps' cost (the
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
    pos: torch.Tensor,
    vel: torch.Tensor,
    h: float | torch.Tensor,
    g: torch.Tensor,
    drag: float,
    k1: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One classical RK4 step of eq. (1) on component-major ``pos, vel [3, N]``.

    ``h`` is a float or a per-column tensor [1, N]; ``k1`` the acceleration at ``vel`` if
    known. The acceleration
    depends on the velocity only, so the RK4 position average reduces to
    ``x + h v + h^2/6 (k1 + k2 + k3)``.
    """
    half = 0.5 * h
    k1 = _accel(vel, g, drag) if k1 is None else k1
    k2 = _accel(_axpy(vel, half, k1), g, drag)
    k3 = _accel(_axpy(vel, half, k2), g, drag)
    k4 = _accel(_axpy(vel, h, k3), g, drag)
    s = k1 + k2
    s += k3
    k4 = torch.add(k4, s, alpha=2.0).sub_(k1)  # k1 + 2k2 + 2k3 + k4
    return _axpy(_axpy(pos, h, vel), h * h / 6.0, s), _axpy(vel, h / 6.0, k4)


def _hermite_weights(s: float) -> tuple[float, float, float, float]:
    """Cubic Hermite basis (h00, h01, h10, h11) at ``s`` in [0, 1]."""
    s2, s3 = s * s, s * s * s
    return 2 * s3 - 3 * s2 + 1, 3 * s2 - 2 * s3, s3 - 2 * s2 + s, s3 - s2


def _hermite(
    x0: torch.Tensor,
    d0: torch.Tensor,
    x1: torch.Tensor,
    d1: torch.Tensor,
    h: float,
    s: float,
) -> torch.Tensor:
    """Cubic Hermite interpolant at fraction ``s`` of a step ``h`` from values ``x`` and
    time derivatives ``d`` at both ends (torch, scalar ``s``: four fused kernels)."""
    w00, w01, w10, w11 = _hermite_weights(s)
    return torch.mul(x0, w00).add_(x1, alpha=w01).add_(d0, alpha=h * w10).add_(d1, alpha=h * w11)


# The bounce branch below (the torch loop's, for accelerators and autograd) is written with
# plain operators in a fixed order: the CPU kernel (ttrl/physics/_flight_kernels.py) repeats
# these operations in the same order per ball, and its tests compare the two.


def _lo(x: torch.Tensor, lo: float) -> torch.Tensor:
    """``max(x, lo)`` elementwise."""
    return x.clamp_min(lo)


def _hi(x: torch.Tensor, hi: float) -> torch.Tensor:
    """``min(x, hi)`` elementwise."""
    return x.clamp_max(hi)


def _acc_x(v, g, drag: float):
    """Eq. (1) for component-major ``v [3, n]``, as plain operators (the kernel's order)."""
    return g - (drag * torch.sqrt((v * v).sum(0))) * v


def _rk4_x(pos, vel, h, g, drag: float, k1=None):
    """:func:`_rk4` as plain operators (the kernel's order); ``h`` a float or [1, n]."""
    k1 = _acc_x(vel, g, drag) if k1 is None else k1
    k2 = _acc_x(vel + (0.5 * h) * k1, g, drag)
    k3 = _acc_x(vel + (0.5 * h) * k2, g, drag)
    k4 = _acc_x(vel + h * k3, g, drag)
    new_pos = pos + h * vel + (h * h / 6.0) * (k1 + k2 + k3)
    new_vel = vel + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    return new_pos, new_vel


def _hermite_w(s):
    """Cubic Hermite basis (h00, h01, h10, h11) at array fractions ``s`` (operators only)."""
    s2 = s * s
    s3 = s2 * s
    return 2 * s3 - 3 * s2 + 1, 3 * s2 - 2 * s3, s3 - 2 * s2 + s, s3 - s2


def _hermite_x(x0, d0, x1, d1, h, w):
    """:func:`_hermite` with array step ``h [1, n]`` and weights ``w`` of :func:`_hermite_w`."""
    return w[0] * x0 + w[1] * x1 + h * (w[2] * d0 + w[3] * d1)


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
    qn = q**n
    s = _lo(r - period * (1.0 - qn) / (1.0 - q), 0.0)  # time into the current hop
    vt = v[:2]
    xy = p[:2] + vt * period * (1.0 - kq**n) / (1.0 - kq) + vt * kt**n * s
    vz_n = vz * qn
    z = zc + vz_n * s - 0.5 * gm * s * s
    xy = torch.where(rest, p[:2] + vt * period / (1.0 - kq), xy)
    z = torch.where(rest, 0.0 * z + zc, z)
    # axis -2: r may carry a leading dim of sample times ([F, 1, n] -> [F, 3, n]).
    new_v = torch.where(rest, 0.0 * v, torch.concatenate([vt * kt**n, vz_n - gm * s], axis=-2))
    return torch.concatenate([xy, z], axis=-2), new_v


def _surely_off(p0, v0, p1, h: float, model: BallModel):
    """Columns ``[n]`` of a step from ``p0`` (velocity ``v0``) to ``p1`` ``[3, n]`` whose
    whole path lies off the table's footprint in x or y: a plane crossing there cannot be a
    bounce. The path leaves the chord by at most ``|a| h^2 / 8``; ``|a|`` is bounded by
    ``g + C_d (|v0| + g h)^2`` (drag only slows the ball, gravity adds at most ``g h``),
    taken four times over as slack."""
    g = model.gravity
    speed = torch.sqrt((v0 * v0).sum(0)) + g * h
    margin = (g + model.drag * speed * speed) * (0.5 * h * h) + 1e-6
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
    zc, drag = model.contact_height, model.drag
    tau0 = _hi(_lo(_down_crossing(p0[2:3] - zc, v0[2:3], a0[2:3]), 0.0), h)
    p, v = _rk4_x(p0, v0, tau0, g, drag, k1=a0)
    a = _acc_x(v, g, drag)
    tau = _hi(_lo(tau0 + _down_crossing(p[2:3] - zc, v[2:3], a[2:3]), 0.0), h)
    d = tau - tau0
    p = p + v * d + (0.5 * d * d) * a
    v_in = v + a * d
    on = (torch.abs(p[0]) <= model.table.half_length) & (torch.abs(p[1]) <= model.table.half_width)
    flag = on & (v_in[2] < -_REST_SPEED)
    v_out = torch.where(on, v_in * k, v_in)
    a_out = _acc_x(v_out, g, drag)
    rest_h = h - tau
    p_end, v_end = _rk4_x(p, v_out, rest_h, g, drag, k1=a_out)
    again = on & (p_end[2] < zc)
    # Skip the (rare) hop branch when nothing needs it, except on accelerators (no sync).
    hopping = p.device.type != "cpu" or bool(again.any())
    if hopping:
        p_c = torch.concatenate([p[:2], 0.0 * p[2:3] + zc])
        p_hop, v_hop = _hops(p_c, v_out, rest_h, k, model)
        p_end = torch.where(again, p_hop, p_end)
        v_end = torch.where(again, v_hop, v_end)
    a_end = _acc_x(v_end, g, drag)
    samples = []
    if fracs:
        a_in = _acc_x(v_in, g, drag)
        t_pre = _lo(tau, 1e-30)
        t_post = _lo(rest_h, 1e-30)
        # All interior samples at once: times [F, 1, 1] broadcast to [F, 3, n] samples.
        t = torch.tensor(fracs, dtype=p0.dtype, device=p0.device).mul(h).view(-1, 1, 1)
        w = _hermite_w(_hi(t / t_pre, 1.0))
        pre = (_hermite_x(p0, v0, p, v_in, tau, w), _hermite_x(v0, a0, v_in, a_in, tau, w))
        w = _hermite_w(_lo((t - tau) / t_post, 0.0))
        post_p = _hermite_x(p, v_out, p_end, v_end, rest_h, w)
        post_v = _hermite_x(v_out, a_out, v_end, a_end, rest_h, w)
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
    g: torch.Tensor,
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
    zc, drag = model.contact_height, model.drag
    new_p, new_v = _rk4(p, v, h, g, drag, k1=a)
    new_a = _accel(new_v, g, drag)
    samples = [
        (_hermite(p, v, new_p, new_v, h, f), _hermite(v, a, new_v, new_a, h, f)) for f in fracs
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
    plain = _plain_cpu_input(pos, vel, horizon, dt, model, substeps, max_step)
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
    n_out = math.floor(horizon / dt + 1e-9) + 1
    if resolve is not None:
        resolve = _check_resolve(resolve, pos.shape[0])
    if plain is not None:
        return _integrate_cpu(*plain, n_out, dt, substeps, max_step, model, resolve)
    grad = torch.is_grad_enabled() and (pos.requires_grad or vel.requires_grad)
    if pos.device.type == "cpu" and not grad:
        p, v = (np.ascontiguousarray(x.detach().numpy()) for x in (pos, vel))
        return _integrate_cpu(p, v, n_out, dt, substeps, max_step, model, resolve)
    schedule = _schedule(n_out, dt, substeps, max_step)
    return _integrate(pos, vel, n_out, dt, schedule, model, sync_free=pos.device.type != "cpu")


def _plain_cpu_input(
    pos: object,
    vel: object,
    horizon: object,
    dt: object,
    model: object,
    substeps: object,
    max_step: object,
) -> tuple[np.ndarray, np.ndarray] | None:
    """``pos, vel`` as contiguous numpy arrays if :func:`predict`'s arguments are the common
    valid case for the CPU kernel (CPU float tensors [B, 3] alike, finite, no autograd;
    Python floats > 0; a BallModel), else None: then the full checks run (and raise their
    errors). Tests of the exact types only: a few microseconds where the full checks cost
    ~40 us, most of predict's time at B = 1."""
    if not (
        type(pos) is torch.Tensor
        and type(vel) is torch.Tensor
        and pos.is_cpu
        and vel.is_cpu
        and pos.dtype in _KERNEL_DTYPES
        and vel.dtype is pos.dtype
        and not pos.requires_grad
        and not vel.requires_grad
        and pos.ndim == 2
        and pos.shape[1] == 3
        and vel.shape == pos.shape
        and type(horizon) is float
        and type(dt) is float
        and type(max_step) is float
        and 0.0 < horizon < math.inf  # False for NaN
        and 0.0 < dt < math.inf
        and 0.0 < max_step < math.inf
        and type(model) is BallModel
        and (substeps is None or (type(substeps) is int and substeps >= 1))
    ):
        return None
    p, v = np.ascontiguousarray(pos.numpy()), np.ascontiguousarray(vel.numpy())
    return (p, v) if kernels.all_finite(p, v) else None


_KERNEL_DTYPES = (torch.float32, torch.float64)


def _check_resolve(resolve: object, b: int) -> np.ndarray:
    """:func:`predict`'s ``resolve`` (an int or [B] ints >= 0) as contiguous int64 [B];
    numpy: a few microseconds where torch's ops cost ~20."""
    if isinstance(resolve, torch.Tensor):
        resolve = resolve.detach().cpu().numpy()
    resolve = np.asarray(resolve).astype(np.int64)
    if resolve.ndim > 1 or (resolve.ndim == 1 and resolve.shape[0] != b):
        raise ValueError(f"resolve: expected an int or [{b}], got shape {list(resolve.shape)}")
    if bool((resolve < 0).any()):
        raise ValueError("resolve: must be >= 0")
    return np.ascontiguousarray(np.broadcast_to(resolve, (b,)))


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
    g = model.gravity_vector(pos).unsqueeze(-1)  # [3, 1]
    k = model.k_table_tensor(pos).unsqueeze(-1)
    b = pos.shape[0]
    out_pos = pos.new_empty(n_out, 3, b)  # component-major inside, [B, T, 3] outside
    out_vel = pos.new_empty(n_out, 3, b)
    bounce = torch.zeros(n_out, b, dtype=torch.bool, device=pos.device)
    p, v = pos.T.contiguous(), vel.T.contiguous()
    a = _accel(v, g, model.drag)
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
    return BallTrajectory(
        t=t,
        pos=_to_batch_major(out_pos),
        vel=_to_batch_major(out_vel),
        bounce=bounce.T.contiguous(),
    )


@functools.lru_cache(maxsize=64)
def _kernel_constants(model: BallModel, dtype: np.dtype) -> np.ndarray:
    """The constants vector ``c`` of the CPU kernel (``_flight_kernels``' indices), in
    ``dtype``: computed in float64 like the Python floats of the array code, then rounded."""
    zc, gm, tab = model.contact_height, model.gravity, model.table
    values = {
        kernels.ZERO: 0.0,
        kernels.HALF: 0.5,
        kernels.ONE: 1.0,
        kernels.TWO: 2.0,
        kernels.THREE: 3.0,
        kernels.SIX: 6.0,
        kernels.TINY: 1e-30,
        kernels.DRAG: model.drag,
        kernels.GRAV: gm,
        kernels.GZ: -gm,
        kernels.ZC: zc,
        kernels.PLANE: zc - _PLANE_SLACK,
        kernels.HL: tab.half_length,
        kernels.HW: tab.half_width,
        kernels.NEG_REST: -_REST_SPEED,
        kernels.KX: model.k_table[0],
        kernels.KY: model.k_table[1],
        kernels.KZ: model.k_table[2],
        kernels.BELOW_ONE: 1.0 - 1e-6,
        kernels.HALF_G: 0.5 * gm,
        kernels.MARGIN: 1e-6,
    }
    c = np.empty(kernels.N_CONSTANTS, dtype=dtype)
    for i, x in values.items():
        c[i] = x
    c.flags.writeable = False  # shared by every call (cached)
    return c


@functools.lru_cache(maxsize=256)
def _kernel_plan(
    n_out: int, dt: float, substeps: int | None, max_step: float, gravity: float, dtype: np.dtype
) -> tuple[np.ndarray, ...]:
    """:func:`_schedule` as the CPU kernel's tables: the distinct step kinds ``(h, fracs)``
    with their constants and interior-sample tables, and per step its kind and the samples it
    ends on (see ``_flight_kernels.integrate``)."""
    kinds: dict[tuple[float, tuple[float, ...]], int] = {}
    steps, n_samples = [], []
    for h, fracs, n in _schedule(n_out, dt, substeps, max_step):
        steps.append(kinds.setdefault((h, fracs), len(kinds)))
        n_samples.append(n)
    kind_f = np.empty((len(kinds), 6), dtype=dtype)
    kind_f0 = np.empty(len(kinds), dtype=np.int64)
    kind_nf = np.empty(len(kinds), dtype=np.int64)
    weights, t_flag, t_in = [], [], []
    for (h, fracs), j in kinds.items():
        kind_f[j] = (h, 0.5 * h, h * h / 6.0, h / 6.0, gravity * h, 0.5 * h * h)
        kind_f0[j], kind_nf[j] = len(t_flag), len(fracs)
        weights += [_hermite_weights(f) for f in fracs]
        t_flag += [f * h for f in fracs]  # rounded from float64, as the flags' times were
        # The bounce branch's sample times: fractions and h rounded first, then multiplied.
        t_in += list(np.asarray(fracs, dtype=dtype) * dtype.type(h))
    tables = (
        kind_f,
        kind_f0,
        kind_nf,
        np.asarray(weights, dtype=dtype).reshape(-1, 4),
        np.asarray(t_flag, dtype=dtype),
        np.asarray(t_in, dtype=dtype),
        np.asarray(steps, dtype=np.int64),
        np.asarray(n_samples, dtype=np.int64),
    )
    for x in tables:
        x.flags.writeable = False  # shared by every call (cached)
    return tables


def _integrate_cpu(
    p: np.ndarray,
    v: np.ndarray,
    n_out: int,
    dt: float,
    substeps: int | None,
    max_step: float,
    model: BallModel,
    resolve: np.ndarray | None = None,
) -> BallTrajectory:
    """:func:`_integrate` on the CPU without autograd, by the compiled kernel
    (``_flight_kernels.integrate``: the same steps and operations per ball in scalar code,
    written straight into the batch-major outputs) on contiguous ``p, v [B, 3]``.
    ``resolve``: see :func:`predict`."""
    b = p.shape[0]
    tables, t, no_left = _kernel_inputs(model, n_out, dt, substeps, max_step, p.dtype)
    lazy = resolve is not None
    # numpy allocations (wrapped without copies): a few microseconds less per call than torch's.
    out_pos = np.empty((b, n_out, 3), dtype=p.dtype)
    out_vel = np.empty((b, n_out, 3), dtype=p.dtype)
    bounce = np.zeros((b, n_out), dtype=np.bool_)
    kernels.integrate(
        p, v, *tables, resolve if lazy else no_left, lazy, out_pos, out_vel, bounce
    )  # fmt: skip
    return BallTrajectory(
        t=torch.from_numpy(t.copy()),  # a copy: the caller may write into it
        pos=torch.from_numpy(out_pos),
        vel=torch.from_numpy(out_vel),
        bounce=torch.from_numpy(bounce),
    )


@functools.lru_cache(maxsize=256)
def _kernel_inputs(
    model: BallModel,
    n_out: int,
    dt: float,
    substeps: int | None,
    max_step: float,
    dtype: np.dtype,
) -> tuple[tuple[np.ndarray, ...], np.ndarray, np.ndarray]:
    """What a CPU kernel call takes that does not depend on the balls, per setting (one
    cache look-up per call; BallModel and its Table are frozen, so no entry goes stale):
    the kernel's constants and tables (its argument order), the sample times ``t [T]`` and
    an empty ``left`` for calls without ``resolve`` (the kernel does not write it)."""
    c = _kernel_constants(model, dtype)
    plan = _kernel_plan(n_out, dt, substeps, max_step, model.gravity, dtype)
    t = np.arange(n_out, dtype=dtype) * dt  # as torch.arange(n_out) * dt: dt rounded first
    t.flags.writeable = False  # shared by every call (cached; copied out)
    return (c, *plan), t, np.zeros(0, dtype=np.int64)


def _to_batch_major(x: torch.Tensor) -> torch.Tensor:
    """[T, 3, B] -> contiguous [B, T, 3]; as one 2-D transpose it is ~3x faster on CPU than
    the equivalent 3-D permute copy."""
    t, _, b = x.shape
    return x.view(t * 3, b).t().contiguous().view(b, t, 3)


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
