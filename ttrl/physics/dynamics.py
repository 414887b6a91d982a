"""Ball dynamics, written once (section II-B-1): the flight derivative of eq. (1) and the
bounce maps of eq. (2).

Every consumer calls these functions: :func:`ttrl.physics.predict` (its torch loop and its
CPU kernel in :mod:`ttrl.physics._fast`), :func:`ttrl.physics.solve_bvp`,
:func:`ttrl.physics.fit_parameters`, the agents' hit-point search (through ``predict``), the
torch simulator (``predict`` and its event instants) and the PyBullet world (the external
force it applies each step).

The ball state is its centre position and velocity, world frame, written component-wise
``(x, y, z, vx, vy, vz)``: the functions use operators only, so they take torch tensors
(any shape, device, autograd), numpy arrays and floats alike, and numba kernels compile
them (:func:`ttrl.numerics.kernel_source`). A spinning ball adds ``(wx, wy, wz)`` to the
state and its force terms here.

To add a force term (e.g. Magnus), edit :func:`force_acceleration` and, for the BVP's
Newton sensitivities, :func:`force_acceleration_tangent` and the bound
:func:`force_acceleration_bound` (``tests/physics/test_dynamics.py`` checks the tangent
against autograd and the bound against samples). Monkeypatching :func:`force_acceleration`
at run time sends every consumer down the reference path
(:func:`ttrl.numerics.use_fast`), so the change is seen everywhere.
"""

from __future__ import annotations

from typing import Any

import torch

from ttrl.numerics import kernel_source
from ttrl.physics.model import BallModel

# Floor of |v| [m/s] in the drag's derivative (its direction is undefined at rest).
_SPEED_FLOOR = 1e-30


@kernel_source
def force_acceleration(vx: Any, vy: Any, vz: Any, drag: Any) -> tuple[Any, Any, Any]:
    """The non-gravitational acceleration of eq. (1) [m/s^2]: air drag ``-C_d |v| v``.

    Args:
        vx, vy, vz: ball velocity components [m/s], world frame (broadcasting).
        drag: ``C_d`` [1/m].
    """
    k = drag * (vx * vx + vy * vy + vz * vz) ** 0.5
    return -k * vx, -k * vy, -k * vz


@kernel_source
def acceleration(vx: Any, vy: Any, vz: Any, gravity: Any, drag: Any) -> tuple[Any, Any, Any]:
    """Eq. (1): ``dv/dt = g + force_acceleration(v)`` with ``g = (0, 0, -gravity)`` [m/s^2]."""
    fx, fy, fz = force_acceleration(vx, vy, vz, drag)
    return fx, fy, fz - gravity


@kernel_source
def force_acceleration_tangent(
    vx: Any, vy: Any, vz: Any, sx: Any, sy: Any, sz: Any, drag: Any
) -> tuple[Any, Any, Any]:
    """``J s``: the derivative of :func:`force_acceleration` with respect to the velocity
    along ``s`` (``J = d a / d v``). For the drag, ``-C_d (|v| s + v (v . s) / |v|)``."""
    speed = (vx * vx + vy * vy + vz * vz) ** 0.5
    w = (-drag / (speed + _SPEED_FLOOR)) * (vx * sx + vy * sy + vz * sz)
    ns = -drag * speed
    return ns * sx + vx * w, ns * sy + vy * w, ns * sz + vz * w


@kernel_source
def force_acceleration_bound(speed: Any, drag: Any) -> Any:
    """An upper bound on ``|force_acceleration(v)|`` for ``|v| <= speed`` [m/s^2]:
    ``C_d speed^2`` for the drag."""
    return drag * speed * speed


@kernel_source
def table_bounce(vx: Any, vy: Any, vz: Any, kx: Any, ky: Any, kz: Any) -> tuple[Any, Any, Any]:
    """Eq. (2) for the table (``R = I``, ``v = 0``): ``b_o = diag(k_table) b_i``."""
    return kx * vx, ky * vy, kz * vz


def ball_acceleration(vel: torch.Tensor, model: BallModel, dim: int = -1) -> torch.Tensor:
    """Eq. (1) for velocity tensors whose ``dim`` holds (vx, vy, vz) [m/s^2], same layout."""
    vx, vy, vz = vel.unbind(dim)
    return torch.stack(acceleration(vx, vy, vz, model.gravity, model.drag), dim)


def acceleration_bound(speed: Any, model: BallModel) -> Any:
    """An upper bound on ``|acceleration(v)|`` for ``|v| <= speed`` [m/s^2]."""
    return model.gravity + force_acceleration_bound(speed, model.drag)


def racket_bounce_velocity(
    ball_vel: torch.Tensor,
    racket_vel: torch.Tensor,
    racket_rot: torch.Tensor,
    k: torch.Tensor,
) -> torch.Tensor:
    """Eq. (2) for the racket: ``b_o = (I - R K R^T) v + R K R^T b_i``, i.e. the velocity
    relative to the racket, in the racket frame, scaled by ``K = diag(k)``.

    ``ball_vel, racket_vel [B, 3]`` world frame [m/s], ``racket_rot [B, 3, 3]`` (racket ->
    world, normal = z axis), ``k [3]`` or ``[B, 3]``; no input checks (see
    :func:`ttrl.physics.racket_bounce`).
    """
    rel_local = torch.einsum("bji,bj->bi", racket_rot, ball_vel - racket_vel)  # R^T (b_i - v)
    return racket_vel + torch.einsum("bij,bj->bi", racket_rot, k * rel_local)
