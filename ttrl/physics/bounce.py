"""Racket bounce, eq. (2) with the racket's pose and velocity: input checks around
:func:`ttrl.physics.dynamics.racket_bounce_velocity`."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ttrl.physics._checks import check_batch, check_like, check_tensor
from ttrl.physics.dynamics import racket_bounce_velocity

# Tolerance on ||R^T R - I|| (max entry): loose enough for float32 compositions.
_ORTHO_TOL = 1e-3


def racket_bounce(
    ball_vel: torch.Tensor,
    racket_vel: torch.Tensor,
    racket_rot: torch.Tensor,
    k: Sequence[float] | torch.Tensor,
) -> torch.Tensor:
    """Ball velocity after a racket hit, eq. (2): ``b_o = (I - R K R^T) v + R K R^T b_i``.

    Equivalently the velocity relative to the racket, written in the racket frame, is
    scaled by ``K = diag(k)``: ``b_o - v = R K R^T (b_i - v)``.

    Args:
        ball_vel: ball velocity before the hit ``b_i`` [B, 3] [m/s], world frame.
        racket_vel: racket linear velocity ``v`` [B, 3] [m/s], world frame.
        racket_rot: racket orientation ``R`` [B, 3, 3] (racket frame -> world; the racket
            normal is its z axis).
        k: diag(K) (tangential x, tangential y, normal z; normal entry negative), a
            sequence of 3, a tensor [3] or a per-row tensor [B, 3]; e.g. ``BallModel.k_racket``.

    Returns:
        ``b_o`` [B, 3] [m/s], world frame, dtype/device of ``ball_vel``.

    Raises:
        ValueError: naming the argument, for wrong shapes/dtypes, NaN/inf, or a
            ``racket_rot`` that is not a rotation (orthonormal to 1e-3, det > 0).
    """
    ball_vel = check_tensor("ball_vel", ball_vel, (None, 3))
    racket_vel = check_tensor("racket_vel", racket_vel, (None, 3))
    racket_rot = check_tensor("racket_rot", racket_rot, (None, 3, 3))
    names = ("ball_vel", "racket_vel", "racket_rot")
    check_like(names, (ball_vel, racket_vel, racket_rot))
    b = check_batch(names, (ball_vel, racket_vel, racket_rot))
    eye = torch.eye(3, dtype=racket_rot.dtype, device=racket_rot.device)
    ortho = (racket_rot.transpose(-1, -2) @ racket_rot - eye).abs().amax(dim=(-1, -2))
    if b and bool((ortho > _ORTHO_TOL).any()):
        raise ValueError("racket_rot: not a rotation matrix (R^T R != I)")
    if b and bool((torch.linalg.det(racket_rot) <= 0).any()):
        raise ValueError("racket_rot: not a rotation matrix (det R <= 0, a reflection)")
    if not isinstance(k, torch.Tensor):
        try:
            k = torch.as_tensor([float(x) for x in k], dtype=ball_vel.dtype)
        except (TypeError, ValueError) as err:
            raise ValueError(f"k: expected 3 numbers or a tensor, got {k!r}") from err
    k = check_tensor("k", k.to(dtype=ball_vel.dtype, device=ball_vel.device))
    if k.shape not in ((3,), (b, 3)):
        raise ValueError(f"k: expected shape [3] or [{b}, 3], got {list(k.shape)}")
    return racket_bounce_velocity(ball_vel, racket_vel, racket_rot, k)
