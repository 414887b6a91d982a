"""Geometry shared by the simulators: the racket disc, the arm's reach, flight events."""

from __future__ import annotations

import math

import numba
import numpy as np
import torch

from ttrl.kinematics import Arm
from ttrl.kinematics.dh import dh_axes_coords, dh_coords, dh_tool_pose
from ttrl.numerics import use_fast


def use_kernels(*tensors: torch.Tensor) -> bool:
    """Whether a call on ``tensors`` takes the simulators' CPU kernels (float64 only): the
    dispatch rule :func:`ttrl.numerics.use_fast`."""
    return use_fast(*tensors, dtypes=(torch.float64,))


def disc_distance(p: torch.Tensor, radius: float, half_thickness: float) -> torch.Tensor:
    """Distance ``[...]`` from points ``p [..., 3]`` given in the racket frame to the solid
    racket disc (cylinder of ``radius`` about z, ``|z| <= half_thickness``) [m]; negative inside.

    A ball of radius r touches the racket where this is <= r (the Minkowski sum of disc and
    ball: a rounded cylinder), the shape PyBullet's collision detection sees too.
    """
    rho = p[..., :2].norm(dim=-1)
    dx = rho - radius
    dz = p[..., 2].abs() - half_thickness
    outside = torch.stack([dx.clamp_min(0.0), dz.clamp_min(0.0)], -1).norm(dim=-1)
    inside = torch.maximum(dx, dz).clamp_max(0.0)
    return outside + inside


def lever_arms(arm: Arm) -> torch.Tensor:
    """``[n]`` upper bounds on the distance from joint j's axis to any point of the racket
    disc [m]: the summed translations of the DH rows from j on, the racket offset and radius.

    A racket point then moves at most ``sum_j |qd_j| lever_j`` [m/s].
    """
    rows = [math.hypot(r.d, r.a) for r in arm.dh]
    tool = float(arm.racket_offset[:3, 3].norm())
    tail = torch.tensor(rows, dtype=torch.float64).flip(0).cumsum(0).flip(0)
    return tail + tool + arm.racket_radius


def reach(arm: Arm) -> float:
    """Upper bound on the distance from the base origin to any racket point [m]."""
    return float(lever_arms(arm)[0])


def first_root(c0: torch.Tensor, c1: torch.Tensor, c2: torch.Tensor, h: float) -> torch.Tensor:
    """Smallest ``s`` in ``[0, h]`` with ``c0 + c1 s + c2 s^2 / 2 = 0``; ``h`` if none [s].

    Over one sample interval the flight is this quadratic to ``jerk h^3 / 6`` (micrometres
    at 10 ms): that is how event instants (bounce, net, leaving the table plane) are placed
    between samples. Shapes broadcast; float64.
    """
    # Scaled by a power of two so that max |c| is in [0.5, 1): the roots are unchanged bit
    # for bit (every operation below commutes exactly with such a scale), and the
    # discriminant of tiny coefficients no longer underflows to 0.
    c0, c1, c2 = torch.broadcast_tensors(c0, c1, c2)
    big = torch.maximum(torch.maximum(c0.abs(), c1.abs()), c2.abs())
    k = torch.where(torch.isfinite(big), -torch.frexp(big).exponent, 0)
    one = torch.ones_like(big)
    # In two factors: 2^k alone overflows for subnormal coefficients (k up to 1074).
    s1, s2 = torch.ldexp(one, k // 2), torch.ldexp(one, k - k // 2)
    c0, c1, c2 = c0 * s1 * s2, c1 * s1 * s2, c2 * s1 * s2
    a = 0.5 * c2
    disc = c1 * c1 - 4.0 * a * c0
    sq = disc.clamp_min(0.0).sqrt()
    # Stable roots: q = -(b + sign(b) sqrt(disc)) / 2; roots q / a and c / q.
    q = -0.5 * (c1 + torch.where(c1 >= 0, sq, -sq))
    inf = torch.full_like(c0, math.inf)
    safe_q = torch.where(q != 0, q, torch.ones_like(q))
    safe_a = torch.where(a != 0, a, torch.ones_like(a))
    r1 = torch.where(q != 0, c0 / safe_q, inf)
    r2 = torch.where(a != 0, q / safe_a, inf)
    r1 = torch.where(disc >= 0, r1, inf)
    r2 = torch.where(disc >= 0, r2, inf)
    # A root before 0 is a crossing that already happened (the previous interval caught it
    # at its end, where the 1e-9 slack is): never count it again at s = 0. The stable
    # roots are quotients of exact inputs, so their sign is exact.
    ok1 = (r1 >= 0.0) & (r1 <= h * (1 + 1e-9))
    ok2 = (r2 >= 0.0) & (r2 <= h * (1 + 1e-9))
    best = torch.minimum(torch.where(ok1, r1, inf), torch.where(ok2, r2, inf))
    best = torch.where(c0 == 0, torch.zeros_like(best), best)  # already on the level
    return torch.where(torch.isfinite(best), best, torch.full_like(best, h)).clamp(0.0, h)


class RacketPose:
    """Racket pose in the WORLD frame for large batches of joint angles: the axis-vector DH
    kernel of :mod:`ttrl.kinematics.dh` started from the base pose.

    Why not ``Arm.fk_world``: the simulator's contact search needs ~50k poses per batch of
    1024 episodes; multiplying 4 x 4 matrices per joint (``fk_dh``, pytorch-kinematics)
    spends most of its time on tiny batched matmuls, while :func:`dh_axes_coords` mixes two
    frame axes per joint on component-major ``[3, M]`` rows: about 15x cheaper than
    ``fk_world(method="dh")`` at M = 20k, the same numbers to round-off
    (``tests/envs/test_geometry.py`` checks against pytorch-kinematics).
    """

    def __init__(self, arm: Arm) -> None:
        self.arm = arm
        base_pos, base_rot = (x.to(torch.float64) for x in arm.base_pose)
        self.start = (base_pos.reshape(3, 1), *(base_rot[:, j].reshape(3, 1) for j in range(3)))
        # The same constants as numpy arrays for the CPU kernel: DH rows (d, a, cos alpha,
        # sin alpha, theta offset) as dh_coords rounds them, the tool and frame 0.
        consts = dh_coords(arm.dh, arm.racket_offset, torch.float64, "cpu")
        self._rows = np.array(consts.rows)
        self._offset = consts.theta_offset[:, 0].clone()
        self._tool = np.array([list(consts.tool_rot[k]) + [consts.tool_pos[k]] for k in range(3)])
        self._start = np.stack([t.reshape(3).numpy() for t in self.start])  # o, x, y, z

    def __call__(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``q [M, n]`` [rad] -> racket centre ``[M, 3]`` [m] and frame ``[M, 3, 3]``
        (columns: racket axes, column 2 the normal), world frame, dtype of ``q``."""
        if use_kernels(q):
            m = q.shape[0]
            # torch's vectorised cos and sin: about twice as fast as the kernel's libm calls.
            theta = q + self._offset
            cos, sin = torch.cos(theta).numpy(), torch.sin(theta).numpy()
            pos, rot = np.empty((m, 3)), np.empty((m, 3, 3))
            _racket_kernel(cos, sin, self._rows, self._tool, self._start, pos, rot)
            return torch.from_numpy(pos), torch.from_numpy(rot)
        return self.torch_pose(q)

    def torch_pose(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`__call__` in torch ops (any device, autograd)."""
        dev = q.device
        consts = dh_coords(self.arm.dh, self.arm.racket_offset, torch.float64, dev)
        start = tuple(t.to(dev) for t in self.start)
        origins, _, frame = dh_axes_coords(q.T.to(torch.float64), consts, start)
        p, rot = dh_tool_pose(origins[-1], frame, consts)  # [3, M], [3 (column), 3, M]
        m = q.shape[0]
        return p.expand(3, m).T.to(q.dtype), rot.permute(2, 1, 0).to(q.dtype)


@numba.njit(cache=True, error_model="numpy")
def _racket_kernel(cos, sin, rows, tool, start, pos, rot):
    """:class:`RacketPose` per sample: :func:`dh_axes_coords`'s axis-vector recursion and
    :func:`dh_tool_pose` (the same terms; the zero and unit constants of the DH table make
    its skipped terms exact), one pass instead of ~45 array ops. ``cos, sin [M, n]`` of the
    DH angles -> ``pos [M, 3]``, ``rot [M, 3, 3]`` (column k: racket axis k). ``rows
    [n, 4]``: d, a, cos alpha, sin alpha; ``tool [3, 4]``: row k the tool's coordinates
    along frame n's axis k (rotation, then position); ``start [4, 3]``: frame 0's origin
    and axes."""
    n = rows.shape[0]
    # Scalars, not [3] arrays: LLVM keeps them in registers.
    for i in range(cos.shape[0]):
        o0, o1, o2 = start[0, 0], start[0, 1], start[0, 2]
        x0, x1, x2 = start[1, 0], start[1, 1], start[1, 2]
        y0, y1, y2 = start[2, 0], start[2, 1], start[2, 2]
        z0, z1, z2 = start[3, 0], start[3, 1], start[3, 2]
        for j in range(n):
            d, a, ca, sa = rows[j, 0], rows[j, 1], rows[j, 2], rows[j, 3]
            cj, sj = cos[i, j], sin[i, j]
            xn0, xn1, xn2 = x0 * cj + y0 * sj, x1 * cj + y1 * sj, x2 * cj + y2 * sj
            yr0, yr1, yr2 = y0 * cj - x0 * sj, y1 * cj - x1 * sj, y2 * cj - x2 * sj
            o0, o1, o2 = o0 + d * z0 + a * xn0, o1 + d * z1 + a * xn1, o2 + d * z2 + a * xn2
            x0, x1, x2 = xn0, xn1, xn2
            y0, y1, y2 = ca * yr0 + sa * z0, ca * yr1 + sa * z1, ca * yr2 + sa * z2
            z0, z1, z2 = ca * z0 - sa * yr0, ca * z1 - sa * yr1, ca * z2 - sa * yr2
        t = tool
        pos[i, 0] = o0 + t[0, 3] * x0 + t[1, 3] * y0 + t[2, 3] * z0
        pos[i, 1] = o1 + t[0, 3] * x1 + t[1, 3] * y1 + t[2, 3] * z1
        pos[i, 2] = o2 + t[0, 3] * x2 + t[1, 3] * y2 + t[2, 3] * z2
        for k in range(3):
            rot[i, 0, k] = t[0, k] * x0 + t[1, k] * y0 + t[2, k] * z0
            rot[i, 1, k] = t[0, k] * x1 + t[1, k] * y1 + t[2, k] * z1
            rot[i, 2, k] = t[0, k] * x2 + t[1, k] * y2 + t[2, k] * z2
