"""Continuous collision of the ball with the racket disc, for the batched torch simulator.

The ball's path relative to the racket is tested against the disc grown by the ball radius.
Broad phase, conservative: the relative chord of each 40 ms, then 10 ms interval must pass
within reach of the racket centre, then of the disc itself in the racket frame (a
conservative closed-form lower bound on the distance), with margins from bounds on the
ball's and the racket's accelerations (joint speed and acceleration bounds times lever
arms); racket poses are computed only where the ball is within reach. Narrow phase, in two
rounds: the surviving intervals are sampled every ``sim.dt`` with the exact flight; a
sub-interval that ends inside the disc gets its first touching instant by bisection, the
others the (convex) distance minimum of the linear relative path first. Each row keeps its
first contact.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numba
import numpy as np
import torch

from ttrl.envs.geometry import disc_distance, use_kernels
from ttrl.envs.tracking import ArmMotion
from ttrl.kinematics import Arm
from ttrl.physics import BallModel, BallTrajectory, predict
from ttrl.physics.dynamics import acceleration_bound

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
_LEVEL = 4  # coarse samples per broad-phase interval (4 x 10 ms)
_SEARCH_ITERS = 40  # golden section and bisection: 0.618^40 ~ 4e-9 of a fine step
# Candidate intervals per row in the narrow phase's first round: with 1, only half of the
# touching rows touch there and the second round takes all the others' intervals; 2 measured
# fastest (the same contacts either way).
_FIRST_ROUND = 2


class ContactSearch:
    """First racket contact of each ball, batched (float64, on the device of the inputs).

    Args:
        arm: the robot.
        model: the true ball model (radius, eq. 1 for the fine flight).
        dt: period of the ball samples searched [s] (``sim.coarse_dt``).
        fine: narrow-phase sampling period [s] (``sim.dt``), dividing ``dt``.
    """

    def __init__(self, arm: Arm, model: BallModel, dt: float, fine: float) -> None:
        self.arm = arm
        self.model = model
        self.dt = dt
        self.fine = fine
        self.n_fine = int(round(dt / fine))
        self.levers = arm.racket_levers()
        self.reach = arm.reach()
        self.racket = arm.fk_world  # racket centre [M, 3] and frame [M, 3, 3], world frame
        self.touch = arm.racket_radius + 0.5 * arm.racket_thickness + model.radius

    @property
    def lookahead(self) -> float:
        """How long after a ball's end of play [s] :meth:`first_contact` still reads the arm
        motion (one broad-phase interval and a sample)."""
        return (_LEVEL + 1) * self.dt

    def _racket_accel_bound(self, motion: ArmMotion) -> torch.Tensor:
        """``[N]`` bound on the acceleration of any racket point during the motion [m/s^2]:
        ``sum_j |qdd_j| L_j + (sum_j |qd_j|) (sum_j |qd_j| L_j)`` (tangential plus the
        velocity-product terms of ``J qdd + Jdot qd``), ``L_j`` the lever arms."""
        lev = self.levers.to(motion.max_speed)
        return motion.max_accel @ lev + motion.max_speed.sum(-1) * (motion.max_speed @ lev)

    def _pose(
        self, motion: ArmMotion, rows: torch.Tensor, tk: torch.Tensor, rest_outside: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Racket centre ``[M, 3]`` and frame ``[M, 3, 3]`` of swings ``rows [M]`` at times
        ``tk [M]``; with ``rest_outside``, the rest pose more than a sample outside the motion."""
        q, _ = motion.state_of(rows, tk, velocity=False)
        if rest_outside:
            dt = self.dt
            moving = (tk >= motion.start[rows] - dt) & (tk <= motion.end[rows] + dt)
            q = torch.where(moving.unsqueeze(-1), q, motion.q_rest[rows])
        return self.racket(q)

    def _chord_near(
        self, d0: torch.Tensor, d1: torch.Tensor, h: float, a_rel: torch.Tensor
    ) -> torch.Tensor:
        """Intervals whose relative chord from ``d0`` to ``d1`` (``[..., I, 3]``, ball minus
        racket centre, ``h`` long) passes within reach of the racket centre. The true relative
        path stays within a_rel h^2 / 8 of its chord (``a_rel [...]``: the ball's eq. 1 plus
        the racket's bound)."""
        if use_kernels(d0, d1, a_rel):
            return _chord_near_cpu(d0, d1, self.touch + (a_rel * h * h / 8.0 + 1e-4))
        seg = d1 - d0
        u = (-(d0 * seg).sum(-1) / (seg * seg).sum(-1).clamp_min(1e-18)).clamp(0.0, 1.0)
        chord = (d0 + torch.nan_to_num(u, nan=0.0).unsqueeze(-1) * seg).norm(dim=-1)
        ok = chord <= self.touch + (a_rel * h * h / 8.0 + 1e-4).unsqueeze(-1)
        return ok & torch.isfinite(d0).all(-1) & torch.isfinite(d1).all(-1)

    def first_contact(
        self, traj: BallTrajectory, t_end: torch.Tensor, motion: ArmMotion
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Earliest racket contact per row: ``t_hit [N]`` (inf without one) and the data to
        evaluate the contact state (fine ball samples of the winning interval)."""
        arm, model, dt = self.arm, self.model, self.dt
        n, n_t = traj.pos.shape[:2]
        dev, dtype = traj.pos.device, traj.pos.dtype
        t = traj.t  # [T]
        speed = traj.vel.norm(dim=-1)  # [N, T]
        base = arm.base_pose[0].to(dtype=dtype, device=dev)
        vmax = speed.amax(-1)
        if traj.spin is None:
            a_ball = acceleration_bound(vmax, model)
        else:  # the Magnus term bends a spinning ball's path too
            a_ball = acceleration_bound(vmax, model, traj.spin.norm(dim=-1).amax(-1))
        a_rel = a_ball + self._racket_accel_bound(motion)
        t_hit = torch.full((n,), math.inf, dtype=dtype, device=dev)
        none = {k: torch.zeros(0, 3, dtype=dtype, device=dev) for k in ("p0", "v0", "p1", "v1")}
        if traj.spin is not None:
            none.update({k: torch.zeros(0, 3, dtype=dtype, device=dev) for k in ("w0", "w1")})
        none["bounced"] = torch.zeros(0, dtype=torch.bool, device=dev)
        none["s"] = torch.zeros(0, dtype=dtype, device=dev)

        # Broad phase 1: samples where the ball may be within reach of the racket at all,
        # looked at every `_LEVEL` samples (one pose per 40 ms); chord test per interval.
        lv = _LEVEL
        coarse = torch.arange(0, n_t, lv, device=dev)
        if int(coarse[-1]) != n_t - 1:
            coarse = torch.cat([coarse, torch.tensor([n_t - 1], device=dev)])
        far = (traj.pos[:, coarse] - base).norm(dim=-1) > (
            self.reach + model.radius + 1.1 * speed[:, coarse] * lv * dt + 0.01
        )
        far |= t[coarse].unsqueeze(0) > (t_end + lv * dt).unsqueeze(-1)
        r0, c0 = (~far).nonzero(as_tuple=True)
        centre = torch.full((n, coarse.numel(), 3), math.inf, dtype=dtype, device=dev)
        frame = torch.empty(n, coarse.numel(), 3, 3, dtype=dtype, device=dev)
        if r0.numel():
            # The frames are kept for broad phase 2, whose intervals end on these samples.
            centre[r0, c0], frame[r0, c0] = self._pose(motion, r0, t[coarse[c0]])
        d = traj.pos[:, coarse] - centre
        hit0 = self._chord_near(d[:, :-1], d[:, 1:], lv * dt, a_rel)
        hit0 &= t[coarse[:-1]].unsqueeze(0) < t_end.unsqueeze(-1)  # [N, I]
        ri, ii = hit0.nonzero(as_tuple=True)  # sorted by (row, time)
        if ri.numel() == 0:
            return t_hit, none
        # Broad phase 2: every sample of those coarse intervals, chord test per sample interval.
        k_hi = coarse[ii + 1].unsqueeze(-1)
        ks = coarse[ii].unsqueeze(-1) + torch.arange(lv + 1, device=dev)  # [P, lv + 1]
        valid = ks[:, 1:] <= k_hi  # the last coarse interval may be shorter
        ks = torch.minimum(ks, k_hi)
        n_p = ks.shape[0]
        rows_s = ri.unsqueeze(-1).expand_as(ks)
        # Poses at the interior samples; the interval ends are broad phase 1's (both ends of
        # a surviving interval are near, so computed there).
        inner = ks[:, 1:-1]
        c_in, rot_in = self._pose(motion, rows_s[:, 1:-1].reshape(-1), t[inner.reshape(-1)])
        c = torch.cat(
            [centre[ri, ii, None], c_in.view(n_p, lv - 1, 3), centre[ri, ii + 1, None]], 1
        )
        rot = torch.cat(
            [frame[ri, ii, None], rot_in.view(n_p, lv - 1, 3, 3), frame[ri, ii + 1, None]], 1
        )
        rel = traj.pos[rows_s, ks] - c  # [P, lv + 1, 3]
        cand = self._chord_near(rel[:, :-1], rel[:, 1:], dt, a_rel[ri]) & valid
        cand &= t[ks[:, :-1]] < t_end[ri].unsqueeze(-1)
        # Broad phase 3: the same chord in the racket frame against the disc itself. In that
        # frame the path also bends by the racket's rotation: |p''| <= a_rel + 2 w v_rel
        # + (dw + w^2) |p| with |p| <= 0.5 m here (w, dw from the joint speed bounds).
        pi, jj = cand.nonzero(as_tuple=True)  # still sorted by (row, time)
        if pi.numel() == 0:
            return t_hit, none
        pa = torch.einsum("cji,cj->ci", rot[pi, jj], rel[pi, jj])
        pb = torch.einsum("cji,cj->ci", rot[pi, jj + 1], rel[pi, jj + 1])
        rad, half_t = arm.racket_radius, 0.5 * arm.racket_thickness
        f_low = _distance_lower_bound(pa, pb, rad, half_t)
        w = motion.max_speed.sum(-1)
        dw = motion.max_accel.sum(-1) + w * w
        v_rel = vmax + motion.max_speed @ self.levers.to(w)
        bend = (a_rel + 2.0 * w * v_rel + (dw + w * w) * 0.5) * dt * dt / 8.0
        crow = ri[pi]
        keep = f_low <= model.radius + bend[crow] + 1e-4
        crow, ck = crow[keep], ks[pi[keep], jj[keep]]
        if crow.numel() == 0:
            return t_hit, none
        # Narrow phase in time order: each row's first `_FIRST_ROUND` surviving intervals
        # (the broad phase's margins let an interval or two before the contact through, so
        # most rows touch in these), then all the others of the rows without a contact yet.
        start = torch.ones_like(crow, dtype=torch.bool)
        start[1:] = crow[1:] != crow[:-1]
        pos_ = torch.arange(crow.numel(), device=dev)
        rank = pos_ - torch.cummax(torch.where(start, pos_, 0), 0).values  # within the row
        head = rank < _FIRST_ROUND
        info = {k: v.new_zeros(n, *v.shape[1:]) for k, v in none.items()}
        for first_round in (True, False):
            sel = head if first_round else ~head & ~torch.isfinite(t_hit[crow])
            found = self._narrow(crow[sel], ck[sel], traj, t_end, motion)
            if found is None:
                continue
            hit_rows, t_c, data = found
            t_hit[hit_rows] = t_c
            for key, val in data.items():
                info[key][hit_rows] = val
        hit = torch.isfinite(t_hit)
        return t_hit, {k: v[hit] for k, v in info.items()}

    def _narrow(
        self,
        rows: torch.Tensor,
        ks: torch.Tensor,
        traj: BallTrajectory,
        t_end: torch.Tensor,
        motion: ArmMotion,
    ) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]] | None:
        """Continuous collision in the sample intervals ``[ks, ks + 1]`` of ``rows`` (sorted by
        row, then time): fine samples every ``sim.dt``, exact ball flight by ``predict``;
        returns each touched row's first contact (rows ascending), its time and the fine ball
        samples around it, or None."""
        model, dt = self.model, self.dt
        m = self.n_fine
        w = None if traj.spin is None else traj.spin[rows, ks]
        fine = predict(traj.pos[rows, ks], traj.vel[rows, ks], dt, self.fine, model, spin=w)
        tf = traj.t[ks].unsqueeze(-1) + fine.t.unsqueeze(0)  # [C, m + 1]
        c_pos, c_rot = self._pose(
            motion, rows.repeat_interleave(m + 1), tf.reshape(-1), rest_outside=False
        )
        c_pos = c_pos.reshape(-1, m + 1, 3)
        c_rot = c_rot.reshape(-1, m + 1, 3, 3)
        rad, half_t, r = self.arm.racket_radius, 0.5 * self.arm.racket_thickness, model.radius
        if use_kernels(fine.pos, c_pos, c_rot):
            rel, f, maybe = _narrow_geometry_cpu(fine.pos, c_pos, c_rot, rad, half_t, r)
            f_a, f_b = f[:, :-1], f[:, 1:]
        else:
            rel = torch.einsum("cmji,cmj->cmi", c_rot, fine.pos - c_pos)  # ball, racket frame
            f_a = disc_distance(rel[:, :-1], rad, half_t)
            f_b = disc_distance(rel[:, 1:], rad, half_t)
            seg = (rel[:, 1:] - rel[:, :-1]).norm(dim=-1)
            # The distance is 1-Lipschitz: a sub-interval farther than r + seg/2 at both
            # ends is clear.
            maybe = torch.minimum(f_a, f_b) - 0.5 * seg <= r
        p_a, p_b = rel[:, :-1], rel[:, 1:]  # sub-interval ends [C, m, 3]
        maybe &= tf[:, :-1] < t_end[rows].unsqueeze(-1)
        ci, ii = maybe.nonzero(as_tuple=True)  # sorted by (row, time)
        if ci.numel() == 0:
            return None
        # Only each row's first touching sub-interval matters. One that starts or ends
        # within r touches for sure; one before it in its row touches iff the minimum of
        # the (convex) distance along it is within r: only those need the search.
        hr = rows[ci]
        sure = (f_a[ci, ii] <= r) | (f_b[ci, ii] <= r)
        # Sure entries earlier in the same row: a running count, less its value at the row's start.
        csum = sure.long().cumsum(0)
        start = torch.ones_like(hr, dtype=torch.bool)
        start[1:] = hr[1:] != hr[:-1]
        base = (csum - sure.long())[start]  # sure entries before each row's first entry
        row_of = start.long().cumsum(0) - 1
        before = csum - sure.long() - base[row_of]  # sure entries earlier in the row
        check = ~sure & (before == 0)
        touch = sure.clone()
        if bool(check.any()):
            ck = check.nonzero().squeeze(-1)
            a_c, b_c = p_a[ci[ck], ii[ck]], p_b[ci[ck], ii[ck]]
            # Most are clear by more than the cheap bound's slack; search the rest.
            near = _distance_lower_bound(a_c, b_c, rad, half_t) <= r
            if bool(near.any()):
                nk = near.nonzero().squeeze(-1)
                _, f_min = _segment_min(a_c[nk], b_c[nk], rad, half_t)
                touch[ck[nk]] = f_min <= r
        tr = touch.nonzero().squeeze(-1)
        if tr.numel() == 0:
            return None
        first = torch.ones_like(tr, dtype=torch.bool)
        first[1:] = hr[tr[1:]] != hr[tr[:-1]]
        ci, ii = ci[tr[first]], ii[tr[first]]
        # The touching instant: 0 where the sub-interval starts within r; where only its end
        # is, the one crossing of the convex distance by bisection on all of it; otherwise
        # (a grazing pass) bisection before the minimum (_first_touch).
        a_t, b_t = p_a[ci, ii], p_b[ci, ii]
        start_in, end_in = f_a[ci, ii] <= r, f_b[ci, ii] <= r
        s_touch = torch.zeros_like(f_a[ci, ii])
        enter = ~start_in & end_in
        if bool(enter.any()):
            ek = enter.nonzero().squeeze(-1)
            s_touch[ek] = _bisect_touch(
                a_t[ek], b_t[ek], rad, half_t, r, torch.ones_like(s_touch[ek])
            )
        graze = ~start_in & ~end_in
        if bool(graze.any()):
            gk = graze.nonzero().squeeze(-1)
            s_touch[gk] = _first_touch(a_t[gk], b_t[gk], rad, half_t, r)  # in [0, 1] or inf
        t_e = tf[ci, ii] + s_touch * self.fine
        # Later entries of a row touch later still: a first touch after the end of play
        # means no contact for that row.
        ok = torch.isfinite(t_e) & (t_e <= t_end[rows[ci]])
        if not bool(ok.any()):
            return None
        ci, ii, s_touch, t_e = ci[ok], ii[ok], s_touch[ok], t_e[ok]
        hr = rows[ci]
        data = {
            "p0": fine.pos[ci, ii],
            "v0": fine.vel[ci, ii],
            "p1": fine.pos[ci, ii + 1],
            "v1": fine.vel[ci, ii + 1],
            "bounced": fine.bounce[ci, ii + 1],
            "s": s_touch * self.fine,
        }
        if fine.spin is not None:
            data["w0"], data["w1"] = fine.spin[ci, ii], fine.spin[ci, ii + 1]
        return hr, t_e, data


def _chord_near_cpu(d0: torch.Tensor, d1: torch.Tensor, limit: torch.Tensor) -> torch.Tensor:
    """:meth:`TorchSimulator._chord_near` on the CPU by :func:`_chord_kernel` (one pass
    instead of ~20 torch ops over ``[..., I, 3]``): ``d0, d1 [..., I, 3]``, ``limit [...]``
    the distance threshold -> ``[..., I]`` bool."""
    shape = d0.shape[:-1]
    a = d0.reshape(-1, shape[-1], 3).numpy()
    b = d1.reshape(-1, shape[-1], 3).numpy()
    lim = np.ascontiguousarray(limit.reshape(-1).numpy())
    out = np.empty(a.shape[:2], dtype=np.bool_)
    _chord_kernel(a, b, lim, out)
    return torch.from_numpy(out).reshape(shape)


@numba.njit(cache=True, error_model="numpy")
def _chord_kernel(d0, d1, limit, out):
    """Whether the chord from ``d0`` to ``d1`` (``[R, I, 3]``, any strides) passes within
    ``limit [R]`` of the origin, False where an end is not finite; into ``out [R, I]``."""
    for r in range(d0.shape[0]):
        for i in range(d0.shape[1]):
            a0, a1, a2 = d0[r, i, 0], d0[r, i, 1], d0[r, i, 2]
            b0, b1, b2 = d1[r, i, 0], d1[r, i, 1], d1[r, i, 2]
            if not (
                math.isfinite(a0) and math.isfinite(a1) and math.isfinite(a2)
                and math.isfinite(b0) and math.isfinite(b1) and math.isfinite(b2)
            ):  # fmt: skip
                out[r, i] = False
                continue
            s0, s1, s2 = b0 - a0, b1 - a1, b2 - a2
            u = -(a0 * s0 + a1 * s1 + a2 * s2) / max(s0 * s0 + s1 * s1 + s2 * s2, 1e-18)
            u = min(max(u, 0.0), 1.0)
            c0, c1, c2 = a0 + u * s0, a1 + u * s1, a2 + u * s2
            out[r, i] = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2) <= limit[r]


def _narrow_geometry_cpu(
    pos: torch.Tensor, c_pos: torch.Tensor, c_rot: torch.Tensor, radius: float, half_t: float,
    r: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:  # fmt: skip
    """The narrow phase's geometry on the CPU in one pass (:func:`_narrow_kernel`): the ball
    positions ``pos [C, m + 1, 3]`` in the racket frames (``c_pos [C, m + 1, 3]``, ``c_rot
    [C, m + 1, 3, 3]``), their :func:`disc_distance` ``[C, m + 1]`` and the sub-intervals
    that may come within ``r`` of the disc ``[C, m]`` (bool)."""
    c, m1 = pos.shape[:2]
    rel, f = np.empty((c, m1, 3)), np.empty((c, m1))
    maybe = np.empty((c, m1 - 1), dtype=np.bool_)
    _narrow_kernel(
        np.ascontiguousarray(pos.numpy()), c_pos.numpy(), c_rot.numpy(), radius, half_t, r,
        rel, f, maybe,
    )  # fmt: skip
    return torch.from_numpy(rel), torch.from_numpy(f), torch.from_numpy(maybe)


@numba.njit(cache=True, error_model="numpy")
def _disc_distance1(p0, p1, p2, radius, half_t):
    """:func:`disc_distance` of one point."""
    dx = math.sqrt(p0 * p0 + p1 * p1) - radius
    dz = abs(p2) - half_t
    ox, oz = max(dx, 0.0), max(dz, 0.0)
    return math.sqrt(ox * ox + oz * oz) + min(max(dx, dz), 0.0)


@numba.njit(cache=True, error_model="numpy")
def _narrow_kernel(pos, c_pos, c_rot, radius, half_t, r, rel, f, maybe):
    """See :func:`_narrow_geometry_cpu`: ``rel = rot^T (pos - c)``, ``f``, and ``maybe``: the
    distance is 1-Lipschitz, so a sub-interval farther than ``r + seg / 2`` at both ends is
    clear."""
    for c in range(pos.shape[0]):
        for k in range(pos.shape[1]):
            d0 = pos[c, k, 0] - c_pos[c, k, 0]
            d1 = pos[c, k, 1] - c_pos[c, k, 1]
            d2 = pos[c, k, 2] - c_pos[c, k, 2]
            rot = c_rot[c, k]
            for i in range(3):
                rel[c, k, i] = rot[0, i] * d0 + rot[1, i] * d1 + rot[2, i] * d2
            f[c, k] = _disc_distance1(rel[c, k, 0], rel[c, k, 1], rel[c, k, 2], radius, half_t)
            if k:
                s0 = rel[c, k, 0] - rel[c, k - 1, 0]
                s1 = rel[c, k, 1] - rel[c, k - 1, 1]
                s2 = rel[c, k, 2] - rel[c, k - 1, 2]
                seg = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
                maybe[c, k - 1] = min(f[c, k - 1], f[c, k]) - 0.5 * seg <= r


def _to_xp(*xs: torch.Tensor) -> tuple[object, tuple]:
    """``(xp, arrays)``: numpy views of CPU tensors, else the tensors with torch. The searches
    below are loops of ~500 elementwise ops on a few hundred entries, all per-op overhead,
    which numpy has about five times less of than torch on the CPU (the same operators);
    with numpy, the searches run as numba kernels."""
    if use_kernels(*xs):
        return np, tuple(x.numpy() for x in xs)
    return torch, xs


def _from_xp(x) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x)) if isinstance(x, np.ndarray) else x


def _lo(x, lo: float, xp):
    """``max(x, lo)`` elementwise for ``xp`` = numpy or torch."""
    return xp.maximum(x, lo) if xp is np else x.clamp_min(lo)


def _hi(x, hi: float, xp):
    """``min(x, hi)`` elementwise for ``xp`` = numpy or torch."""
    return xp.minimum(x, hi) if xp is np else x.clamp_max(hi)


def _zeros(n: int, like, xp):
    return np.zeros(n, dtype=like.dtype) if xp is np else like.new_zeros(n)


def _line_distance(a, b, radius: float, half_t: float, xp) -> Callable:
    """``f(s) [E]``: :func:`disc_distance` of the points ``a + s (b - a)`` (``a, b [E, 3]``,
    racket frame, arrays of ``xp``) for ``s [E]``, on component-major copies: the searches
    below call it 80 times, and contiguous [E] kernels are several times cheaper than ones
    over a trailing dim of 3 (the same numbers to round-off)."""
    if xp is np:
        ac, dc = np.ascontiguousarray(a.T), np.ascontiguousarray((b - a).T)
    else:
        ac, dc = a.T.contiguous(), (b - a).T.contiguous()

    def f(s):
        p = ac + s[None] * dc
        dx = xp.hypot(p[0], p[1]) - radius
        dz = xp.abs(p[2]) - half_t
        inside = _hi(xp.maximum(dx, dz), 0.0, xp)
        return xp.hypot(_lo(dx, 0.0, xp), _lo(dz, 0.0, xp)) + inside

    return f


def _golden_section(f: Callable, n: int, iters: int, like, xp) -> tuple:
    """``iters`` golden-section steps on ``[0, 1]`` for ``n`` convex functions at once
    (``f(s [n]) -> [n]``): ``(lo, hi, x1, x2, f(x1), f(x2))``, the minimiser in ``[lo, hi]``."""
    lo = _zeros(n, like, xp)
    hi = lo + 1.0
    x1, x2 = hi - _GOLDEN, lo + _GOLDEN
    f1, f2 = f(x1), f(x2)
    for _ in range(iters):
        left = f1 <= f2  # the minimum lies in [lo, x2]
        hi = xp.where(left, x2, hi)
        lo = xp.where(left, lo, x1)
        w = (hi - lo) * _GOLDEN
        x_new = xp.where(left, hi - w, lo + w)
        f_new = f(x_new)
        x1, x2, f1, f2 = (
            xp.where(left, x_new, x2),
            xp.where(left, x1, x_new),
            xp.where(left, f_new, f2),
            xp.where(left, f1, f_new),
        )
    return lo, hi, x1, x2, f1, f2


def _distance_lower_bound(
    a: torch.Tensor, b: torch.Tensor, radius: float, half_t: float
) -> torch.Tensor:
    """A lower bound ``[E]`` on ``max(0, distance)`` from the segments ``a + s (b - a)``
    (``[E, 3]``, racket frame) to the disc, for a conservative filter (an entry above a
    positive threshold is clear of it all along). In closed form: along the segment the
    radial excess ``rho(s) - radius`` and the axial one ``|z(s)| - half_t`` are each at
    least their own minimum over the segment (``rho`` is the distance to the disc's axis,
    minimal at the clamped projection of the axis; ``|z|`` is piecewise linear), and the
    distance ``hypot(max(dx, 0), max(dz, 0))`` is increasing in both. Own code: ~20
    array operations instead of a golden-section bound's ~150, and as tight here (within a
    few per cent of the same surviving intervals)."""
    xp, (a, b) = _to_xp(a, b)
    d = b - a
    az, bz = a[:, 2], b[:, 2]
    z_min = xp.where(az * bz <= 0.0, 0.0 * az, xp.minimum(xp.abs(az), xp.abs(bz)))
    ax, ay, dx, dy = a[:, 0], a[:, 1], d[:, 0], d[:, 1]
    s = -(ax * dx + ay * dy) / _lo(dx * dx + dy * dy, 1e-300, xp)
    s = _hi(_lo(s, 0.0, xp), 1.0, xp)
    rho_min = xp.hypot(ax + s * dx, ay + s * dy)
    return _from_xp(xp.hypot(_lo(rho_min - radius, 0.0, xp), _lo(z_min - half_t, 0.0, xp)))


def _segment_min_x(a, b, radius: float, half_t: float, xp) -> tuple:
    f = _line_distance(a, b, radius, half_t, xp)
    lo, _, x1, x2, f1, f2 = _golden_section(f, a.shape[0], _SEARCH_ITERS, a, xp)
    s_min = xp.where(f1 <= f2, x1, x2)
    f_min = xp.minimum(f1, f2)
    # The search brackets interior minima; the ends are checked explicitly.
    f_a, f_b = f(lo * 0.0), f(lo * 0.0 + 1.0)
    s_min = xp.where(f_a <= f_min, 0.0 * s_min, s_min)
    f_min = xp.minimum(f_min, f_a)
    s_min = xp.where(f_b < f_min, 0.0 * s_min + 1.0, s_min)
    return s_min, xp.minimum(f_min, f_b)


def _segment_min(
    a: torch.Tensor, b: torch.Tensor, radius: float, half_t: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Minimum over the segments ``a + s (b - a)``, s in [0, 1] (``[E, 3]``, racket frame), of
    the distance to the disc: ``(s_min [E], f_min [E])``.

    The distance to a convex body is convex along a line, so golden-section search finds the
    minimum (0.618^40 of the segment).
    """
    xp, (a, b) = _to_xp(a, b)
    if xp is np:
        s_min, f_min = np.empty(a.shape[0]), np.empty(a.shape[0])
        _segment_min_kernel(_c(a), _c(b), radius, half_t, s_min, f_min)
    else:
        s_min, f_min = _segment_min_x(a, b, radius, half_t, xp)
    return _from_xp(s_min), _from_xp(f_min)


def _first_touch(
    a: torch.Tensor, b: torch.Tensor, radius: float, half_t: float, r: float
) -> torch.Tensor:
    """First ``s`` in [0, 1] where the segment ``a + s (b - a)`` (``[E, 3]``, racket frame)
    comes within ``r`` of the disc; ``inf`` where it never does. The distance is convex along
    the segment: after its minimum (:func:`_segment_min`) the touching instant is bisected on
    the decreasing part before it."""
    xp, (a, b) = _to_xp(a, b)
    if xp is np:
        a, b = _c(a), _c(b)
        s_min, f_min = np.empty(a.shape[0]), np.empty(a.shape[0])
        _segment_min_kernel(a, b, radius, half_t, s_min, f_min)
        s = np.empty(a.shape[0])
        _bisect_kernel(a, b, radius, half_t, r, s_min, s)
    else:
        s_min, f_min = _segment_min_x(a, b, radius, half_t, xp)
        s = _bisect_touch_x(a, b, radius, half_t, r, s_min, xp)
    return _from_xp(xp.where(f_min <= r, s, math.inf))


def _bisect_touch_x(a, b, radius: float, half_t: float, r: float, hi, xp):
    f = _line_distance(a, b, radius, half_t, xp)
    lo = hi * 0.0
    for _ in range(_SEARCH_ITERS):
        mid = 0.5 * (lo + hi)
        inside = f(mid) <= r
        hi = xp.where(inside, mid, hi)
        lo = xp.where(inside, lo, mid)
    return xp.where(f(lo) <= r, lo, hi)


def _bisect_touch(
    a: torch.Tensor, b: torch.Tensor, radius: float, half_t: float, r: float, hi: torch.Tensor
) -> torch.Tensor:
    """Bisection on ``[0, hi [E]]`` for the instant the segments ``a + s (b - a)`` come within
    ``r`` of the disc, for segments outside at 0 and within at ``hi`` (one crossing)."""
    xp, (a, b, hi) = _to_xp(a, b, hi)
    if xp is np:
        s = np.empty(a.shape[0])
        _bisect_kernel(_c(a), _c(b), radius, half_t, r, _c(hi), s)
        return _from_xp(s)
    return _from_xp(_bisect_touch_x(a, b, radius, half_t, r, hi, xp))


# The searches on the CPU: numba kernels of the numpy code above, one scalar loop per entry
# (the same operations in the same order: the same numbers), instead of ~500 array ops.
def _c(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64)


@numba.njit(cache=True, error_model="numpy")
def _point_distance(a, d, s, radius, half_t):
    """:func:`_line_distance`'s ``f`` at ``a + s d`` (``a, d``: one entry's ``[3]``)."""
    dx = math.hypot(a[0] + s * d[0], a[1] + s * d[1]) - radius
    dz = abs(a[2] + s * d[2]) - half_t
    inside = min(max(dx, dz), 0.0)
    return math.hypot(max(dx, 0.0), max(dz, 0.0)) + inside


@numba.njit(cache=True, error_model="numpy")
def _segment_min_kernel(a, b, radius, half_t, s_min, f_min):
    """:func:`_segment_min_x` per entry of ``a, b [E, 3]`` into ``s_min, f_min [E]``."""
    d = np.empty(3)
    for e in range(a.shape[0]):
        for c in range(3):
            d[c] = b[e, c] - a[e, c]
        ae = a[e]
        lo, hi = 0.0, 1.0
        x1, x2 = hi - _GOLDEN, lo + _GOLDEN
        f1 = _point_distance(ae, d, x1, radius, half_t)
        f2 = _point_distance(ae, d, x2, radius, half_t)
        for _ in range(_SEARCH_ITERS):
            if f1 <= f2:  # the minimum lies in [lo, x2]
                hi = x2
                x_new = hi - (hi - lo) * _GOLDEN
                f_new = _point_distance(ae, d, x_new, radius, half_t)
                x1, x2, f1, f2 = x_new, x1, f_new, f1
            else:
                lo = x1
                x_new = lo + (hi - lo) * _GOLDEN
                f_new = _point_distance(ae, d, x_new, radius, half_t)
                x1, x2, f1, f2 = x2, x_new, f2, f_new
        sm = x1 if f1 <= f2 else x2
        fm = min(f1, f2)
        f_a = _point_distance(ae, d, 0.0, radius, half_t)
        f_b = _point_distance(ae, d, 1.0, radius, half_t)
        if f_a <= fm:
            sm = 0.0
        fm = min(fm, f_a)
        if f_b < fm:
            sm = 1.0
        s_min[e], f_min[e] = sm, min(fm, f_b)


@numba.njit(cache=True, error_model="numpy")
def _bisect_kernel(a, b, radius, half_t, r, hi_in, s):
    """:func:`_bisect_touch_x` per entry of ``a, b [E, 3]``, ``hi_in [E]`` into ``s [E]``."""
    d = np.empty(3)
    for e in range(a.shape[0]):
        for c in range(3):
            d[c] = b[e, c] - a[e, c]
        ae = a[e]
        lo, hi = 0.0, hi_in[e]
        for _ in range(_SEARCH_ITERS):
            mid = 0.5 * (lo + hi)
            if _point_distance(ae, d, mid, radius, half_t) <= r:
                hi = mid
            else:
                lo = mid
        s[e] = lo if _point_distance(ae, d, lo, radius, half_t) <= r else hi
