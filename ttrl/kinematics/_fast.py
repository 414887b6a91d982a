"""The arm's one fast path: pose, Jacobian and link points of a standard-DH arm, per row, as
a numba kernel (CPU, no autograd).

The reference is pytorch-kinematics (:meth:`ttrl.kinematics.Arm.fk` / ``jacobian`` on the
reference path); the tests hold this kernel to it and to a hand-written Table II product at
1e-12. Why a kernel: the IK loop needs pose and Jacobian every iteration and the
simulator's contact search ~50k racket poses per batch; pytorch-kinematics costs ~0.3 ms
per call at one row (Python tree traversal) and multiplies 4 x 4 matrices per joint, where
this propagates two frame axes per joint in registers (timings: benchmarks/README.md).

Per joint, ``x_i = cos(theta) x + sin(theta) y``, ``y' = cos(theta) y - sin(theta) x``,
then ``y_i, z_i`` = ``y', z`` turned by alpha about ``x_i``, and
``o_i = o_{i-1} + d_i z_{i-1} + a_i x_i``: the standard-DH product
``T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` written on axis vectors.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numba
import numpy as np

from ttrl.kinematics.dh import DHRow


def _exact(x: float) -> float:
    """``x`` with round-off around 0 and +-1 removed (cos 90 deg = 6e-17), so the table's
    vanishing terms are exactly zero."""
    for v in (0.0, 1.0, -1.0):
        if abs(x - v) <= 1e-12:
            return v
    return x


class ChainConstants(NamedTuple):
    """The kernel's constants of one arm (read-only float64 numpy arrays).

    ``rows [n, 4]``: per joint ``(d, a, cos alpha, sin alpha)``; ``offset [n]``: theta
    offsets; ``tool [3, 4]``: row k = the tool frame's axes (columns 0-2) and origin
    (column 3) along DH frame n's axis k; ``start [4, 3]``: frame 0's origin and x, y, z axes
    in the frame the results are wanted in.
    """

    rows: np.ndarray
    offset: np.ndarray
    tool: np.ndarray
    start: np.ndarray


def chain_constants(
    dh: Sequence[DHRow], tool: np.ndarray, origin: np.ndarray, rotation: np.ndarray
) -> ChainConstants:
    """:class:`ChainConstants` of ``dh`` with the tool ``[4, 4]`` in DH frame n and frame 0
    at ``origin [3]``, ``rotation [3, 3]`` (columns: its axes) in the output frame."""
    rows = np.array(
        [
            [_exact(r.d), _exact(r.a), _exact(math.cos(r.alpha)), _exact(math.sin(r.alpha))]
            for r in dh
        ]
    )
    tool_ = np.vectorize(_exact)(np.asarray(tool, dtype=np.float64)[:3, :4])
    start = np.concatenate(
        [np.asarray(origin, np.float64)[None], np.asarray(rotation, np.float64).T]
    )
    out = ChainConstants(
        rows, np.array([r.theta_offset for r in dh]), np.ascontiguousarray(tool_), start
    )
    for a in out:
        a.setflags(write=False)
    return out


def chain(
    q: np.ndarray, consts: ChainConstants, jacobian: bool = False, links: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Tool pose (and Jacobian, link points) of the rows of ``q [n, B]`` [rad], coordinate-major
    (batch last), in the frame of ``consts.start``, float64.

    Returns:
        ``pos [3, B]`` [m]; ``rot [3, 3, B]`` with ``rot[k]`` the tool frame's k-th axis
        (column k of its rotation matrix); ``jac [n, 6, B]`` (row j: joint j's
        ``[linear; angular]`` Jacobian column at the tool origin) or None; ``links
        [n + 1, 3, B]`` (origins of DH frames 1..n, then the tool origin) or None.
    """
    n, b = q.shape
    theta = q + consts.offset[:, None]
    cos, sin = np.cos(theta), np.sin(theta)  # numpy's vectorised libm: ~2x the kernel's calls
    pos, rot = np.empty((3, b)), np.empty((3, 3, b))
    jac = np.empty((n, 6, b) if jacobian else (0, 6, 1))
    pts = np.empty((n + 1, 3, b) if links else (0, 3, 1))
    _chain_kernel(cos, sin, consts.rows, consts.tool, consts.start, pos, rot, jac, pts)
    return pos, rot, (jac if jacobian else None), (pts if links else None)


@numba.njit(cache=True, error_model="numpy", inline="always")
def joint_frame(o0, o1, o2, x0, x1, x2, y0, y1, y2, z0, z1, z2, row, c, s):  # pragma: no cover
    """The standard DH step of one joint, the arm's one DH recurrence for compiled code:
    frame i-1 (origin ``o``, axes ``x, y, z`` as scalars, in the output frame) -> frame i
    through ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``, with ``row = (d, a, cos alpha, sin alpha)``
    (:class:`ChainConstants`) and ``c, s`` = cos, sin of theta (joint angle + offset). Returns
    frame i's ``o, x, y, z`` (12 scalars). Numba inlines it: the scalars stay in registers."""
    d, a, ca, sa = row[0], row[1], row[2], row[3]
    xn0, xn1, xn2 = x0 * c + y0 * s, x1 * c + y1 * s, x2 * c + y2 * s
    yr0, yr1, yr2 = y0 * c - x0 * s, y1 * c - x1 * s, y2 * c - x2 * s
    o0, o1, o2 = o0 + d * z0 + a * xn0, o1 + d * z1 + a * xn1, o2 + d * z2 + a * xn2
    y0, y1, y2 = ca * yr0 + sa * z0, ca * yr1 + sa * z1, ca * yr2 + sa * z2
    z0, z1, z2 = ca * z0 - sa * yr0, ca * z1 - sa * yr1, ca * z2 - sa * yr2
    return o0, o1, o2, xn0, xn1, xn2, y0, y1, y2, z0, z1, z2


@numba.njit(cache=True, error_model="numpy")
def _chain_kernel(cos, sin, rows, tool, start, pos, rot, jac, pts):  # pragma: no cover - numba
    """:func:`chain` per row: ``cos, sin [n, B]`` of the DH angles into ``pos``, ``rot``, and
    ``jac`` / ``pts`` unless they have no rows (not wanted)."""
    n, nb = cos.shape
    want_jac, want_pts = jac.shape[0] > 0, pts.shape[0] > 0
    zs = np.empty((n, 3))
    os = np.empty((n, 3))
    for b in range(nb):
        # Scalars, not [3] arrays: LLVM keeps them in registers.
        o0, o1, o2 = start[0, 0], start[0, 1], start[0, 2]
        x0, x1, x2 = start[1, 0], start[1, 1], start[1, 2]
        y0, y1, y2 = start[2, 0], start[2, 1], start[2, 2]
        z0, z1, z2 = start[3, 0], start[3, 1], start[3, 2]
        for j in range(n):
            # Joint j turns about z_{j-1} through o_{j-1}.
            zs[j, 0], zs[j, 1], zs[j, 2] = z0, z1, z2
            os[j, 0], os[j, 1], os[j, 2] = o0, o1, o2
            o0, o1, o2, x0, x1, x2, y0, y1, y2, z0, z1, z2 = joint_frame(
                o0, o1, o2, x0, x1, x2, y0, y1, y2, z0, z1, z2, rows[j], cos[j, b], sin[j, b]
            )
            if want_pts:
                pts[j, 0, b], pts[j, 1, b], pts[j, 2, b] = o0, o1, o2
        t = tool
        p0 = o0 + t[0, 3] * x0 + t[1, 3] * y0 + t[2, 3] * z0
        p1 = o1 + t[0, 3] * x1 + t[1, 3] * y1 + t[2, 3] * z1
        p2 = o2 + t[0, 3] * x2 + t[1, 3] * y2 + t[2, 3] * z2
        pos[0, b], pos[1, b], pos[2, b] = p0, p1, p2
        for k in range(3):
            rot[k, 0, b] = t[0, k] * x0 + t[1, k] * y0 + t[2, k] * z0
            rot[k, 1, b] = t[0, k] * x1 + t[1, k] * y1 + t[2, k] * z1
            rot[k, 2, b] = t[0, k] * x2 + t[1, k] * y2 + t[2, k] * z2
        if want_pts:
            pts[n, 0, b], pts[n, 1, b], pts[n, 2, b] = p0, p1, p2
        if want_jac:
            for j in range(n):
                w0, w1, w2 = zs[j, 0], zs[j, 1], zs[j, 2]
                r0, r1, r2 = p0 - os[j, 0], p1 - os[j, 1], p2 - os[j, 2]
                jac[j, 0, b] = w1 * r2 - w2 * r1
                jac[j, 1, b] = w2 * r0 - w0 * r2
                jac[j, 2, b] = w0 * r1 - w1 * r0
                jac[j, 3, b], jac[j, 4, b], jac[j, 5, b] = w0, w1, w2
