"""Racket orientation parameterisation and the racket hitting state of eq. (3) (section III-B).

Facing angles
-------------
HitAction carries the racket orientation as world roll-pitch-yaw, whose bounds mean little
for a racket that must face the opponent (normal near world +x) and which is singular when
the blade's x axis is vertical. The agents therefore bound, learn and optimise the
orientation in *facing angles* ``(elevation, azimuth, spin)`` relative to a facing frame
``R_face`` (normal = world +x; by default the arm's home racket frame):

    R(e, a, s) = Rz(a) @ Ry(-e) @ R_face @ Rz(s),    normal = (cos a cos e, sin a cos e, sin e)

so ``e`` tilts the normal up, ``a`` turns it towards +y (joint 1 turns the racket exactly
like this), and ``s`` spins the blade about its own normal (which a racket with equal
tangential restitutions does not feel). ``facing_to_rpy`` converts to world rpy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from ttrl.frames import matrix_to_rpy, rpy_to_matrix

# R_face of the paper arm's home pose (conf/robot/paper_arm.yaml): normal +x, blade x axis
# = world +y, blade y axis = world +z.
DEFAULT_FACE_RPY = (math.pi / 2, 0.0, math.pi / 2)


def _rot_z(angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    z, o = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(*angle.shape, 3, 3)


def _rot_y(angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    z, o = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([c, z, s, z, o, z, -s, z, c], -1).reshape(*angle.shape, 3, 3)


def face_matrix(face_rpy: Sequence[float] | torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """R_face [3, 3] from its world rpy [rad], with ``like``'s dtype and device."""
    rpy = torch.as_tensor(face_rpy, dtype=torch.float64)
    if rpy.shape != (3,):
        raise ValueError(f"face_rpy must be 3 angles, got shape {list(rpy.shape)}")
    rot = rpy_to_matrix(rpy)
    if abs(float(rot[0, 2]) - 1.0) > 1e-6:
        raise ValueError("face_rpy must give a racket normal (z axis) along world +x")
    return rot.to(dtype=like.dtype, device=like.device)


def facing_rotation(angles: torch.Tensor, face: torch.Tensor) -> torch.Tensor:
    """Facing angles ``[..., 3]`` = (elevation, azimuth, spin) [rad] -> rotations ``[..., 3, 3]``.

    ``face`` is R_face [3, 3] (see the module docstring).
    """
    e, a, s = angles.unbind(-1)
    return _rot_z(a) @ _rot_y(-e) @ face @ _rot_z(s)


def rotation_to_rpy(rot: torch.Tensor) -> torch.Tensor:
    """Rotations ``[..., 3, 3]`` -> roll-pitch-yaw ``[..., 3]`` [rad], exact also at gimbal lock.

    ``ttrl.frames.matrix_to_rpy`` loses the rotation when pitch is exactly +-90 deg (atan2 of
    two exact zeros); there the roll is set to 0 and the yaw to ``atan2(-R01, R11)``, which
    gives the same matrix for both signs of the pitch.
    """
    rpy = matrix_to_rpy(rot)
    locked = rot[..., 2, 0].abs() > 1.0 - 1e-12
    if bool(locked.any()):
        yaw = torch.atan2(-rot[..., 0, 1], rot[..., 1, 1])
        fixed = torch.stack([torch.zeros_like(yaw), rpy[..., 1], yaw], -1)
        rpy = torch.where(locked.unsqueeze(-1), fixed, rpy)
    return rpy


def facing_to_rpy(angles: torch.Tensor, face: torch.Tensor) -> torch.Tensor:
    """Facing angles ``[..., 3]`` [rad] -> world roll-pitch-yaw ``[..., 3]`` [rad] (HitAction)."""
    return rotation_to_rpy(facing_rotation(angles, face))


def racket_normal(angles: torch.Tensor) -> torch.Tensor:
    """Racket normal ``[..., 3]`` (world) of facing angles ``[..., 3]`` (independent of spin)."""
    e, a, _ = angles.unbind(-1)
    return torch.stack([torch.cos(a) * torch.cos(e), torch.sin(a) * torch.cos(e), torch.sin(e)], -1)


@dataclass(frozen=True)
class RacketStateBounds:
    """Box bounds and regularisation of eq. (3), SI units and radians.

    Attributes:
        vel_low, vel_high: v_m, v_M, racket velocity bounds, world frame [m/s].
        angle_low, angle_high: phi_m, phi_M on the facing angles (elevation, azimuth, spin) [rad].
        vel_reg: weight of ``|v|^2`` added to eq. (3) [1]; eq. (3) alone has a line of
            minimisers when the tangential restitutions are 1 (the racket's tangential speed
            does not touch the ball), the weight picks the slowest racket among them.
        spin_reg: weight of ``s^2`` [s^2/m^2 per rad^2]; picks the blade spin of R_face among
            equally good orientations (spin is invisible to an isotropic racket).
    """

    vel_low: tuple[float, float, float]
    vel_high: tuple[float, float, float]
    angle_low: tuple[float, float, float]
    angle_high: tuple[float, float, float]
    vel_reg: float = 1e-4
    spin_reg: float = 1e-4

    def __post_init__(self) -> None:
        for lo_name, hi_name in (("vel_low", "vel_high"), ("angle_low", "angle_high")):
            lo, hi = getattr(self, lo_name), getattr(self, hi_name)
            if len(lo) != 3 or len(hi) != 3:
                raise ValueError(f"{lo_name} and {hi_name} must have 3 entries each")
            if not all(math.isfinite(x) for x in (*lo, *hi)) or any(
                a > b for a, b in zip(lo, hi, strict=True)
            ):
                raise ValueError(f"{lo_name} must be finite and <= {hi_name}, got {lo} / {hi}")
            object.__setattr__(self, lo_name, tuple(float(x) for x in lo))
            object.__setattr__(self, hi_name, tuple(float(x) for x in hi))
        for name in ("vel_reg", "spin_reg"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


def bounce_residual(
    x: torch.Tensor,
    ball_out: torch.Tensor,
    ball_in: torch.Tensor,
    k: torch.Tensor,
    face: torch.Tensor,
) -> torch.Tensor:
    """Residual of eq. (3), ``bdot_out - (I - K_r) v - K_r bdot_h`` [..., 3] [m/s].

    ``x [..., 6]`` = (v [m/s], facing angles [rad]); ``K_r = R K R^T``, ``K = diag(k)``.
    """
    v, ang = x[..., :3], x[..., 3:]
    rot = facing_rotation(ang, face)
    rel = torch.einsum("...ji,...j->...i", rot, ball_in - v)  # R^T (b_h - v)
    return ball_out - v - torch.einsum("...ij,...j->...i", rot, k * rel)


def _d_rot_z(angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    z = torch.zeros_like(angle)
    return torch.stack([-s, -c, z, c, -s, z, z, z, z], -1).reshape(*angle.shape, 3, 3)


def _d_rot_y(angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    z = torch.zeros_like(angle)
    return torch.stack([-s, z, c, z, z, z, -c, z, -s], -1).reshape(*angle.shape, 3, 3)


def _terms_and_jacobian(
    x: torch.Tensor,
    ball_out: torch.Tensor,
    ball_in: torch.Tensor,
    k: torch.Tensor,
    face: torch.Tensor,
    reg_sqrt: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Stacked residuals [N, 7] (eq. 3, then sqrt(vel_reg) v and sqrt(spin_reg) s) and their
    analytic Jacobian [N, 7, 6] (a hand-written Jacobian: ~20x faster than torch.func here)."""
    v, (e, a, s) = x[:, :3], x[:, 3:].unbind(-1)
    rz_a, ry_e, rz_s = _rot_z(a), _rot_y(-e), _rot_z(s)
    rot = rz_a @ ry_e @ face @ rz_s
    d_rot = torch.stack(
        [
            rz_a @ (-_d_rot_y(-e)) @ face @ rz_s,  # d/de
            _d_rot_z(a) @ ry_e @ face @ rz_s,  # d/da
            rz_a @ ry_e @ face @ _d_rot_z(s),  # d/ds
        ],
        1,
    )  # [N, 3, 3, 3]
    kmat = torch.diag_embed(k.expand_as(v))
    kr = rot @ kmat @ rot.transpose(-1, -2)  # K_r = R K R^T
    w = ball_in - v
    r = ball_out - v - (kr @ w.unsqueeze(-1)).squeeze(-1)
    eye = torch.eye(3, dtype=x.dtype, device=x.device)
    jv = kr - eye  # d r / d v
    dkr = d_rot @ kmat.unsqueeze(1) @ rot.transpose(-1, -2).unsqueeze(1)
    dkr = dkr + dkr.transpose(-1, -2)  # d(R K R^T) = dR K R^T + R K dR^T
    jang = -(dkr @ w[:, None, :, None]).squeeze(-1).transpose(1, 2)  # [N, 3, 3]
    n = x.shape[0]
    jac = x.new_zeros(n, 7, 6)
    jac[:, :3, :3] = jv
    jac[:, :3, 3:] = jang
    jac[:, 3:6, :3] = torch.diag_embed(reg_sqrt[:3].expand(n, 3))
    jac[:, 6, 5] = reg_sqrt[3]
    terms = torch.cat([r, reg_sqrt[:3] * v, reg_sqrt[3:] * x[:, 5:6]], -1)
    return terms, jac


def initial_guess(ball_out: torch.Tensor, ball_in: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """Closed-form solution of eq. (3) for ``k = (1, 1, k_n)`` (frictionless racket) [..., 6].

    The ball's velocity change is along the normal n,
    ``bdot_out - bdot_h = (1 - k_n) n n.(v - bdot_h)``, so n is the change's direction (turned
    to face +x) and the slowest racket moves along n.
    """
    delta = ball_out - ball_in
    size = delta.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    n = delta / size
    n = torch.where(n[..., :1] < 0, -n, n)
    kn = k[..., 2:3]
    speed_n = (n * ball_in).sum(-1, keepdim=True) + (n * delta).sum(-1, keepdim=True) / (1 - kn)
    v = n * speed_n
    elev = torch.asin(n[..., 2].clamp(-1.0, 1.0))
    azim = torch.atan2(n[..., 1], n[..., 0])
    return torch.cat([v, torch.stack([elev, azim, torch.zeros_like(elev)], -1)], -1)


def solve_racket_state(
    ball_out: torch.Tensor,
    ball_in: torch.Tensor,
    k_racket: Sequence[float] | torch.Tensor,
    bounds: RacketStateBounds,
    face_rpy: Sequence[float] | torch.Tensor = DEFAULT_FACE_RPY,
    *,
    max_iter: int = 30,
    tol: float = 1e-10,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Racket velocity and orientation of eq. (3) for a batch of hits.

    ``argmin_{v, phi} |bdot_out - (I - K_r) v - K_r bdot_h|^2 + vel_reg |v|^2 + spin_reg s^2``
    with ``K_r = R(phi) K R(phi)^T`` and the box bounds of ``bounds``; phi are facing
    angles (module docstring). Batched projected Levenberg-Marquardt in torch: the step is
    solved over the free variables (those not held at a bound by the gradient), projected
    on the box and accepted when it lowers the cost; per-row damping. Started from the
    closed-form frictionless solution (:func:`initial_guess`) clamped into the box.
    Our own solver rather than scipy because it runs batched, on the env's device, inside
    the policy; it is checked against ``scipy.optimize.minimize`` in the tests.

    Args:
        ball_out: ``[N, 3]`` wanted ball velocity after the hit bdot_out (from phi_bvp) [m/s].
        ball_in: ``[N, 3]`` ball velocity before the hit bdot_h [m/s].
        k_racket: diag(K_r) (tangential x, tangential y, normal z), e.g. ``BallModel.k_racket``.
        bounds: box bounds and regularisation weights.
        face_rpy: world rpy of R_face [rad].
        max_iter: LM iterations at most.
        tol: a row stops when its cost decreases by less than ``tol`` (relative) in a step.

    Returns:
        ``(vel [N, 3] m/s world, angles [N, 3] facing angles rad, residual [N] m/s)``, where
        residual is ``|eq. (3) residual|`` at the solution. Rows with non-finite inputs get
        the box centre and residual ``inf``. Dtype/device of ``ball_out``.
    """
    for name, x in (("ball_out", ball_out), ("ball_in", ball_in)):
        if (
            not isinstance(x, torch.Tensor)
            or not x.is_floating_point()
            or x.ndim != 2
            or x.shape[-1] != 3
        ):
            raise ValueError(f"{name} must be a floating-point tensor [N, 3]")
    if ball_in.shape != ball_out.shape:
        raise ValueError(f"ball_in must have the shape of ball_out {list(ball_out.shape)}")
    if not isinstance(bounds, RacketStateBounds):
        raise ValueError(f"bounds must be RacketStateBounds, got {type(bounds).__name__}")
    if not (isinstance(max_iter, int) and max_iter >= 0):
        raise ValueError(f"max_iter must be an int >= 0, got {max_iter!r}")
    dtype, dev = ball_out.dtype, ball_out.device
    k = torch.as_tensor(k_racket, dtype=dtype, device=dev)
    if k.shape != (3,) or not bool(torch.isfinite(k).all()) or float(k[2]) >= 1:
        raise ValueError(f"k_racket must be 3 finite numbers with k_z < 1, got {k_racket!r}")
    face = face_matrix(face_rpy, ball_out)
    lo = torch.tensor((*bounds.vel_low, *bounds.angle_low), dtype=dtype, device=dev)
    hi = torch.tensor((*bounds.vel_high, *bounds.angle_high), dtype=dtype, device=dev)
    reg_sqrt = torch.tensor(
        [bounds.vel_reg] * 3 + [bounds.spin_reg], dtype=dtype, device=dev
    ).sqrt()

    finite = torch.isfinite(ball_out).all(-1) & torch.isfinite(ball_in).all(-1)
    b_out = torch.where(finite.unsqueeze(-1), ball_out, torch.zeros_like(ball_out))
    b_in = torch.where(finite.unsqueeze(-1), ball_in, torch.zeros_like(ball_in))

    x = torch.minimum(torch.maximum(initial_guess(b_out, b_in, k), lo), hi)
    r, jac = _terms_and_jacobian(x, b_out, b_in, k, face, reg_sqrt)
    cost = 0.5 * (r * r).sum(-1)
    mu = torch.full_like(cost, 1e-3)
    active = torch.ones_like(cost, dtype=torch.bool)
    eye = torch.eye(6, dtype=dtype, device=dev)
    for _ in range(max_iter):
        if not bool(active.any()):
            break
        grad = torch.einsum("nri,nr->ni", jac, r)
        at_lo = (x <= lo) & (grad > 0)
        at_hi = (x >= hi) & (grad < 0)
        free = (~(at_lo | at_hi)).to(dtype)  # [N, 6]
        jtj = jac.transpose(-1, -2) @ jac
        mask = free.unsqueeze(-1) * free.unsqueeze(-2)
        h = jtj * mask + torch.diag_embed(1.0 - free)  # frozen variables: identity rows
        h = h + mu[:, None, None] * (
            torch.diagonal(jtj, dim1=-2, dim2=-1).clamp_min(1e-9)[:, None, :] * eye
        )
        step = -torch.linalg.solve(h, (grad * free).unsqueeze(-1)).squeeze(-1) * free
        x_new = torch.minimum(torch.maximum(x + step, lo), hi)
        r_new, jac_new = _terms_and_jacobian(x_new, b_out, b_in, k, face, reg_sqrt)
        cost_new = 0.5 * (r_new * r_new).sum(-1)
        better = (cost_new < cost) & active
        gain = (cost - cost_new) / cost.clamp_min(1e-30)
        x = torch.where(better.unsqueeze(-1), x_new, x)
        r = torch.where(better.unsqueeze(-1), r_new, r)
        jac = torch.where(better[:, None, None], jac_new, jac)
        mu = torch.where(better, (mu * 0.3).clamp_min(1e-9), mu * 10.0)
        converged = (better & (gain < tol)) | (cost < 1e-24) | (mu > 1e10)
        cost = torch.where(better, cost_new, cost)
        active = active & ~converged
    residual = bounce_residual(x, b_out, b_in, k, face).norm(dim=-1)
    centre = 0.5 * (lo + hi)
    x = torch.where(finite.unsqueeze(-1), x, centre.expand_as(x))
    residual = torch.where(finite, residual, torch.full_like(residual, float("inf")))
    return x[:, :3], x[:, 3:], residual
