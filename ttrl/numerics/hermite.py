"""Cubic Hermite interpolation, written once (ball flight dense output, the simulators'
between-sample ball states, joint waypoint streams).

A cubic through values ``x0, x1`` and time derivatives ``d0, d1`` at the ends of an interval
of length ``h``, at fraction ``s`` in [0, 1], from the basis weights ``w`` at ``s`` (computed
once for all components and samples of a step). Operators only: the functions take torch
tensors, numpy arrays or floats (broadcasting), and numba kernels call them too.
"""

from __future__ import annotations

from typing import Any

from ttrl.numerics.dispatch import kernel_source


@kernel_source
def hermite_weights(s: Any) -> tuple[Any, Any, Any, Any]:
    """Cubic Hermite basis ``(h00, h01, h10, h11)`` at fraction ``s``."""
    s2 = s * s
    s3 = s2 * s
    return 2.0 * s3 - 3.0 * s2 + 1.0, 3.0 * s2 - 2.0 * s3, s3 - 2.0 * s2 + s, s3 - s2


@kernel_source
def hermite_rate_weights(s: Any) -> tuple[Any, Any, Any, Any]:
    """``d/ds`` of :func:`hermite_weights` at ``s``."""
    s2 = s * s
    return 6.0 * s2 - 6.0 * s, 6.0 * s - 6.0 * s2, 3.0 * s2 - 4.0 * s + 1.0, 3.0 * s2 - 2.0 * s


@kernel_source
def hermite(x0: Any, d0: Any, x1: Any, d1: Any, h: Any, w: tuple[Any, Any, Any, Any]) -> Any:
    """The interpolant ``x(s h)`` over a step ``h``, ``w = hermite_weights(s)``."""
    return w[0] * x0 + w[1] * x1 + h * (w[2] * d0 + w[3] * d1)


@kernel_source
def hermite_rate(x0: Any, d0: Any, x1: Any, d1: Any, h: Any, w: tuple[Any, Any, Any, Any]) -> Any:
    """The interpolant's time derivative ``x'(s h)``, ``w = hermite_rate_weights(s)``."""
    return (w[0] * x0 + w[1] * x1) / h + (w[2] * d0 + w[3] * d1)


@kernel_source
def hermite_coefficients(x0: Any, d0: Any, x1: Any, d1: Any, h: Any) -> tuple[Any, Any, Any, Any]:
    """The interpolant in powers of local time ``t`` in [0, h] [s]: ``(c0, c1, c2, c3)`` with
    ``x(t) = c0 + c1 t + c2 t^2 + c3 t^3``."""
    dx = x1 - x0
    c2 = (3.0 * dx / h - 2.0 * d0 - d1) / h
    c3 = (-2.0 * dx / h + d0 + d1) / (h * h)
    return x0, d0, c2, c3
