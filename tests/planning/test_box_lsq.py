"""Eq. (5)'s solver against scipy.optimize.lsq_linear."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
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
def test_matches_scipy_lsq_linear(seed: int, backend: str) -> None:
    A, b, lo, hi = _problems(200, seed)
    x, ok = solve_box_lsq(A, b, lo, hi)
    assert bool(ok.all())
    n_active = 0
    for i in range(A.shape[0]):
        # Reference: the better of scipy's two methods (bvls can stop at its iteration cap).
        refs = [
            lsq_linear(
                A[i].numpy(),
                b[i].numpy(),
                bounds=(lo[i].numpy(), hi[i].numpy()),
                method=m,
                tol=1e-15,
                lsq_solver="exact",
                max_iter=1000,
            )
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


def test_interior_solution_is_plain_least_squares(backend: str) -> None:
    A, b, _, _ = _problems(50, 3)
    big = torch.full((6,), 1e6, dtype=torch.float64)
    x, ok = solve_box_lsq(A, b, -big, big)
    ref = torch.linalg.lstsq(A, b.unsqueeze(-1)).solution.squeeze(-1)
    assert bool(ok.all())
    torch.testing.assert_close(x, ref, atol=1e-6, rtol=1e-6)


def test_rank_deficient_rows_stay_bounded(backend: str) -> None:
    A, b, lo, hi = _problems(20, 4)
    A[:, :, 5] = A[:, :, 4]  # two identical columns: a singular arm
    x, ok = solve_box_lsq(A, b, lo, hi)
    assert bool(ok.all()) and bool(x.isfinite().all())
    assert bool(((x >= lo) & (x <= hi)).all())


def test_bad_shapes_raise(backend: str) -> None:
    A, b, lo, hi = _problems(2, 0)
    with pytest.raises(ValueError, match="A must be"):
        solve_box_lsq(A[0], b, lo, hi)
    with pytest.raises(ValueError, match="lo must be"):
        solve_box_lsq(A, b, hi + 1, lo)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    scale=st.sampled_from([1e-3, 1.0, 1e3]),
    rank=st.integers(1, 6),
    width=st.sampled_from([1e-6, 0.05, 1.0, 1e3]),
)
def test_solution_satisfies_kkt(seed: int, scale: float, rank: int, width: float) -> None:
    """The optimality conditions themselves (independent of how x was found): x in the box,
    the gradient A^T (A x - b) zero on free variables, >= 0 at a lower and <= 0 at an upper
    bound; over badly scaled, rank-deficient problems and boxes from tight to wide."""
    g = torch.Generator().manual_seed(seed)
    B = 16
    left = torch.randn(B, 6, rank, generator=g, dtype=torch.float64)
    right = torch.randn(B, rank, 6, generator=g, dtype=torch.float64)
    A = scale * left @ right  # rank <= `rank`
    b = scale * 3.0 * torch.randn(B, 6, generator=g, dtype=torch.float64)
    lo = -width * torch.rand(B, 6, generator=g, dtype=torch.float64)
    hi = width * torch.rand(B, 6, generator=g, dtype=torch.float64)
    x, ok = solve_box_lsq(A, b, lo, hi)
    assert bool(ok.all()) and bool(x.isfinite().all())
    assert bool(((x >= lo) & (x <= hi)).all())
    grad = (A.transpose(1, 2) @ (A @ x.unsqueeze(-1) - b.unsqueeze(-1))).squeeze(-1)
    # Round-off in A^T A (condition numbers up to ~1e12 with the solver's 1e-12 ridge) sets
    # the tolerance: 1e-6 of the gradient's scale; a wrong active set is off by O(1) of it.
    a_max = A.abs().amax((1, 2))
    tol = 1e-6 * 6.0 * a_max * (a_max * (x.abs().amax(-1) + 1.0) + b.abs().amax(-1))
    tol = tol.unsqueeze(-1)
    at_lo, at_hi = x <= lo, x >= hi
    free = ~(at_lo | at_hi)
    assert bool((grad.abs() <= tol)[free].all())
    assert bool((grad >= -tol)[at_lo & ~at_hi].all())
    assert bool((grad <= tol)[at_hi & ~at_lo].all())


@pytest.mark.parametrize("B", [1, 7, 300])
def test_backends_agree_on_the_same_problems(B: int, monkeypatch: pytest.MonkeyPatch) -> None:
    from ttrl.numerics import xp as array_ops

    A, b, lo, hi = _problems(B, 5 + B)
    out = {}
    for name, limit in (("torch", -1), ("numpy", 10**9)):
        monkeypatch.setattr(array_ops, "NUMPY_MAX_BATCH", limit)
        out[name] = solve_box_lsq(A, b, lo, hi)
        assert out[name][0].dtype == torch.float64 and bool(out[name][1].all())
    torch.testing.assert_close(out["numpy"][0], out["torch"][0], atol=1e-10, rtol=1e-10)
    x32, _ = solve_box_lsq(A.float(), b.float(), lo.float(), hi.float())
    assert x32.dtype == torch.float32


def test_numpy_tail_agrees_with_both_backends(monkeypatch: pytest.MonkeyPatch) -> None:
    # Above NUMPY_MAX_BATCH a CPU solve starts on torch and finishes its last iterations on
    # numpy once few rows are unfinished: 300 rows with the limit at 100.
    from ttrl.numerics import xp as array_ops

    A, b, lo, hi = _problems(300, 17)
    calls: list[tuple[bool, int]] = []
    for xp in (array_ops.TORCH, array_ops.NUMPY):
        mv = type(xp).matvec_sub

        def spy(m, x, g, xp=xp, mv=mv):  # noqa: ANN001, ANN202 (a test double)
            calls.append((xp.is_numpy, m.shape[0]))
            return mv(m, x, g)

        monkeypatch.setattr(xp, "matvec_sub", spy)
    out = {}
    for name, limit in (("torch", -1), ("numpy", 10**9), ("mixed", 100)):
        monkeypatch.setattr(array_ops, "NUMPY_MAX_BATCH", limit)
        calls.clear()
        out[name] = solve_box_lsq(A, b, lo, hi)
        assert out[name][0].dtype == torch.float64 and bool(out[name][1].all())
    assert any(n > 100 and not is_np for is_np, n in calls)  # the mixed run used both
    assert any(is_np for is_np, _ in calls) and all(n <= 100 for is_np, n in calls if is_np)
    for ref in ("torch", "numpy"):
        torch.testing.assert_close(out["mixed"][0], out[ref][0], atol=1e-10, rtol=1e-10)
    with pytest.raises(ValueError, match="lo"):
        solve_box_lsq(A, b, hi, lo)
