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
them (:func:`ttrl.numerics.kernel_source`). A spinning ball adds its angular velocity
``(wx, wy, wz)`` [rad/s] to the state: the Magnus term :func:`magnus_acceleration` (in
:func:`spin_acceleration`), the spin decay :func:`spin_rate` and the friction contact of
:func:`contact_bounce` (table and racket). With zero spin and ``lift = 0`` they reduce to
eq. (1) and eq. (2) (``tests/physics/test_spin.py``).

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


@kernel_source
def magnus_acceleration(
    vx: Any, vy: Any, vz: Any, wx: Any, wy: Any, wz: Any, lift: Any
) -> tuple[Any, Any, Any]:
    """The Magnus acceleration ``lift * (w x v)`` [m/s^2], the form of the table-tennis
    models (e.g. Nakashima et al. 2010, Tebbe et al.'s ``K_M / m``).

    Args:
        vx, vy, vz: ball velocity [m/s]; wx, wy, wz: spin (angular velocity) [rad/s].
        lift: ``K_M / m`` [1/rad]: 0 is the paper's spinless model.
    """
    return lift * (wy * vz - wz * vy), lift * (wz * vx - wx * vz), lift * (wx * vy - wy * vx)


@kernel_source
def spin_acceleration(
    vx: Any, vy: Any, vz: Any, wx: Any, wy: Any, wz: Any, gravity: Any, drag: Any, lift: Any
) -> tuple[Any, Any, Any]:
    """Eq. (1) with spin: :func:`acceleration` plus :func:`magnus_acceleration` [m/s^2]."""
    ax, ay, az = acceleration(vx, vy, vz, gravity, drag)
    mx, my, mz = magnus_acceleration(vx, vy, vz, wx, wy, wz, lift)
    return ax + mx, ay + my, az + mz


@kernel_source
def spin_rate(wx: Any, wy: Any, wz: Any, decay: Any) -> tuple[Any, Any, Any]:
    """``dw/dt = -decay * w`` [rad/s^2]: exponential spin decay in flight (``decay`` [1/s];
    0 keeps the spin, which is what flights of under a second show within their noise)."""
    return -decay * wx, -decay * wy, -decay * wz


@kernel_source
def contact_bounce(
    vx: Any,
    vy: Any,
    vz: Any,
    wx: Any,
    wy: Any,
    wz: Any,
    kx: Any,
    ky: Any,
    kz: Any,
    friction_inv: Any,
    radius: Any,
    inertia: Any,
) -> tuple[Any, Any, Any, Any, Any, Any]:
    """Eq. (2) with spin: a friction contact on the plane ``z = 0`` below the ball (the
    surface's frame, the ball above it moving down, ``vz < 0``, surface at rest).

    The contact point's slip ``u = (vx - r wy, vy + r wx)`` gets the tangential impulse
    (per unit mass) ``j = -(1 - k_t) u`` per axis, capped in norm by Coulomb's
    ``mu (1 - k_z) |vz|`` (``1 - k_z`` is ``1 + e``: the normal impulse; ``friction_inv =
    1 / mu``, 0 for no cap, so that a grazing contact gets no friction); the
    normal velocity is ``k_z vz`` and the impulse turns the spin by ``(r_c x j) / (I / m)``
    with ``r_c = (0, 0, -r)``, ``I = inertia m r^2`` (2/3, a hollow shell). With
    ``k_t = 1 - 1 / (1 + 1 / inertia)`` (0.6) the uncapped case leaves the ball rolling and
    the capped one sliding: the rolling/sliding model of Nakashima et al. (2010). Without
    spin and with no cap (``friction_inv = 0``) it is ``diag(k) v``: eq. (2).

    Returns:
        ``(vx, vy, vz, wx, wy, wz)`` after the contact.
    """
    ux = vx - radius * wy
    uy = vy + radius * wx
    jx = (kx - 1.0) * ux
    jy = (ky - 1.0) * uy
    ratio = (jx * jx + jy * jy) ** 0.5 * friction_inv / ((1.0 - kz) * abs(vz) + _SPEED_FLOOR)
    # 1 / max(1, ratio) with operators only (torch, numpy, floats, numba alike).
    scale = 1.0 / (0.5 * (1.0 + ratio + abs(ratio - 1.0)))
    jx = scale * jx
    jy = scale * jy
    turn = 1.0 / (inertia * radius)
    return vx + jx, vy + jy, kz * vz, wx + turn * jy, wy - turn * jx, wz


def ball_acceleration(
    vel: torch.Tensor, model: BallModel, dim: int = -1, spin: torch.Tensor | None = None
) -> torch.Tensor:
    """Eq. (1) for velocity tensors whose ``dim`` holds (vx, vy, vz) [m/s^2], same layout;
    with ``spin`` (same layout, [rad/s]) :func:`spin_acceleration` (the Magnus term added)."""
    vx, vy, vz = vel.unbind(dim)
    if spin is None:
        return torch.stack(acceleration(vx, vy, vz, model.gravity, model.drag), dim)
    wx, wy, wz = spin.unbind(dim)
    acc = spin_acceleration(vx, vy, vz, wx, wy, wz, model.gravity, model.drag, model.lift)
    return torch.stack(acc, dim)


def acceleration_bound(speed: Any, model: BallModel, spin: Any = 0.0) -> Any:
    """An upper bound on ``|acceleration(v)|`` for ``|v| <= speed`` [m/s^2]; with ``spin``
    (a bound on ``|w|`` [rad/s]) the Magnus term's ``lift |w| |v|`` is added."""
    bound = model.gravity + force_acceleration_bound(speed, model.drag)
    if model.lift == 0.0:
        return bound
    return bound + model.lift * spin * speed


def table_bounce_state(
    vx: Any, vy: Any, vz: Any, wx: Any, wy: Any, wz: Any, model: BallModel
) -> tuple[Any, Any, Any, Any, Any, Any]:
    """The table bounce of a spinning ball's state ``(v, w)``: :func:`contact_bounce` when
    the model is spin-aware (``lift > 0``), else eq. (2) with the spin kept (the paper's
    spinless model: a spin is carried but acts nowhere). The one rule of both simulators and
    :func:`ttrl.physics.predict` (operators only: tensors, arrays and floats)."""
    kx, ky, kz = model.k_table
    if not model.spinning:
        return (*table_bounce(vx, vy, vz, kx, ky, kz), wx, wy, wz)
    return contact_bounce(
        vx, vy, vz, wx, wy, wz, kx, ky, kz, model.friction_inv(), model.radius, model.inertia
    )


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


def racket_bounce_spin(
    ball_vel: torch.Tensor,
    ball_spin: torch.Tensor,
    racket_vel: torch.Tensor,
    racket_rot: torch.Tensor,
    k: torch.Tensor,
    friction_inv: float,
    radius: float,
    inertia: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. (2) for the racket with spin: :func:`contact_bounce` in the racket frame, on the
    velocity relative to the racket (the racket's angular velocity is neglected, as in
    eq. 2). A ball meeting the racket's back face (relative normal velocity > 0) is
    mirrored through the face plane first, so the contact lies below it.

    ``ball_vel, ball_spin, racket_vel [B, 3]`` world frame, ``racket_rot [B, 3, 3]``, ``k
    [3]`` or ``[B, 3]``. Returns ``(vel, spin) [B, 3]``; with zero spin (or ``k_t = 1``, no
    friction) the velocity is :func:`racket_bounce_velocity`'s.
    """
    rel = torch.einsum("bji,bj->bi", racket_rot, ball_vel - racket_vel)
    w = torch.einsum("bji,bj->bi", racket_rot, ball_spin)
    # Mirror z -> -z: velocity (vx, vy, -vz), spin (an axial vector) (-wx, -wy, wz).
    s = torch.where(rel[:, 2:3] > 0, -1.0, 1.0).to(rel.dtype)
    k = k.expand_as(rel)
    out = contact_bounce(
        rel[:, 0], rel[:, 1], s[:, 0] * rel[:, 2], s[:, 0] * w[:, 0], s[:, 0] * w[:, 1], w[:, 2],
        k[:, 0], k[:, 1], k[:, 2], friction_inv, radius, inertia,
    )  # fmt: skip
    rel_o = torch.stack((out[0], out[1], s[:, 0] * out[2]), -1)
    w_o = torch.stack((s[:, 0] * out[3], s[:, 0] * out[4], out[5]), -1)
    vel = racket_vel + torch.einsum("bij,bj->bi", racket_rot, rel_o)
    return vel, torch.einsum("bij,bj->bi", racket_rot, w_o)
