"""Standard Denavit-Hartenberg rows and a batched torch kernel for FK + Jacobian.

Standard DH (Table II of the paper): the transform from frame i-1 to frame i is
``T_i = Rz(q_i + theta_offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``; joint i rotates
about z_{i-1}. Frame 0 (the arm's base frame) has z along joint 1's axis.

:func:`dh_fk_jacobian` is the inverse-kinematics workhorse: it returns the tool
pose and the geometric Jacobian from one pass of about 25 torch ops, 3-5x less
per-call overhead than pytorch-kinematics' generic tree traversal at B = 1. The
public ``Arm.fk``/``Arm.jacobian`` use pytorch-kinematics; the tests check that
the two agree to 1e-12.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch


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
        """A row from the paper's units: ``d`` [m], ``theta_offset`` [deg], ``a`` [m], ``alpha`` [deg]."""
        return cls(float(d), math.radians(theta_offset_deg), float(a), math.radians(alpha_deg))

    def __post_init__(self) -> None:
        for name in ("d", "theta_offset", "a", "alpha"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"DHRow.{name} must be finite, got {getattr(self, name)}")


def dh_params(
    dh: Sequence[DHRow], dtype: torch.dtype, device: torch.device | str
) -> torch.Tensor:
    """``[n, 6]`` tensor of per-row constants ``(d, theta_offset, a, cos alpha, sin alpha, 0)``."""
    rows = [
        (r.d, r.theta_offset, r.a, math.cos(r.alpha), math.sin(r.alpha), 0.0) for r in dh
    ]
    return torch.tensor(rows, dtype=dtype, device=device)


def dh_fk_jacobian(
    q: torch.Tensor, params: torch.Tensor, tool: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Tool pose and geometric Jacobian of a standard-DH serial arm, batched.

    Args:
        q: ``[B, n]`` joint angles [rad].
        params: ``[n, 6]`` from :func:`dh_params` (same dtype/device as ``q``).
        tool: ``[4, 4]`` fixed transform from DH frame n to the tool frame.

    Returns:
        ``pos [B, 3]`` [m] and ``rot [B, 3, 3]`` of the tool frame in frame 0, and
        ``jac [B, 6, n]``: geometric Jacobian in frame 0 at the tool origin, linear rows first.
    """
    B, n = q.shape
    theta = q + params[:, 1]
    c, s = torch.cos(theta), torch.sin(theta)
    d, a, ca, sa = params[:, 0], params[:, 2], params[:, 3], params[:, 4]
    zero = torch.zeros_like(c)
    one = torch.ones_like(c)
    sa_b, ca_b, d_b = sa.expand_as(c), ca.expand_as(c), d.expand_as(c)
    # T_i = Rz(theta) Tz(d) Tx(a) Rx(alpha), rows of the 4x4 matrix.
    T = torch.stack(
        [
            c, -s * ca, s * sa, a * c,
            s, c * ca, -c * sa, a * s,
            zero, sa_b, ca_b, d_b,
            zero, zero, zero, one,
        ],
        -1,
    ).view(B, n, 4, 4)
    frames = [T[:, 0]]
    for i in range(1, n):
        frames.append(frames[-1] @ T[:, i])
    end = frames[-1] @ tool
    # Joint i turns about z_{i-1} through o_{i-1}: frames 0 .. n-1 (frame 0 is identity).
    eye = torch.eye(4, dtype=q.dtype, device=q.device).expand(B, 4, 4)
    prev = torch.stack([eye, *frames[:-1]], 1)  # [B, n, 4, 4]
    z = prev[..., :3, 2]
    p_end = end[:, :3, 3]
    jv = torch.linalg.cross(z, p_end.unsqueeze(1) - prev[..., :3, 3], dim=-1)
    jac = torch.cat([jv, z], -1).transpose(1, 2)
    return p_end, end[:, :3, :3], jac


def so3_log(rot: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``[..., 3, 3]`` -> rotation vectors ``[..., 3]`` (axis * angle, angle in [0, pi]).

    Accurate for small angles (``vee(R - R^T) / 2 * theta / sin theta``) and near pi,
    where the axis comes from the symmetric part ``(R + R^T)/2 - cos(theta) I = (1 - cos) a a^T``.
    """
    r = rot
    vee = torch.stack(
        [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1
    )
    tr = r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2]
    cos = ((tr - 1.0) * 0.5).clamp(-1.0, 1.0)
    sin = 0.5 * vee.norm(dim=-1)
    angle = torch.atan2(sin, cos)
    tiny = torch.finfo(r.dtype).tiny
    # theta / (2 sin theta) -> 1/2 as theta -> 0.
    factor = torch.where(sin > 1e-12, angle / (2.0 * sin.clamp_min(tiny)), torch.full_like(sin, 0.5))
    regular = vee * factor.unsqueeze(-1)
    if not bool((cos < -0.9).any()):  # the common case in IK: skip the near-pi branch
        return regular
    # Near pi: vee is ~0 and ill-conditioned; take the axis from the largest column of a a^T.
    sym = 0.5 * (r + r.transpose(-1, -2))
    diag = torch.diagonal(sym, dim1=-2, dim2=-1) - cos.unsqueeze(-1)  # (1 - cos) a_k^2
    k = diag.argmax(-1, keepdim=True)
    col = torch.gather(sym, -1, k.unsqueeze(-2).expand(*sym.shape[:-1], 1)).squeeze(-1)
    col = col - cos.unsqueeze(-1) * torch.nn.functional.one_hot(k.squeeze(-1), 3).to(r.dtype)
    axis = col / col.norm(dim=-1, keepdim=True).clamp_min(tiny)
    sign = torch.where((axis * vee).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(r.dtype)
    near_pi = (axis * sign) * angle.unsqueeze(-1)
    return torch.where((cos < -0.9).unsqueeze(-1), near_pi, regular)
