"""Batched bound-constrained linear least squares (the solver behind eq. 5).

``min_x 0.5 ||A x - b||^2  s.t.  lo <= x <= hi`` for a batch of small problems.

Written here rather than calling ``scipy.optimize.lsq_linear`` because the
planner needs it batched, in torch, inside one 200 Hz control period; scipy
solves one problem per call. The method is the primal active-set method for a
convex QP (Nocedal & Wright, Numerical Optimization, Alg. 16.3), run for all
rows at once with masks: it terminates with the exact KKT point (up to
round-off) in at most a few dozen iterations for 6 variables. Two primal-dual
active-set steps guess its start; on the planner's problems that cuts the
time by about a third at B = 1 and a fifth at B = 1024 (same solutions to 1e-12).
The method is written once against :mod:`ttrl.numerics.xp`: a few rows on the CPU
without autograd run it on numpy arrays (fewer microseconds per call), the rest on torch.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ttrl.numerics import xp as array_ops
from ttrl.numerics.xp import NUMPY, TORCH, use_numpy

# Primal-dual active-set steps of the warm start (see solve_box_lsq).
_PDAS_STEPS = 2


def solve_box_lsq(
    A: torch.Tensor,
    b: torch.Tensor,
    lo: torch.Tensor,
    hi: torch.Tensor,
    max_iter: int = 100,
    ridge: float = 1e-12,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Solve ``min 0.5 ||A x - b||^2`` subject to ``lo <= x <= hi`` row by row.

    Args:
        A: ``[B, m, n]`` design matrices.
        b: ``[B, m]`` targets.
        lo: ``[B, n]`` or ``[n]`` lower bounds (finite, ``lo <= hi``).
        hi: ``[B, n]`` or ``[n]`` upper bounds.
        max_iter: cap on active-set iterations.
        ridge: Tikhonov term added to ``A^T A``, relative to its trace, so a
            rank-deficient ``A`` (an arm at a singularity) still has a unique
            solution.

    Returns:
        ``(x [B, n], converged [B])``: the minimiser and whether its KKT
        conditions hold, in the dtype and on the device of ``A``. Up to
        :data:`ttrl.numerics.xp.NUMPY_MAX_BATCH` rows on the CPU without autograd
        are solved on numpy (float64), the others on torch; both run the same code.
    """
    if A.ndim != 3 or b.ndim != 2 or A.shape[:2] != b.shape:
        raise ValueError(
            f"A must be [B,m,n] and b [B,m]; got A {tuple(A.shape)}, b {tuple(b.shape)}"
        )
    B, _, n = A.shape
    if not use_numpy(B, A, b, lo, hi):
        lo = lo.expand(B, n).to(A)
        hi = hi.expand(B, n).to(A)
        if bool((lo > hi).any()):
            raise ValueError("lo must be <= hi elementwise")
        # On the CPU without autograd the iterations go on on numpy once few rows are left.
        tail = array_ops.NUMPY_MAX_BATCH if use_numpy(0, A, b, lo, hi) else None
        with np.errstate(all="ignore"):
            return _active_set(A, b, lo, hi, max_iter, ridge, TORCH, tail)
    A_, b_, lo_, hi_ = (t.detach().numpy().astype(np.float64, copy=False) for t in (A, b, lo, hi))
    lo_, hi_ = np.broadcast_to(lo_, (B, n)), np.broadcast_to(hi_, (B, n))
    if np.count_nonzero(lo_ > hi_):
        raise ValueError("lo must be <= hi elementwise")
    with np.errstate(all="ignore"):  # 0 / 0 ratios are masked out, as in torch
        x, ok = _active_set(A_, b_, lo_, hi_, max_iter, ridge, NUMPY)
    x = torch.from_numpy(x)
    return (x if A.dtype == torch.float64 else x.to(A.dtype)), torch.from_numpy(ok)


def _active_set(
    A: Any, b: Any, lo: Any, hi: Any, max_iter: int, ridge: float, xp: Any, tail: int | None = None
) -> tuple[Any, Any]:
    """:func:`solve_box_lsq` on arrays of the backend ``xp`` (``lo``, ``hi`` ``[B, n]``).
    ``tail``: for CPU torch arrays without autograd, the number of unfinished rows from which
    the iterations go on on numpy views of the same arrays (the same steps, results still
    torch: B = 1024 plans ~2 ms less, with the limit at 512); None: never. Call inside
    ``np.errstate``."""
    B, _, n = A.shape
    lo_all, hi_all = lo, hi
    At = xp.permute(A, 0, 2, 1)
    H = At @ A
    scale = xp.clamp_min(H.diagonal(0, 1, 2).sum(-1), 1.0)
    H = H + xp.unsqueeze(xp.unsqueeze(ridge * scale, -1), -1) * xp.eye(n, H)
    g = (At @ xp.unsqueeze(b, -1))[..., 0]
    g_scale = xp.amax(abs(g), -1) + 1.0
    cols = xp.arange(n, A)

    # Warm start: a few primal-dual active-set steps (a semismooth Newton method;
    # Hintermueller, Ito & Kunisch, SIAM J. Optim. 13, 2002) guess the optimal active set,
    # usually exactly, from the unconstrained minimiser; the primal active-set loop below
    # then verifies the guess or finishes from it. A bound is guessed active when the
    # coordinate-wise Newton step x_i - grad_i / H_ii crosses it.
    x = xp.solve(H, xp.unsqueeze(g, -1))[..., 0]
    h_diag = H.diagonal(0, 1, 2)
    for _ in range(_PDAS_STEPS):
        guess = x - xp.matvec_sub(H, x, g) / h_diag
        up = guess > hi
        down = (guess < lo) & ~up
        work = up | down
        x_fix = xp.where(up, hi, xp.where(down, lo, 0.0 * x))
        free = ~work
        Hm = xp.where(
            xp.unsqueeze(free, -1) & xp.unsqueeze(free, -2), H, xp.diag_embed(xp.as_float(work, H))
        )
        rhs = xp.where(work, x_fix, g - (H @ xp.unsqueeze(x_fix, -1))[..., 0])
        x = xp.solve(Hm, xp.unsqueeze(rhs, -1))[..., 0]
    # A guess inside the bounds minimises the objective over its working set (it solved
    # that system exactly): such rows start stationary. The others start from the clamp.
    stationary = ((x >= lo) & (x <= hi)).all(-1)
    x = xp.clamp(x, lo, hi)
    at_lo = x <= lo
    at_hi = (x >= hi) & ~at_lo
    x_out = xp.clone(x)
    done_out = xp.zeros_bool(B, A)
    result_out, xp_out = (x_out, done_out), xp
    # Only unfinished rows are iterated: rows leave the batch once optimal (most need
    # 2-4 iterations, a few up to ~10 at B = 1024). Written for few array calls per
    # iteration: at B = 1 the solve costs its call count.
    idx = xp.arange(B, A)
    # stationary: True once x minimises the objective with the working-set variables fixed.
    inf = float("inf")
    for _ in range(max_iter):
        if tail is not None and xp.numel(idx) <= tail:
            # numpy views share the torch arrays' memory: x_out and done_out fill in place.
            idx, x, H, g, lo, hi, at_lo, at_hi, stationary, g_scale, cols, x_out, done_out = (
                t.numpy()
                for t in (
                    idx,
                    x,
                    H,
                    g,
                    lo,
                    hi,
                    at_lo,
                    at_hi,
                    stationary,
                    g_scale,
                    cols,
                    x_out,
                    done_out,
                )
            )
            xp, tail = NUMPY, None
        grad = xp.matvec_sub(H, x, g)
        tol = 1e-10 * (xp.amax(abs(grad), -1) + g_scale)
        work = at_lo | at_hi

        # Stationary rows: optimal if every working-set multiplier is >= 0,
        # else release the bound with the most negative one.
        lam = xp.where(work, xp.where(at_hi, -grad, grad), inf)
        lam_min, j_min = xp.min_arg(lam, -1)
        done = stationary & (lam_min >= -tol)
        if xp.any(done):
            x_out[idx[done]] = x[done]
            done_out[idx[done]] = True
            keep = ~done
            idx, x, H, g, lo, hi = idx[keep], x[keep], H[keep], g[keep], lo[keep], hi[keep]
            at_lo, at_hi, stationary = at_lo[keep], at_hi[keep], stationary[keep]
            grad, j_min, g_scale = grad[keep], j_min[keep], g_scale[keep]
            if xp.numel(idx) == 0:
                break
        rel = (cols == xp.unsqueeze(j_min, -1)) & xp.unsqueeze(stationary, -1)
        at_lo, at_hi = at_lo & ~rel, at_hi & ~rel

        # Newton step in the free variables, H_FF p_F = -grad_F, cut at the first bound
        # it meets (released rows step too: their working set just changed). The working-set
        # rows of the system are the identity with a zero right-hand side.
        work = at_lo | at_hi
        free = ~work
        Hm = xp.where(
            xp.unsqueeze(free, -1) & xp.unsqueeze(free, -2), H, xp.diag_embed(xp.as_float(work, H))
        )
        p = xp.solve(Hm, xp.unsqueeze(xp.where(work, 0.0, -grad), -1))[..., 0]
        up = p > 0
        ratio = (xp.where(up, hi, lo) - x) / p
        ratio = xp.where(work | (p == 0), inf, ratio)
        alpha, j_blk = xp.min_arg(xp.clamp_min(ratio, 0.0), -1)
        blocked = alpha < 1.0
        x = xp.addcmul(x, xp.unsqueeze(xp.clamp_max(alpha, 1.0), -1), p)
        blk = (cols == xp.unsqueeze(j_blk, -1)) & xp.unsqueeze(blocked, -1)
        hit_hi, hit_lo = blk & up, blk & ~up
        x = xp.where(hit_hi, hi, xp.where(hit_lo, lo, x))
        at_hi, at_lo = at_hi | hit_hi, at_lo | hit_lo
        stationary = ~blocked
    else:
        if xp.numel(idx):
            x_out[idx] = x  # not converged: the last (feasible) iterate
    x_out, done_out = result_out  # the arrays of the backend the call started on
    return xp_out.clamp(x_out, lo_all, hi_all), done_out
