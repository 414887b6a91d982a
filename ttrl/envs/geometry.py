"""Geometry shared by the simulators: the racket disc, flight events."""

from __future__ import annotations

import math

import torch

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
