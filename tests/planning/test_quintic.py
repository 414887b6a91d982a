"""Quintic phases (eq. 6) and their exact extrema against dense evaluation."""

from __future__ import annotations

import numpy as np
import torch

from ttrl.planning.quintic import (
    abs_max_on_unit_interval,
    polyder,
    polyval,
    quintic_coefficients,
    range_on_unit_interval,
)


def _rand(B: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(B, 6, generator=g, dtype=torch.float64) for _ in range(6)], (
        0.1 + torch.rand(B, 1, generator=g, dtype=torch.float64)
    )


def test_boundary_conditions_in_physical_time() -> None:
    (q0, v0, a0, q1, v1, a1), T = _rand(500, 0)
    c = quintic_coefficients(q0, v0, a0, q1, v1, a1, T)
    # Independent check: numpy's polynomial class in physical time t = eta * T.
    for i in range(0, 500, 37):
        for j in range(6):
            Ti = float(T[i, 0])
            p = np.polynomial.Polynomial(c[i, j].numpy() / Ti ** np.arange(6))
            dp, ddp = p.deriv(), p.deriv(2)
            np.testing.assert_allclose(
                [p(0), dp(0), ddp(0), p(Ti), dp(Ti), ddp(Ti)],
                [q0[i, j], v0[i, j], a0[i, j], q1[i, j], v1[i, j], a1[i, j]],
                atol=1e-9,
                rtol=1e-9,
            )


def test_exact_extrema_bound_dense_grid() -> None:
    (q0, v0, a0, q1, v1, a1), T = _rand(200, 1)
    c = quintic_coefficients(q0, v0, a0, q1, v1, a1, T)
    dc = polyder(c)
    eta = torch.linspace(0, 1, 20001, dtype=torch.float64)
    dense_v = polyval(dc.unsqueeze(-2), eta).abs().amax(-1)
    exact_v = abs_max_on_unit_interval(dc)
    # The exact maximum is never below any sample, and a fine grid gets close to it.
    assert bool((exact_v >= dense_v - 1e-12).all())
    assert float((exact_v - dense_v).max()) < 1e-6 * float(exact_v.max())
    lo, hi = range_on_unit_interval(c)
    dense_q = polyval(c.unsqueeze(-2), eta)
    assert bool((lo <= dense_q.amin(-1) + 1e-12).all())
    assert bool((hi >= dense_q.amax(-1) - 1e-12).all())
    assert float((dense_q.amin(-1) - lo).max()) < 1e-7


def test_degenerate_polynomials() -> None:
    # Lower-degree polynomials (vanishing leading terms) still give exact extrema.
    c = torch.tensor(
        [[0.0, 1.0, -1.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0, 0.0, 0.0]], dtype=torch.float64
    )
    lo, hi = range_on_unit_interval(c)
    torch.testing.assert_close(hi, torch.tensor([0.25, 2.0], dtype=torch.float64))
    torch.testing.assert_close(lo, torch.tensor([0.0, 2.0], dtype=torch.float64))


def test_rest_start_extrema_against_numpy_roots() -> None:
    """Closed-form extrema of both Table I phases equal the values at numpy's roots."""
    from ttrl.planning.quintic import rest_start_extrema

    g = torch.Generator().manual_seed(4)
    h = 2.0 * torch.randn(300, generator=g, dtype=torch.float64)
    v = 3.0 * torch.randn(300, generator=g, dtype=torch.float64)
    h[:10] = 0.0  # pure velocity
    v[10:20] = 0.0  # rest to rest
    v[20:30] = 2.5 * h[20:30]  # c3 = 10 h - 4 v = 0: a root of every quadratic at 0
    v[30:40] = 2.0 * h[30:40]  # c5 = 6 h - 3 v = 0: the quadratics become linear
    zero = torch.zeros_like(h)
    one = torch.ones_like(h)
    fwd = quintic_coefficients(zero, zero, zero, h, v, zero, one)  # rest -> (h, v)
    bwd = quintic_coefficients(h, v, zero, zero, zero, zero, one)  # (h, v) -> rest
    P = np.polynomial.Polynomial
    # The planner's call: one travel per joint against both phases' velocities, broadcast.
    both = rest_start_extrema(
        h.view(30, 1, 10), torch.stack([v, -v]).view(2, 30, 10).transpose(0, 1)
    )
    for c, sign in ((fwd, 1.0), (bwd, -1.0)):
        speed, lo, hi, acc = rest_start_extrema(h, sign * v)
        k = 0 if sign > 0 else 1
        for x, y in zip(both, (speed, lo, hi, acc), strict=True):
            assert x.shape == (30, 2, 10)
            torch.testing.assert_close(x[:, k].reshape(-1), y, rtol=0, atol=0)
        for i in range(300):
            p = P(c[i].numpy())
            refs = []
            for f in (p.deriv(), p, p.deriv(2)):
                crit = [
                    r.real for r in f.deriv().roots() if abs(r.imag) < 1e-7 and 0 <= r.real <= 1
                ]
                refs.append(f(np.array([0.0, 1.0, *crit])))
            # min/max of F are relative to the rest position (0 here for both phases).
            np.testing.assert_allclose(
                float(speed[i]), np.abs(refs[0]).max(), rtol=1e-9, atol=1e-12
            )
            np.testing.assert_allclose(float(lo[i]), refs[1].min(), rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(float(hi[i]), refs[1].max(), rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(float(acc[i]), np.abs(refs[2]).max(), rtol=1e-9, atol=1e-12)
        # A dense grid never exceeds the exact maxima.
        eta = torch.linspace(0, 1, 4001, dtype=torch.float64)
        dense = polyval(polyder(c).unsqueeze(-2), eta).abs().amax(-1)
        assert bool((speed >= dense - 1e-12).all())


def test_table1_coefficients_meet_the_boundary_conditions() -> None:
    """Both phases against numpy's solve of the 6 x 6 boundary system in eta."""
    from ttrl.planning.quintic import table1_coefficients

    g = torch.Generator().manual_seed(5)
    q_rest, h, v = (torch.randn(40, 6, generator=g, dtype=torch.float64) for _ in range(3))
    c = table1_coefficients(q_rest, h, v)  # [40, 2, 6, 6]
    m = np.array(
        [[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 2, 0, 0, 0],
         [1, 1, 1, 1, 1, 1], [0, 1, 2, 3, 4, 5], [0, 0, 2, 6, 12, 20]], dtype=float,
    )  # fmt: skip
    for i in range(40):
        for j in range(6):
            a, b, s = float(q_rest[i, j]), float(q_rest[i, j] + h[i, j]), float(v[i, j])
            fwd = np.linalg.solve(m, [a, 0, 0, b, s, 0])  # rest -> hit
            bwd = np.linalg.solve(m, [b, s, 0, a, 0, 0])  # hit -> rest
            np.testing.assert_allclose(c[i, 0, j].numpy(), fwd, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(c[i, 1, j].numpy(), bwd, rtol=1e-12, atol=1e-12)


def test_rest_shape_is_the_table1_basis() -> None:
    """A and B (and their derivatives) against numpy's solve of the boundary system:
    A goes from rest at 0 to rest at 1, B from rest to 0 with unit end velocity."""
    from ttrl.planning.quintic import rest_shape

    m = np.array(
        [[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 2, 0, 0, 0],
         [1, 1, 1, 1, 1, 1], [0, 1, 2, 3, 4, 5], [0, 0, 2, 6, 12, 20]], dtype=float,
    )  # fmt: skip
    P = np.polynomial.Polynomial
    pa, pb = P(np.linalg.solve(m, [0, 0, 0, 1, 0, 0])), P(np.linalg.solve(m, [0, 0, 0, 0, 1, 0]))
    s = torch.linspace(0.0, 1.0, 101, dtype=torch.float64)
    a, b, da, db = rest_shape(s)
    for got, ref in ((a, pa), (b, pb), (da, pa.deriv()), (db, pb.deriv())):
        np.testing.assert_allclose(got.numpy(), ref(s.numpy()), rtol=0, atol=1e-12)
