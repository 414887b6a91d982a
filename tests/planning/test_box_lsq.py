"""Eq. (5)'s solver against scipy.optimize.lsq_linear."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.optimize import lsq_linear

from ttrl.planning.box_lsq import solve_box_lsq


def _problems(B: int, seed: int, cond_scale: float = 3.0):
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(B, 6, 6, generator=g, dtype=torch.float64)
    A = A * (0.2 + cond_scale * torch.rand(B, 1, 6, generator=g, dtype=torch.float64))
    b = 4.0 * torch.randn(B, 6, generator=g, dtype=torch.float64)
    lo = -0.1 - 2.0 * torch.rand(B, 6, generator=g, dtype=torch.float64)
    hi = 0.1 + 2.0 * torch.rand(B, 6, generator=g, dtype=torch.float64)
    return A, b, lo, hi


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_scipy_lsq_linear(seed: int) -> None:
    A, b, lo, hi = _problems(200, seed)
    x, ok = solve_box_lsq(A, b, lo, hi)
    assert bool(ok.all())
    n_active = 0
    for i in range(A.shape[0]):
        # Reference: the better of scipy's two methods (bvls can stop at its iteration cap).
        refs = [
            lsq_linear(A[i].numpy(), b[i].numpy(), bounds=(lo[i].numpy(), hi[i].numpy()),
                       method=m, tol=1e-15, lsq_solver="exact", max_iter=1000)
            for m in ("bvls", "trf")
        ]
        ref = min(refs, key=lambda r: r.cost)
        cost = 0.5 * np.sum((A[i].numpy() @ x[i].numpy() - b[i].numpy()) ** 2)
        # Costs agree tightly; the minimiser too wherever A is well conditioned.
        assert cost <= ref.cost * (1 + 1e-9) + 1e-12
        assert cost >= ref.cost * (1 - 1e-6) - 1e-9
        if np.linalg.cond(A[i].numpy()) < 1e3:
            np.testing.assert_allclose(x[i].numpy(), ref.x, atol=1e-7)
        n_active += int(((x[i] <= lo[i]) | (x[i] >= hi[i])).any())
    assert n_active > 50, "the problems must exercise active bounds"
    assert bool(((x >= lo) & (x <= hi)).all())


def test_interior_solution_is_plain_least_squares() -> None:
    A, b, _, _ = _problems(50, 3)
    big = torch.full((6,), 1e6, dtype=torch.float64)
    x, ok = solve_box_lsq(A, b, -big, big)
    ref = torch.linalg.lstsq(A, b.unsqueeze(-1)).solution.squeeze(-1)
    assert bool(ok.all())
    torch.testing.assert_close(x, ref, atol=1e-6, rtol=1e-6)


def test_rank_deficient_rows_stay_bounded() -> None:
    A, b, lo, hi = _problems(20, 4)
    A[:, :, 5] = A[:, :, 4]  # two identical columns: a singular arm
    x, ok = solve_box_lsq(A, b, lo, hi)
    assert bool(ok.all()) and bool(x.isfinite().all())
    assert bool(((x >= lo) & (x <= hi)).all())


def test_bad_shapes_raise() -> None:
    A, b, lo, hi = _problems(2, 0)
    with pytest.raises(ValueError, match="A must be"):
        solve_box_lsq(A[0], b, lo, hi)
    with pytest.raises(ValueError, match="lo must be"):
        solve_box_lsq(A, b, hi + 1, lo)
