"""Crashes: an executed stroke whose racket or arm touches the table (section III-D's reason
for the safety checks). Kinematic, on the executed :class:`~ttrl.envs.tracking.ArmMotion`
(the arm is driven kinematically in both backends, so one check serves both).

Geometry (world frame, the table a box of the footprint below its top):
- arm: the link centre lines (``Arm.link_points``, the straight links between DH frame
  origins, sampled every ``_LINK_SPACING``) with the links' radius (``crash.link_radius``,
  default the robot's): a point over the footprint less than the radius above the top touches it;
- racket: the disc's lowest point, ``c_z - r sqrt(1 - n_z^2) - (t / 2) |n_z|`` (centre c,
  radius r, thickness t, unit normal n), below the top while the centre is within one
  radius of the footprint.

Each point's clearance is ``max(horizontal distance outside the footprint (Chebyshev),
height above the keep-out top)``: positive outside, <= 0 touching, and it changes at most as
fast as the point moves. Samples every 25 check periods; an interval around a sample whose
clearance is below the farthest any point can move in half an interval (``sum_j lever_j
(|qd_j| h / 2 + max|qdd_j| h^2 / 8)``, the sample's joint speeds and the motion's largest
accelerations, levers ``Arm.racket_levers`` plus the rim's radius) is resampled
five times finer, down to the check period ``1 / check_rate``: a touch shorter than it can
be missed, one longer is not.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import torch

from ttrl.envs.config import CrashConfig
from ttrl.envs.geometry import use_kernels
from ttrl.envs.tracking import ArmMotion
from ttrl.frames import Table
from ttrl.kinematics import Arm
from ttrl.kinematics._fast import joint_frame

# Largest spacing of the checked points along a link [m]: the clearance changes at most as
# fast as the point moves along the link, so a touch between two points is missed only if it
# is shallower than half the spacing (5 mm).
_LINK_SPACING = 0.01
# Each interval is resampled this many times finer where a point may reach the table, from
# _FINE**_LEVELS check periods down to one.
_FINE = 5
_LEVELS = 2
# Samples per block of the clearance evaluation (bounds the [samples, points, 3] temporaries).
_BLOCK = 65536


class CrashCheck:
    """First time the executed motion touches the table, per swing.

    Args:
        arm: the robot.
        cfg: crash settings.
        table: the table.
    """

    def __init__(self, arm: Arm, cfg: CrashConfig, table: Table | None = None) -> None:
        self.arm, self.cfg = arm, cfg
        self.table = table if table is not None else Table()
        self.racket = arm.fk_world  # racket centre [M, 3], frame [M, 3, 3], world frame
        self.link_radius = arm.link_radius if cfg.link_radius is None else cfg.link_radius
        lp = arm.link_points(arm.home.to(torch.float64).unsqueeze(0))[0]  # [n + 1, 3]
        # Convex combinations of consecutive link points: the arm's checked points (the
        # racket centre, the last link point, is checked as a disc instead).
        rows = []
        for k in range(lp.shape[0] - 1):  # each segment's start, not its end
            m = max(1, int(math.ceil(float((lp[k + 1] - lp[k]).norm()) / _LINK_SPACING)))
            for j in range(m):
                w = torch.zeros(lp.shape[0], dtype=torch.float64)
                lam = j / m
                w[k], w[k + 1] = 1.0 - lam, lam
                rows.append(w)
        self.weights = torch.stack(rows)  # [P, n + 1]
        # The CPU kernel's constants: the arm's world-frame chain constants (its FK kernel's),
        # each point's segment start and fraction along it.
        self._chain = arm.chain_constants("world")
        seg = (self.weights > 0).to(torch.int64).argmax(-1)  # first non-zero weight
        self._seg = seg.numpy().astype(np.int64)
        self._lam = self.weights.gather(1, (seg + 1).unsqueeze(-1)).squeeze(-1).numpy().copy()
        self.speed_levers = arm.racket_levers() + arm.racket_radius  # rim: r per rad/s too

    def clearance(self, q: torch.Tensor) -> torch.Tensor:
        """``[M]`` smallest clearance of the arm and racket from the table at joint angles
        ``q [M, 6]`` [m] (<= 0: touching)."""
        out = []
        for i in range(0, q.shape[0], _BLOCK):
            out.append(self._clearance(q[i : i + _BLOCK]))
        return torch.cat(out) if out else q.new_zeros(0)

    def _clearance(self, q: torch.Tensor) -> torch.Tensor:
        tb = self.table
        if use_kernels(q):
            out = np.empty(q.shape[0])
            k = self._chain
            _clearance_kernel(
                np.ascontiguousarray(q.numpy()), k.offset, k.rows, k.tool, k.start, self._seg,
                self._lam, tb.half_length, tb.half_width, tb.height, self.link_radius,
                self.arm.racket_radius, 0.5 * self.arm.racket_thickness, out,
            )  # fmt: skip
            return torch.from_numpy(out)
        return self.torch_clearance(q)

    def torch_clearance(self, q: torch.Tensor) -> torch.Tensor:
        """:meth:`clearance` in torch ops (any device)."""
        tb = self.table
        top = tb.height
        lp = self.arm.link_coords(q)  # [n + 1, 3, M], base frame
        m = q.shape[0]
        pts = (self.weights.to(q) @ lp.reshape(lp.shape[0], 3 * m)).view(-1, 3, m)  # [P, 3, M]
        base_pos, base_rot = (x.to(q) for x in self.arm.base_pose)
        if not bool((base_rot == torch.eye(3, dtype=q.dtype, device=q.device)).all()):
            pts = torch.einsum("ij,pjm->pim", base_rot, pts)
        x = pts[:, 0] + base_pos[0]
        y = pts[:, 1] + base_pos[1]
        z = pts[:, 2] + base_pos[2]
        out_xy = torch.maximum(x.abs() - tb.half_length, y.abs() - tb.half_width)
        arm_c = torch.maximum(out_xy, z - (top + self.link_radius)).amin(0)
        c, rot = self.racket(q)
        nz = rot[:, 2, 2].abs()
        r = self.arm.racket_radius
        low = c[:, 2] - r * torch.sqrt((1.0 - nz * nz).clamp_min(0.0))
        low = low - 0.5 * self.arm.racket_thickness * nz
        rim_xy = torch.maximum(c[:, 0].abs() - tb.half_length, c[:, 1].abs() - tb.half_width) - r
        racket_c = torch.maximum(rim_xy, low - top)
        return torch.minimum(arm_c, racket_c)

    def first_crash(self, motion: ArmMotion, t_stop: torch.Tensor) -> torch.Tensor:
        """``[N]`` first time since launch [s] at which the motion touches the table, within
        ``[motion.start, min(motion.end, t_stop)]`` (``inf``: never)."""
        n = motion.batch_size
        dtype = torch.float64
        dev = motion.start.device
        out = torch.full((n,), math.inf, dtype=dtype, device=dev)
        if n == 0:
            return out
        finest = 1.0 / self.cfg.check_rate
        h = finest * _FINE**_LEVELS
        t0 = motion.start.to(dtype)
        t1 = torch.minimum(motion.end.to(dtype), t_stop.to(dtype).to(dev))
        span = (t1 - t0).clamp_min(0.0)
        k = int(math.ceil(float(span.max()) / h)) + 1
        rows = torch.arange(n, device=dev).repeat_interleave(k)
        t = (t0.unsqueeze(-1) + h * torch.arange(k, dtype=dtype, device=dev)).reshape(-1)
        keep = t <= t1[rows] + 0.5 * h
        rows, t = rows[keep], torch.minimum(t[keep], t1[rows[keep]])
        levers = self.speed_levers.to(dtype).to(dev)
        acc = motion.max_accel.to(dtype)
        offs = (torch.arange(_FINE, dtype=dtype, device=dev) - 0.5 * (_FINE - 1)) / _FINE
        hit_rows, hit_t = [], []
        for level in range(_LEVELS + 1):
            q, qd = motion.state_of(rows, t, velocity=level < _LEVELS)
            c = self.clearance(q)
            hit = c <= 0.0
            hit_rows.append(rows[hit])
            hit_t.append(t[hit])
            if level == _LEVELS:
                break
            # Intervals of +-h/2 around a sample in which some point may reach the table: a
            # joint turns at most |qd| h / 2 + max|qdd| h^2 / 8 within one.
            assert qd is not None
            travel = torch.addcmul(qd.abs() * (0.5 * h), acc[rows], torch.tensor(h * h / 8.0))
            near = ~hit & (c <= travel @ levers)
            rows = rows[near].repeat_interleave(_FINE)
            t = (t[near].unsqueeze(-1) + offs * h).reshape(-1)
            t = torch.minimum(torch.maximum(t, t0[rows]), t1[rows])
            h /= _FINE
            if rows.numel() == 0:
                break
        rows, t = torch.cat(hit_rows), torch.cat(hit_t)
        if rows.numel():
            out.scatter_reduce_(0, rows, t, reduce="amin")
        return out


@numba.njit(cache=True, error_model="numpy")
def _clearance_kernel(
    q, offset, rows, tool, start, seg, lam, hl, hw, top, link_r, racket_r, half_t, out
):  # pragma: no cover - numba
    """:meth:`CrashCheck.torch_clearance` per sample ``q [M, n]`` into ``out [M]``: the arm's
    DH chain (:func:`ttrl.kinematics._fast.joint_frame` with the arm's world-frame
    ``ChainConstants``: theta ``offset``, ``rows``, ``tool``, ``start``), the link points
    ``seg, lam [P]`` (start of the segment between link points ``seg`` and ``seg + 1``,
    fraction ``lam`` along it) and the racket disc. Fused per sample (FK and clearance in one
    pass): 4-5x the arm's FK kernel followed by array arithmetic on [P, 3, M] points."""
    n = rows.shape[0]
    pts = np.empty((n + 1, 3))
    for m in range(q.shape[0]):
        o0, o1, o2 = start[0, 0], start[0, 1], start[0, 2]
        x0, x1, x2 = start[1, 0], start[1, 1], start[1, 2]
        y0, y1, y2 = start[2, 0], start[2, 1], start[2, 2]
        z0, z1, z2 = start[3, 0], start[3, 1], start[3, 2]
        for i in range(n):
            th = q[m, i] + offset[i]
            o0, o1, o2, x0, x1, x2, y0, y1, y2, z0, z1, z2 = joint_frame(
                o0, o1, o2, x0, x1, x2, y0, y1, y2, z0, z1, z2, rows[i], math.cos(th), math.sin(th)
            )
            pts[i, 0], pts[i, 1], pts[i, 2] = o0, o1, o2
        # Racket centre and normal's z: the tool frame (rows of ``tool``: along x, y, z of
        # DH frame n; columns: the tool's axes and origin).
        c0 = o0 + tool[0, 3] * x0 + tool[1, 3] * y0 + tool[2, 3] * z0
        c1 = o1 + tool[0, 3] * x1 + tool[1, 3] * y1 + tool[2, 3] * z1
        c2 = o2 + tool[0, 3] * x2 + tool[1, 3] * y2 + tool[2, 3] * z2
        pts[n, 0], pts[n, 1], pts[n, 2] = c0, c1, c2
        nz = abs(tool[0, 2] * x2 + tool[1, 2] * y2 + tool[2, 2] * z2)
        low = c2 - racket_r * math.sqrt(max(1.0 - nz * nz, 0.0)) - half_t * nz
        rim_xy = max(abs(c0) - hl, abs(c1) - hw) - racket_r
        best = max(rim_xy, low - top)
        for p in range(seg.shape[0]):
            k, lm = seg[p], lam[p]
            x = pts[k, 0] + lm * (pts[k + 1, 0] - pts[k, 0])
            y = pts[k, 1] + lm * (pts[k + 1, 1] - pts[k, 1])
            z = pts[k, 2] + lm * (pts[k + 1, 2] - pts[k, 2])
            cl = max(max(abs(x) - hl, abs(y) - hw), z - (top + link_r))
            best = min(best, cl)
        out[m] = best
