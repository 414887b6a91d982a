"""Inverse kinematics of an :class:`~ttrl.kinematics.Arm` (eq. 4): batched damped least squares
on the 6-D racket pose error, warm-started, inside the joint limits.

Our own loop rather than ``pk.PseudoInverseIK``: that solver has a large fixed cost per call
(retry bookkeeping, Transform3d goals, several FK passes per iteration);
``benchmarks/bench_kinematics.py`` compares the two. Pose and Jacobian per iteration come
from the arm's one fast path on the CPU (:mod:`ttrl.kinematics._fast`) and from its
reference (pytorch-kinematics) elsewhere. The loop is written once against an array
namespace (:mod:`ttrl.numerics.xp`): numpy for small CPU batches, torch otherwise.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from ttrl.frames import rpy_to_matrix
from ttrl.kinematics import _fast
from ttrl.kinematics.dh import positive, so3_log
from ttrl.numerics import xp as array_ops
from ttrl.numerics.xp import NUMPY, TORCH, use_numpy

if TYPE_CHECKING:
    from ttrl.kinematics.arm import Arm

_TWO_PI = 2.0 * math.pi
_TINY = float(np.finfo(np.float64).tiny)  # IK runs in float64 on both backends
_RESTART_CHUNK = 8  # restart starts solved together per failing row (stop once one converges)
# IK stall test (stall_after): every _STALL_WINDOW iterations, a row whose best error is not
# below _STALL_RATIO times its value at the previous test stops.
_STALL_WINDOW = 5
_STALL_RATIO = 0.9
# (q [n, B], xp) -> (pos [3, B], rot [3, 3, B], jac [n, 6, B]) in the base frame.
Chain = Callable[[Any, Any], tuple[Any, Any, Any]]


def _pose_and_jacobian(arm: Arm, device: torch.device) -> Chain:
    """The IK loop's pose + Jacobian in coordinate-major layout (:func:`_fast.chain`'s): the
    fast kernel for numpy and CPU torch arrays (IK carries no gradients), the reference
    (pytorch-kinematics) on other devices or on the reference path."""
    consts = arm.chain_constants("base")
    fast_cpu = device.type == "cpu" and arm.fast_path_enabled()

    def chain(q: Any, xp: Any) -> tuple[Any, Any, Any]:
        if xp.is_numpy:
            pos, rot, jac, _ = _fast.chain(q, consts, jacobian=True)
            return pos, rot, jac
        if fast_cpu:
            pos, rot, jac, _ = _fast.chain(q.numpy(), consts, jacobian=True)
            return torch.from_numpy(pos), torch.from_numpy(rot), torch.from_numpy(jac)
        qb = q.T
        p, r = arm.reference_fk(qb)
        jac = arm.reference_jacobian(qb)
        return p.T, r.permute(2, 1, 0), jac.permute(2, 1, 0)

    return chain


def ik(
    arm: Arm,
    pos: torch.Tensor,
    rpy: torch.Tensor,
    q_seed: torch.Tensor,
    max_iters: int = 50,
    pos_tol: float = 1e-4,
    rot_tol: float = 1e-3,
    restarts: int = 0,
    rng_seed: int = 0,
    damping: float = 1e-4,
    max_step: float = 0.5,
    restart_iters: int | None = None,
    stall_after: int | None = 20,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Joint angles that put the racket frame at a target pose in the BASE frame (eq. 4).

    Batched damped least squares (Levenberg-Marquardt with Sugihara's damping
    ``lambda = E + damping``, ``E = |e|^2 / 2``) on the 6-D error
    ``e = [p* - p; log(R* R^T)]`` (m, rad), warm-started from ``q_seed``; every iterate is
    projected into the joint limits (full-turn joints wrap); converged and stalled rows
    (``stall_after``) freeze and the loop stops once all have. Computed in float64
    whatever the input dtype.
    Our own loop rather than ``pk.PseudoInverseIK``: that solver has a large fixed cost
    per call (retry bookkeeping, Transform3d goals, several FK passes per iteration);
    ``benchmarks/bench_kinematics.py`` compares the two.

    Args:
        pos: ``[..., 3]`` racket-centre target in the base frame [m].
        rpy: ``[..., 3]`` racket orientation target, R = Rz(yaw) Ry(pitch) Rx(roll) [rad].
        q_seed: ``[..., n]`` (or ``[n]``, broadcast) warm start [rad]; projected into the
            limits; rows with NaN/inf start from ``home``.
        max_iters: LM updates per start.
        pos_tol: convergence threshold on ``|p* - p|`` [m].
        rot_tol: convergence threshold on the rotation angle of ``R* R^T`` [rad].
        restarts: extra starts for rows that fail from ``q_seed``: ``home`` (unless the
            seed is home) then scrambled-Sobol configurations spread over the limits,
            tried in chunks of 8 until one converges; among the converged starts of a
            chunk the one closest to ``q_seed`` wins.
        rng_seed: scrambling seed of the Sobol starts (reproducible).
        damping: constant part of the LM damping [error units squared].
        max_step: largest joint change per iteration [rad] (trust region).
        restart_iters: LM updates per restart start (None: ``max_iters``); a random start
            that has not converged after a few updates rarely does, so a planner short of
            time can cap them (the swing planner uses 15).
        stall_after: from this update on, every 5 updates, a row whose best error fell by
            less than 10 % stops with its best iterate (unreachable targets, rows pinned at
            a limit); None: only ``max_iters`` stops a row. It halves IK time at B = 1024
            when some targets are unreachable, but gives up a few rows that would have
            converged late: 6 of 1,000 random reachable targets with seeds +-3 rad away
            (none of the hitting targets from home; restarts recover most).

    Returns:
        ``q [..., n]`` inside the limits and finite (for failed rows the best iterate;
        for rows with a NaN/inf target the projected seed) and ``converged [...]`` bool.
        Dtype/device of ``q`` follow ``pos``. Never raises for unreachable or NaN
        targets; raises ``ValueError`` for wrong shapes/dtypes or bad options.
    """
    pos = arm._check_vec(pos, "pos", 3)
    rpy = arm._check_vec(rpy, "rpy", 3)
    if rpy.shape != pos.shape:
        raise ValueError(f"rpy must have the shape of pos {list(pos.shape)}, got {list(rpy.shape)}")
    rot = rpy_to_matrix(rpy.to(device=pos.device, dtype=torch.float64))
    return solve(
        arm,
        pos,
        rot,
        q_seed,
        max_iters,
        pos_tol,
        rot_tol,
        restarts,
        rng_seed,
        damping,
        max_step,
        restart_iters,
        stall_after,
    )


def ik_world(
    arm: Arm, pos: torch.Tensor, rpy: torch.Tensor, q_seed: torch.Tensor, **kwargs: Any
) -> tuple[torch.Tensor, torch.Tensor]:
    """:meth:`ik` for a racket target in the WORLD frame (``pos [..., 3]`` m, ``rpy [..., 3]``
    rad); keyword arguments as :meth:`ik`. Returns ``(q [..., n], converged [...])``."""
    pos = arm._check_vec(pos, "pos", 3)
    rpy = arm._check_vec(rpy, "rpy", 3)
    if rpy.shape != pos.shape:
        raise ValueError(f"rpy must have the shape of pos {list(pos.shape)}, got {list(rpy.shape)}")
    # Compose rotations as matrices: going through rpy again would lose the yaw/roll split
    # at pitch = +-pi/2 (a racket frame whose x axis is vertical).
    rot_b = arm.rot_world_to_base(rpy_to_matrix(rpy.to(device=pos.device, dtype=torch.float64)))
    pos_b = arm.world_to_base(pos)
    opts = dict(
        max_iters=50,
        pos_tol=1e-4,
        rot_tol=1e-3,
        restarts=0,
        rng_seed=0,
        damping=1e-4,
        max_step=0.5,
        restart_iters=None,
        stall_after=20,
    )
    unknown = set(kwargs) - set(opts)
    if unknown:
        raise ValueError(f"unknown ik_world arguments {sorted(unknown)}; known: {sorted(opts)}")
    opts.update(kwargs)
    return solve(arm, pos_b, rot_b, q_seed, **opts)


def solve(
    arm: Arm,
    pos: torch.Tensor,
    rot: torch.Tensor,
    q_seed: Any,
    max_iters: int,
    pos_tol: float,
    rot_tol: float,
    restarts: int,
    rng_seed: int,
    damping: float,
    max_step: float,
    restart_iters: int | None = None,
    stall_after: int | None = 20,
) -> tuple[torch.Tensor, torch.Tensor]:
    """:meth:`ik` with the orientation target as rotation matrices ``[..., 3, 3]``."""
    n = arm.n_joints
    q_seed = arm._check_q(q_seed, "q_seed", finite=False)
    batch = pos.shape[:-1]
    if q_seed.shape[:-1] != batch and q_seed.ndim != 1:
        raise ValueError(f"q_seed must have shape {[*batch, n]} or [{n}], got {list(q_seed.shape)}")
    if isinstance(max_iters, bool) or not isinstance(max_iters, int) or max_iters < 0:
        raise ValueError(f"max_iters must be an int >= 0, got {max_iters!r}")
    if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 0:
        raise ValueError(f"restarts must be an int >= 0, got {restarts!r}")
    if restart_iters is None:
        restart_iters = max_iters
    if isinstance(restart_iters, bool) or not isinstance(restart_iters, int) or restart_iters < 0:
        raise ValueError(f"restart_iters must be an int >= 0 or None, got {restart_iters!r}")
    if stall_after is not None and (
        isinstance(stall_after, bool) or not isinstance(stall_after, int) or stall_after < 1
    ):
        raise ValueError(f"stall_after must be an int >= 1 or None, got {stall_after!r}")
    if isinstance(rng_seed, bool) or not isinstance(rng_seed, int):
        raise ValueError(f"rng_seed must be an int, got {rng_seed!r}")
    for field, value in (
        ("pos_tol", pos_tol),
        ("rot_tol", rot_tol),
        ("damping", damping),
        ("max_step", max_step),
    ):
        positive(value, field)
    out_dtype, device = pos.dtype, pos.device
    dtype = torch.float64
    B = math.prod(batch)
    # Few rows on the CPU: the same loop on numpy arrays (array_ops), ~3x fewer
    # microseconds per call. IK never carries gradients (the inputs are detached).
    xp = NUMPY if use_numpy(B, pos, rot, q_seed) else TORCH
    lo, hi, home, wrap = arm._limit_tensors(dtype, device, xp)
    wrap = wrap if arm._any_wrap else None
    chain = _pose_and_jacobian(arm, device)
    tail = None
    if not xp.is_numpy and use_numpy(0, pos, rot, q_seed):
        # A large CPU batch starts on torch and goes on on numpy once rows have left (they
        # converge or stall) down to the numpy batch size: B = 1024 plans, IK 56 -> 42 ms
        # with the limit at 512 (measured before it became 1024).
        lo_np, hi_np, _, wrap_np = arm._limit_tensors(dtype, device, NUMPY)
        tail = (
            array_ops.NUMPY_MAX_BATCH,
            (lo_np[:, None], hi_np[:, None], None if wrap is None else wrap_np[:, None]),
        )
    # Inference mode: the loop is bound by per-op overhead, ~10 % lower there; the results
    # are copied out of it below (callers get normal tensors). numpy: no warnings for a
    # singular solve (such rows fail, as with torch's solve_ex).
    quiet = np.errstate(all="ignore") if device.type == "cpu" else contextlib.nullcontext()
    with torch.inference_mode(), quiet:
        if xp.is_numpy:
            p_t, r_t, q0 = (
                t.detach().numpy().astype(np.float64, copy=False) for t in (pos, rot, q_seed)
            )
            p_t, r_t = p_t.reshape(B, 3), r_t.reshape(B, 3, 3)
            if q0.shape != (*batch, n):
                q0 = np.broadcast_to(q0, (*batch, n))
            q0 = q0.reshape(B, n)
        else:
            p_t = pos.detach().to(dtype).reshape(B, 3)
            r_t = rot.detach().to(device=device, dtype=dtype).reshape(B, 3, 3)
            q0 = q_seed.detach().to(device=device, dtype=dtype).expand(*batch, n)
            q0 = q0.reshape(B, n)
        if not bool(xp.isfinite(q0).all()):
            q0 = xp.where(xp.isfinite(q0).all(-1)[:, None], q0, home)
        q0 = _project(q0, lo, hi, wrap, xp)  # a seed outside the limits: the nearest valid
        valid = xp.isfinite(p_t).all(-1) & xp.isfinite(r_t).reshape(B, 9).all(-1)
        rows = None if bool(valid.all()) else xp.nonzero(valid)
        q, ok = q0, xp.clone(valid)
        if rows is None or xp.numel(rows):
            if rows is not None:
                p_t, r_t, q = p_t[rows], r_t[rows], q0[rows]
            # Coordinate-major layout [..., B]: one contiguous row per coordinate, so the
            # elementwise kernels cost about the same at B = 1 and B = 1024.
            p_t = xp.clamp(p_t, -1e3, 1e3).T  # km away: unreachable, |e|^2 stays finite
            r_t = xp.permute(r_t, 2, 1, 0)  # [3, 3, B]: r_t[k] = column k
            q_start = q.T
            wrap_c = None if wrap is None else wrap[:, None]
            limits = (lo[:, None], hi[:, None], wrap_c)
            stall = math.inf if stall_after is None else stall_after
            opts = (max_iters, pos_tol, rot_tol, damping, max_step, stall)
            q, conv = _lm_solve(p_t, r_t, q_start, chain, limits, opts, xp, tail)
            if restarts > 0:
                restart_opts = (restart_iters, *opts[1:])
                _restart(
                    arm,
                    p_t,
                    r_t,
                    q_start,
                    q,
                    conv,
                    restarts,
                    rng_seed,
                    chain,
                    limits,
                    restart_opts,
                    xp,
                    tail,
                )
            if rows is None:
                q, ok = q.T, conv
            else:
                q_all = xp.clone(q0)
                q_all[rows] = q.T
                q = q_all
                ok[valid] = conv
        if xp.is_numpy:
            q, ok = torch.from_numpy(q), torch.from_numpy(ok)
    q = q.to(out_dtype, copy=True).reshape(*batch, n)
    return q, ok.clone().reshape(batch)


def _restart(
    arm: Arm,
    p_t: torch.Tensor,
    r_t: torch.Tensor,
    q0: torch.Tensor,
    q: torch.Tensor,
    ok: torch.Tensor,
    restarts: int,
    rng_seed: int,
    chain: Chain,
    limits: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None],
    opts: tuple[Any, ...],
    xp: Any = TORCH,
    tail: tuple[int, tuple[Any, ...]] | None = None,
) -> None:
    """Retry the failed rows from other starts (arrays of :func:`_lm_solve`, seeds
    ``q0 [n, B]``; ``tail`` as there); updates ``q`` and ``ok`` in place."""
    if bool(ok.all()):  # the common case: nothing to retry
        return
    lo, hi, _ = limits
    n = arm.n_joints
    sobol = torch.quasirandom.SobolEngine(n, scramble=True, seed=rng_seed)
    unit = sobol.draw(restarts, dtype=torch.float64)
    if xp.is_numpy:
        unit, home = unit.numpy(), arm._home.numpy()
    else:
        unit = unit.to(device=q.device, dtype=q.dtype)
        home = arm._home.to(device=q.device, dtype=q.dtype)
    starts = xp.cat([home[None], lo.T + unit * (hi - lo).T], 0)  # [restarts + 1, n]
    # Rows seeded at home skip the home start.
    skip = (abs(q0 - home[:, None]) <= 1e-12).all(0) * 1  # [B] int
    for first in range(0, restarts, _RESTART_CHUNK):
        rows = xp.nonzero(~ok)
        if xp.numel(rows) == 0:
            return
        k = min(_RESTART_CHUNK, restarts - first)
        F = xp.numel(rows)
        idx = first + xp.arange(k, q)[None] + skip[rows][:, None]
        seeds = starts[idx]  # [F, k, n]
        qs, oks = _lm_solve(
            xp.repeat_interleave(p_t[:, rows], k, -1),
            xp.repeat_interleave(r_t[:, :, rows], k, -1),
            seeds.reshape(F * k, n).T,
            chain,
            limits,
            opts,
            xp,
            tail,
        )
        qs, oks = qs.T.reshape(F, k, n), oks.reshape(F, k)
        dist = xp.where(oks, ((qs - q0[:, rows].T[:, None]) ** 2).sum(-1), math.inf)
        best = qs[xp.arange(F, q), xp.argmin(dist, 1)]
        found = oks.any(1)
        q[:, rows] = xp.where(found[:, None], best, q[:, rows].T).T
        ok[rows] = found


def _project(
    q: torch.Tensor,
    lo: torch.Tensor,
    hi: torch.Tensor,
    wrap: torch.Tensor | None,
    xp: Any = TORCH,
) -> torch.Tensor:
    """Joint angles into the limits (``lo``, ``hi``, ``wrap`` broadcast against ``q``, either
    layout): full-turn joints (``wrap``; None if there are none) that leave their range wrap
    by 2 pi, the others clamp."""
    if wrap is not None:
        outside = wrap & ((q < lo) | (q > hi))
        q = xp.where(outside, lo + xp.remainder(q - lo, _TWO_PI), q)
    return xp.clamp(q, lo, hi)


def _rotation_error_near_pi(r_err: Any, xp: Any) -> Any:
    """:func:`so3_log` of ``r_err [3, 3, B]`` (R* R^T) as ``[3, B]``; the rare near-pi branch
    of :func:`_lm_solve`, computed in torch for both backends (one implementation)."""
    if xp.is_numpy:
        return so3_log(torch.from_numpy(np.ascontiguousarray(r_err.transpose(2, 0, 1)))).numpy().T
    return so3_log(r_err.permute(2, 0, 1)).T


def _lm_solve(
    p_t: torch.Tensor,
    r_t: torch.Tensor,
    q: torch.Tensor,
    chain: Chain,
    limits: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None],
    opts: tuple[Any, ...],
    xp: Any = TORCH,
    tail: tuple[int, tuple[Any, ...]] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Batched LM in coordinate-major layout from ``q [n, B]`` (inside the limits) towards
    ``p_t [3, B]`` and ``r_t [3, 3, B]`` (``r_t[k]`` = column k of the target rotation);
    ``limits`` = (lo, hi, wrap) as ``[n, 1]``. Returns ``(q [n, B], converged [B])``.
    ``chain``: pose and Jacobian of ``q [n, B]`` (:func:`_pose_and_jacobian`).
    ``xp``: the array backend of every argument (:mod:`ttrl.numerics.xp`).
    ``tail``: for CPU torch arrays, ``(rows, numpy limits)``: once at most
    ``rows`` rows are left the loop goes on on numpy views of its arrays (the same
    iteration; results still torch). Call inside ``np.errstate(all="ignore")``.

    Written for few array calls per iteration (one-ball IK is call-overhead bound)."""
    lo, hi, wrap = limits
    max_iters, pos_tol, rot_tol, damping, max_step, stall_after = opts
    n, B = q.shape
    q_out = xp.clone(q)
    conv_out = xp.zeros_bool(B, q)
    result = q_out, conv_out
    # Rows leave the batch once done (a large batch is otherwise paid for until its slowest,
    # often unreachable, row gives up); idx maps the remaining rows to the output.
    idx = xp.arange(B, q)
    best_q = q
    best_e = xp.full((B,), math.inf, q)
    ref_e = best_e
    pos_tol2, tiny = pos_tol**2, _TINY
    for k in range(max_iters + 1):
        if tail is not None and xp.numel(idx) <= tail[0]:
            # numpy views share the torch arrays' memory: q_out and conv_out fill in place.
            q, best_q, best_e, ref_e, idx, p_t, r_t, q_out, conv_out = (
                t.numpy() for t in (q, best_q, best_e, ref_e, idx, p_t, r_t, q_out, conv_out)
            )
            _, (lo, hi, wrap) = tail
            xp, tail = NUMPY, None
        p, rc, jt = chain(q, xp)
        e_p = p_t - p
        sq_p = (e_p * e_p).sum(0)
        # so3_log(R* R^T) without forming it: vee(R* R^T - R R*^T) = sum_k R_k x R*_k over
        # the columns, its norm is 2 sin(angle) and trace(R* R^T) - 1 = 2 cos(angle).
        vee = xp.cross(rc, r_t, 1).sum(0)
        cos2 = (rc * r_t).sum((0, 1)) - 1.0
        sin2 = xp.norm0(vee)
        angle = xp.atan2(sin2, cos2)
        e_r = vee * (angle / xp.clamp_min(sin2, tiny))
        near = cos2 < -1.8  # angle > ~154 deg: vee is ill-conditioned, so3_log has the axis
        if xp.any(near):
            r_err = (xp.unsqueeze(r_t, 2) * xp.unsqueeze(rc, 1)).sum(0)  # [3, 3, B]: R* R^T
            e_r = xp.where(near, _rotation_error_near_pi(r_err, xp), e_r)
        conv = (sq_p <= pos_tol2) & (angle <= rot_tol)
        e2 = 0.5 * xp.addcmul(sq_p, angle, angle)
        better = e2 < best_e
        best_e = xp.where(better, e2, best_e)
        best_q = xp.where(better, q, best_q)
        if k == max_iters:
            break
        done = conv
        if k % _STALL_WINDOW == 0 and k >= stall_after:
            # Stalled (local minimum, unreachable target, pinned at a limit): give up. Not
            # before stall_after: from far starts LM can bounce for a while and converge.
            done = conv | (best_e > _STALL_RATIO * ref_e)
            ref_e = best_e
        if xp.any(done):
            out = idx[done]
            q_out[:, out] = xp.where(conv[done], q[:, done], best_q[:, done])
            conv_out[out] = conv[done]
            keep = xp.nonzero(~done)
            if xp.numel(keep) == 0:
                return result
            idx, best_e, ref_e, e2 = (xp.take(t, keep, 0) for t in (idx, best_e, ref_e, e2))
            q, best_q, p_t, e_p, e_r, r_t, jt = (
                xp.take(t, keep, -1) for t in (q, best_q, p_t, e_p, e_r, r_t, jt)
            )
        # Damped normal equations [J^T J + lambda I | J^T e], lambda = E + damping (Sugihara).
        err = xp.cat([e_p, e_r], 0)
        rhs = xp.cat([jt, xp.unsqueeze(err, 0)], 0)  # [n + 1, 6, B]
        m = (xp.unsqueeze(jt, 1) * xp.unsqueeze(rhs, 0)).sum(2)  # [n, n + 1, B]
        xp.add_diag_(m, n, e2 + damping)
        m = xp.permute(m, 2, 0, 1)
        dq = xp.solve(m[..., :n], m[..., n:])[..., 0].T
        # Trust region: the largest joint step is at most max_step.
        scale = max_step / xp.clamp_min(xp.amax(abs(dq), 0), max_step)
        q = _project(xp.addcmul(q, dq, scale), lo, hi, wrap, xp)
    # Rows still here return their best iterate (or the last one if it converged).
    q_out[:, idx] = xp.where(conv, q, best_q)
    conv_out[idx] = conv
    return result
