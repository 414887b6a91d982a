"""Standard Denavit-Hartenberg rows, the arm's travel bound and the rotation log.

Standard DH (Table II of the paper): the transform from frame i-1 to frame i is
``T_i = Rz(q_i + theta_offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``; joint i rotates
about z_{i-1} through o_{i-1}. Frame 0 (the arm's base frame) has z along joint 1.
FK and Jacobian: :class:`ttrl.kinematics.Arm` (pytorch-kinematics, and the fast kernel of
:mod:`ttrl.kinematics._fast`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch


def positive(value: Any, field: str) -> float:
    """``value`` as a float if it is a finite number > 0 (not a bool), else ``ValueError``
    naming ``field``: the check of the arm's sizes and the IK's tolerances."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{field} must be a positive number, got {value!r}")
    if value <= 0:
        raise ValueError(f"{field} must be a positive number, got {value!r}")
    return float(value)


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


def row_tail(row: DHRow) -> torch.Tensor:
    """``Tz(d) Tx(a) Rx(alpha)`` of one row (what follows the joint rotation), ``[4, 4]``,
    float64."""
    c, s = math.cos(row.alpha), math.sin(row.alpha)
    return torch.tensor(
        [[1.0, 0.0, 0.0, row.a], [0.0, c, -s, 0.0], [0.0, s, c, row.d], [0.0, 0.0, 0.0, 1.0]],
        dtype=torch.float64,
    )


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
