"""Standard Denavit-Hartenberg rows and batched torch kernels for FK, Jacobian and link points.

Standard DH (Table II of the paper): the transform from frame i-1 to frame i is
``T_i = Rz(q_i + theta_offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``; joint i rotates
about z_{i-1} through o_{i-1}. Frame 0 (the arm's base frame) has z along joint 1.

Why a kernel of our own next to pytorch-kinematics: the public ``Arm.fk`` /
``Arm.jacobian`` use pytorch-kinematics, but its generic tree traversal costs
~0.8 ms per call at B = 1 here, and IK needs FK + Jacobian every iteration.
Writing ``T_i = cos(theta_i) C_i + sin(theta_i) S_i + K_i`` with constant
matrices gives pose and Jacobian together ~6x cheaper than pytorch-kinematics'
FK + Jacobian at B = 1 and ~5x at B = 1024 (``benchmarks/bench_kinematics.py``);
the tests check both paths against a hand-written DH product.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import torch

from ttrl.numerics.xp import TORCH


@dataclass(frozen=True)
class DHRow:
    """One row of a standard DH table. Lengths in m, angles in rad.

    Attributes:
        d: offset along z_{i-1} [m].
        theta_offset: constant added to the joint angle, ``theta_i = q_i + theta_offset`` [rad].
        a: length along x_i [m].
        alpha: twist about x_i [rad].
    """

    d: float
    theta_offset: float
    a: float
    alpha: float

    @classmethod
    def from_deg(cls, d: float, theta_offset_deg: float, a: float, alpha_deg: float) -> DHRow:
        """A row in the paper's units: ``d`` [m], ``theta_offset`` [deg], ``a`` [m],
        ``alpha`` [deg]."""
        return cls(float(d), math.radians(theta_offset_deg), float(a), math.radians(alpha_deg))

    def __post_init__(self) -> None:
        for name in ("d", "theta_offset", "a", "alpha"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"DHRow.{name} must be finite, got {getattr(self, name)}")


class DHTensors(NamedTuple):
    """Constants of a DH table in one dtype/device (built by :func:`dh_params`).

    ``theta_offset [n]``; ``cos_part``, ``sin_part``, ``const_part`` ``[n, 4, 4]`` with
    ``T_i(theta) = cos(theta) cos_part_i + sin(theta) sin_part_i + const_part_i``;
    ``base_axis [1, 3, 2]``: joint 1's axis z_0 and origin o_0 in frame 0 (columns).
    """

    theta_offset: torch.Tensor
    cos_part: torch.Tensor
    sin_part: torch.Tensor
    const_part: torch.Tensor
    base_axis: torch.Tensor


def dh_params(dh: Sequence[DHRow], dtype: torch.dtype, device: torch.device | str) -> DHTensors:
    """The :class:`DHTensors` of ``dh`` (computed in float64, then cast)."""
    pc = torch.diag(torch.tensor([1.0, 1.0, 0.0, 0.0], dtype=torch.float64))
    ps = torch.zeros(4, 4, dtype=torch.float64)
    ps[0, 1], ps[1, 0] = -1.0, 1.0
    p1 = torch.diag(torch.tensor([0.0, 0.0, 1.0, 1.0], dtype=torch.float64))
    tails = torch.stack([row_tail(r) for r in dh])  # Tz(d) Tx(a) Rx(alpha), [n, 4, 4]
    offsets = torch.tensor([r.theta_offset for r in dh], dtype=torch.float64)
    base_axis = torch.tensor([[[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]]], dtype=torch.float64)
    consts = (offsets, pc @ tails, ps @ tails, p1 @ tails, base_axis)
    return DHTensors(*(t.to(dtype=dtype, device=device) for t in consts))


def row_tail(row: DHRow) -> torch.Tensor:
    """``Tz(d) Tx(a) Rx(alpha)`` of one row (what follows the joint rotation), ``[4, 4]``,
    float64."""
    c, s = math.cos(row.alpha), math.sin(row.alpha)
    return torch.tensor(
        [[1.0, 0.0, 0.0, row.a], [0.0, c, -s, 0.0], [0.0, s, c, row.d], [0.0, 0.0, 0.0, 1.0]],
        dtype=torch.float64,
    )


def dh_frames(q: torch.Tensor, params: DHTensors, xp: Any = TORCH) -> torch.Tensor:
    """Poses of DH frames 1..n in frame 0, batched.

    Args:
        q: ``[B, n]`` joint angles [rad].
        params: :func:`dh_params` in the dtype/device of ``q`` (numpy arrays for
            ``xp = NUMPY``, see :mod:`ttrl.numerics.xp`).
        xp: the array backend of ``q`` and ``params``.

    Returns:
        ``[B, n, 4, 4]`` homogeneous transforms ``T_1 T_2 ... T_i`` (translations in m).
    """
    B, n = q.shape
    theta = q + params.theta_offset
    c = xp.cos(theta).reshape(B, n, 1, 1)
    s = xp.sin(theta).reshape(B, n, 1, 1)
    local = xp.addcmul(xp.addcmul(params.const_part, c, params.cos_part), s, params.sin_part)
    steps = xp.unbind(local, 1)
    out = [steps[0]]
    for t in steps[1:]:
        out.append(xp.bmm(out[-1], t))
    return xp.stack(out, 1)


def dh_fk_jacobian(
    q: torch.Tensor, params: DHTensors, tool: torch.Tensor, xp: Any = TORCH
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Tool pose and geometric Jacobian of a standard-DH serial arm, batched.

    Args:
        q: ``[B, n]`` joint angles [rad].
        params: :func:`dh_params` in the dtype/device of ``q``.
        tool: ``[4, 4]`` fixed transform from DH frame n to the tool frame.
        xp: the array backend of ``q``, ``params`` and ``tool`` (:func:`dh_frames`).

    Returns:
        ``pos [B, 3]`` [m] and ``rot [B, 3, 3]`` of the tool frame in frame 0, and
        ``jac [B, 6, n]``: geometric Jacobian in frame 0 at the tool origin, linear rows
        first (``[v; w] = jac @ qd``).
    """
    frames = dh_frames(q, params, xp)
    end = xp.matmul(frames[:, -1], tool)
    p_end = end[:, :3, 3]
    # Joint i turns about z_{i-1} through o_{i-1}; frame 0 is the identity: (z_0, o_0).
    head = xp.expand(params.base_axis, q.shape[0], 1, 3, 2)
    axes = xp.cat([head, frames[:, :-1, :3, 2:]], 1)  # [B, n, 3, 2]: (z_{i-1}, o_{i-1})
    z, o = xp.unbind(axes, -1)
    jv = xp.cross(z, xp.unsqueeze(p_end, 1) - o, -1)
    jac = xp.permute(xp.cat([jv, z], -1), 0, 2, 1)
    return p_end, end[:, :3, :3], jac


def dh_link_points(q: torch.Tensor, params: DHTensors, tool: torch.Tensor) -> torch.Tensor:
    """Origins of DH frames 1..n and of the tool frame, in frame 0.

    Args:
        q: ``[B, n]`` joint angles [rad].
        params: :func:`dh_params` in the dtype/device of ``q``.
        tool: ``[4, 4]`` fixed transform from DH frame n to the tool frame.

    Returns:
        ``[B, n + 1, 3]`` positions [m].
    """
    frames = dh_frames(q, params)
    tip = frames[:, -1, :3, :] @ tool[:, 3]  # [B, 3]
    return torch.cat([frames[:, :, :3, 3], tip.unsqueeze(1)], 1)


def _exact(x: float) -> float:
    """``x`` with round-off around 0 and +-1 removed (cos 90 deg = 6e-17), so the kernels
    below skip the terms that vanish and the multiplications by one."""
    for v in (0.0, 1.0, -1.0):
        if abs(x - v) <= 1e-12:
            return v
    return x


def _axpy(terms: Sequence[tuple[float, torch.Tensor | None]], xp: Any = TORCH) -> torch.Tensor:
    """``sum coef * t`` over ``(coef, t)`` with Python-float coefficients, in as few array ops
    as the zero and unit coefficients allow (``t`` None stands for a zero vector)."""
    out = None
    for coef, t in terms:
        if coef == 0.0 or t is None:
            continue
        if out is None:
            out = t if coef == 1.0 else (-t if coef == -1.0 else coef * t)
        elif xp.is_numpy:
            out = out + t if coef == 1.0 else out + coef * t
        else:
            out = out.add(t, alpha=coef)
    if out is None:
        raise ValueError("all terms are zero")
    return out


class DHCoords(NamedTuple):
    """Constants of :func:`dh_fk_jacobian_coords` (built, cached, by :func:`dh_coords`).

    ``rows``: per joint ``(d, a, cos alpha, sin alpha)`` as exact-ish Python floats;
    ``tool_rot`` ``[3][3]`` and ``tool_pos`` ``[3]`` Python floats (tool in DH frame n);
    ``theta_offset [n, 1]`` and ``axes [3, 3, 1]`` (frame 0's x, y, z) as tensors.
    """

    rows: tuple[tuple[float, float, float, float], ...]
    tool_rot: tuple[tuple[float, ...], ...]
    tool_pos: tuple[float, ...]
    theta_offset: torch.Tensor
    axes: torch.Tensor


_COORDS: dict[tuple, DHCoords] = {}


def dh_coords(
    dh: Sequence[DHRow],
    tool: torch.Tensor,
    dtype: torch.dtype,
    device: torch.device | str,
    xp: Any = TORCH,
) -> DHCoords:
    """The :class:`DHCoords` of ``dh`` and ``tool [4, 4]`` in one dtype/device, cached; for
    ``xp = NUMPY`` its arrays are read-only float64 numpy arrays (``dtype``, ``device``
    ignored)."""
    t = torch.as_tensor(tool, dtype=torch.float64).tolist()
    if xp.is_numpy:
        dtype, device = torch.float64, "cpu"
    key = (tuple(dh), tuple(map(tuple, t)), dtype, str(torch.device(device)), xp.is_numpy)
    if key not in _COORDS:
        consts = _make_coords(dh, t, dtype, device)
        if xp.is_numpy:
            consts = consts._replace(
                theta_offset=_frozen(consts.theta_offset), axes=_frozen(consts.axes)
            )
        _COORDS[key] = consts
    return _COORDS[key]


def _frozen(t: torch.Tensor) -> Any:
    """A read-only numpy copy of a cached tensor."""
    a = t.detach().cpu().numpy().copy()
    a.setflags(write=False)
    return a


@torch.inference_mode(False)  # a cache: its tensors must serve autograd callers too
def _make_coords(
    dh: Sequence[DHRow], t: list[list[float]], dtype: torch.dtype, device: torch.device | str
) -> DHCoords:
    """:func:`dh_coords` uncached, from the tool as nested lists ``t``."""
    rows = tuple(
        (_exact(r.d), _exact(r.a), _exact(math.cos(r.alpha)), _exact(math.sin(r.alpha)))
        for r in dh
    )
    return DHCoords(
        rows,
        tuple(tuple(_exact(v) for v in t[i][:3]) for i in range(3)),
        tuple(_exact(t[i][3]) for i in range(3)),
        torch.tensor([[r.theta_offset] for r in dh], dtype=dtype, device=device),
        torch.eye(3, dtype=dtype, device=device).unsqueeze(-1),
    )


def dh_axes_coords(
    q: torch.Tensor,
    consts: DHCoords,
    start: tuple[torch.Tensor | None, torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
    xp: Any = TORCH,
) -> tuple[list[torch.Tensor], list[torch.Tensor], tuple[torch.Tensor, ...]]:
    """DH frames 1..n propagated as axis vectors, coordinate-major (batch last): the one
    kernel behind :func:`dh_fk_jacobian_coords`, :func:`dh_link_coords` and the simulator's
    racket pose.

    Per joint, ``x_i = cos(theta) x + sin(theta) y``, ``y' = cos(theta) y - sin(theta) x``,
    then ``y_i, z_i`` = ``y', z`` turned by alpha about ``x_i``, and
    ``o_i = o_{i-1} + d_i z_{i-1} + a_i x_i``; terms that vanish for the table (alpha = 0
    or +-90 deg, a or d = 0) are skipped. About 45 array ops whose cost hardly depends on B,
    where the 4x4 ``bmm`` chain costs ~0.2 us per matrix.

    Args:
        q: ``[n, B]`` joint angles [rad].
        consts: :func:`dh_coords` in the dtype/device of ``q`` (of ``xp``).
        start: frame 0 as ``(origin, x, y, z)``, each ``[3, 1]`` (origin None: zero), in
            the frame the results are wanted in; default frame 0 itself.
        xp: the array backend of ``q`` and ``consts``
            (:mod:`ttrl.numerics.xp`).

    Returns:
        ``(origins, z_axes, (x_n, y_n, z_n))``: the origins ``o_1..o_n`` and the axes
        ``z_1..z_n`` (lists of ``[3, B]``, or ``[3, 1]`` where constant) and frame n's axes.
    """
    theta = q + consts.theta_offset
    cos, sin = xp.unbind(xp.cos(theta), 0), xp.unbind(xp.sin(theta), 0)
    if start is None:
        o, (x, y, z) = None, xp.unbind(consts.axes, 0)  # [3, 1]: broadcast against [B] rows
    else:
        o, x, y, z = start
    origins, z_axes = [], []
    for i, (d, a, ca, sa) in enumerate(consts.rows):
        c, s = cos[i], sin[i]
        x_new = xp.addcmul(x * c, y, s)
        y_rot = xp.addcmul(y * c, x, s, value=-1.0)
        o = _axpy([(1.0, o), (d, z), (a, x_new)], xp)
        x, y, z = x_new, _axpy([(ca, y_rot), (sa, z)], xp), _axpy([(ca, z), (-sa, y_rot)], xp)
        origins.append(o)
        z_axes.append(z)
    return origins, z_axes, (x, y, z)


def dh_tool_pose(
    origin: torch.Tensor, frame: tuple[torch.Tensor, ...], consts: DHCoords, xp: Any = TORCH
) -> tuple[torch.Tensor, torch.Tensor]:
    """The tool pose from frame n's ``origin`` and axes ``frame`` (as returned by
    :func:`dh_axes_coords`): ``pos [3, B]`` and ``rot [3, 3, B]`` with ``rot[k]`` the tool
    frame's k-th axis."""
    tp, tr = consts.tool_pos, consts.tool_rot
    pos = _axpy([(1.0, origin)] + [(tp[k], frame[k]) for k in range(3)], xp)
    rot = xp.stack([_axpy([(tr[k][j], frame[k]) for k in range(3)], xp) for j in range(3)], 0)
    return pos, rot


def dh_link_coords(q: torch.Tensor, consts: DHCoords) -> torch.Tensor:
    """:func:`dh_link_points` in coordinate-major layout, for large batches: ``q [B, n]``
    [rad] -> ``[n + 1, 3, B]`` [m], the origins of DH frames 1..n and the tool origin in
    frame 0 (point, coordinate, row), by :func:`dh_axes_coords` (6-7x the 4x4 chain at
    B ~ 30k; slower below B ~ 300, where :func:`dh_link_points` is the better kernel)."""
    B = q.shape[0]
    origins, _, frame = dh_axes_coords(q.T, consts)
    tip, _ = dh_tool_pose(origins[-1], frame, consts)
    return torch.stack([p.expand(3, B) for p in (*origins, tip)], 0)


def dh_fk_jacobian_coords(
    q: torch.Tensor, consts: DHCoords, xp: Any = TORCH
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`dh_fk_jacobian` in coordinate-major layout (batch last), for the IK loop.

    The frames come from :func:`dh_axes_coords` (~9x the 4x4 ``bmm`` chain at B = 1024,
    about as fast at B = 1).

    Args:
        q: ``[n, B]`` joint angles [rad].
        consts: :func:`dh_coords` in the dtype/device of ``q`` (of ``xp``).
        xp: the array backend of ``q`` and ``consts``.

    Returns:
        ``pos [3, B]`` [m]; ``rot [3, 3, B]`` with ``rot[k]`` the tool frame's k-th axis
        (column k of the rotation matrix); ``jac [n, 6, B]``: the geometric Jacobian with
        row j = joint j's ``[linear; angular]`` column, all in frame 0.
    """
    B = q.shape[1]
    origins, z_axes, frame = dh_axes_coords(q, consts, xp=xp)
    pos, rot = dh_tool_pose(origins[-1], frame, consts, xp)
    pos = xp.expand(pos, 3, B)
    # Joint j turns about z_{j-1} through o_{j-1} (frame 0: z_0 through the origin).
    zs = xp.stack([xp.expand(z, 3, B) for z in (consts.axes[2], *z_axes[:-1])], 0)  # [n, 3, B]
    o_prev = xp.stack([xp.full((3, B), 0.0, pos)] + [xp.expand(o, 3, B) for o in origins[:-1]], 0)
    lin = xp.cross(zs, xp.unsqueeze(pos, 0) - o_prev, 1)
    return pos, rot, xp.cat([lin, zs], 1)


def dh_lever_bounds(dh: Sequence[DHRow], tool_offset: float) -> torch.Tensor:
    """Upper bounds, valid for every q, on the distance from each link point to each joint axis.

    The link points are the origins of DH frames 1..n and the tool origin (as in
    :func:`dh_link_points`). Joint j turns about z_{j-1}; the point ``o_{j-1} + d_j z_{j-1}``
    lies on that axis, and from there the chain to frame k is
    ``a_j x_j + d_{j+1} z_j + a_{j+1} x_{j+1} + ... + a_k x_k``. Since x_i is orthogonal to
    z_i, each pair ``(a_i, d_{i+1})`` is bounded by ``hypot(a_i, d_{i+1})``, so by the
    triangle inequality the distance is at most
    ``sum_{i=j..k-1} hypot(a_i, d_{i+1}) + |a_k|`` (plus ``tool_offset`` for the tool point).
    Hence ``|d p / dt| <= sum_j bound[p, j] |qd_j|``.

    Args:
        dh: the n rows.
        tool_offset: distance from the origin of frame n to the tool origin [m].

    Returns:
        ``[n + 1, n]`` float64 [m]; 0 where joint j does not move point p (j > k).
    """
    n = len(dh)
    out = torch.zeros(n + 1, n, dtype=torch.float64)
    for p in range(n + 1):
        k = min(p, n - 1)  # 0-based row of the point's frame (the tool hangs on frame n)
        for j in range(k + 1):
            pairs = sum(math.hypot(dh[i].a, dh[i + 1].d) for i in range(j, k))
            out[p, j] = pairs + abs(dh[k].a) + (tool_offset if p == n else 0.0)
    return out


_LOG_INDICES: dict[torch.device, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}


def _log_indices(device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Flat indices of R_21, R_02, R_10 / R_12, R_20, R_01 / the diagonal, cached per device."""
    if device not in _LOG_INDICES:
        with torch.inference_mode(False):  # a cache: must serve autograd callers too
            _LOG_INDICES[device] = tuple(
                torch.tensor(i, device=device) for i in ([7, 2, 3], [5, 6, 1], [0, 4, 8])
            )
    return _LOG_INDICES[device]


def so3_log(rot: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``[..., 3, 3]`` -> rotation vectors ``[..., 3]`` (axis * angle, angle
    in [0, pi]).

    Accurate for small angles (``vee(R - R^T) / 2 * theta / sin theta``) and near pi,
    where the axis comes from the symmetric part ``(R + R^T)/2 - cos(theta) I = (1 - cos) a a^T``.
    """
    r9 = rot.reshape(*rot.shape[:-2], 9)
    plus, minus, diag = _log_indices(rot.device)
    vee = r9.index_select(-1, plus) - r9.index_select(-1, minus)
    cos = ((r9.index_select(-1, diag).sum(-1) - 1.0) * 0.5).clamp(-1.0, 1.0)
    sin = 0.5 * torch.linalg.vector_norm(vee, dim=-1)
    angle = torch.atan2(sin, cos)
    tiny = torch.finfo(rot.dtype).tiny
    # theta / (2 sin theta) -> 1/2 as theta -> 0 (atan2 keeps the ratio exact down to
    # subnormal sin); at sin = 0 exactly vee = 0 and the product is 0 as it should be.
    regular = vee * (angle / (2.0 * sin).clamp_min(tiny)).unsqueeze(-1)
    near = cos < -0.9
    if not bool(near.any()):  # the common case in IK: skip the near-pi branch
        return regular
    # Near pi: vee is ~0 and ill-conditioned; take the axis from the largest column of a a^T.
    sym = 0.5 * (rot + rot.transpose(-1, -2))
    diag = torch.diagonal(sym, dim1=-2, dim2=-1) - cos.unsqueeze(-1)  # (1 - cos) a_k^2
    k = diag.argmax(-1, keepdim=True)
    col = torch.gather(sym, -1, k.unsqueeze(-2).expand(*sym.shape[:-1], 1)).squeeze(-1)
    col = col - cos.unsqueeze(-1) * torch.nn.functional.one_hot(k.squeeze(-1), 3).to(rot.dtype)
    axis = col / col.norm(dim=-1, keepdim=True).clamp_min(tiny)
    sign = torch.where((axis * vee).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(rot.dtype)
    near_pi = (axis * sign) * angle.unsqueeze(-1)
    return torch.where(near.unsqueeze(-1), near_pi, regular)
