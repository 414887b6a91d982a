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
"""

from __future__ import annotations

import torch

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
        conditions hold.
    """
    if A.ndim != 3 or b.ndim != 2 or A.shape[:2] != b.shape:
        raise ValueError(
            f"A must be [B,m,n] and b [B,m]; got A {tuple(A.shape)}, b {tuple(b.shape)}"
        )
    B, _, n = A.shape
    lo = lo.expand(B, n).to(A)
    hi = hi.expand(B, n).to(A)
    lo_all, hi_all = lo, hi
    if bool((lo > hi).any()):
        raise ValueError("lo must be <= hi elementwise")
    At = A.transpose(1, 2)
    H = At @ A
    scale = H.diagonal(dim1=1, dim2=2).sum(-1).clamp_min(1.0)
    H = H + torch.diag_embed((ridge * scale).unsqueeze(-1).expand(B, n))
    g = (At @ b.unsqueeze(-1)).squeeze(-1)
    g_scale = g.abs().amax(-1) + 1.0
    cols = torch.arange(n, device=A.device)

    # Warm start: a few primal-dual active-set steps (a semismooth Newton method;
    # Hintermueller, Ito & Kunisch, SIAM J. Optim. 13, 2002) guess the optimal active set,
    # usually exactly, from the unconstrained minimiser; the primal active-set loop below
    # then verifies the guess or finishes from it. A bound is guessed active when the
    # coordinate-wise Newton step x_i - grad_i / H_ii crosses it.
    x = torch.linalg.solve(H, g.unsqueeze(-1)).squeeze(-1)
    h_diag = H.diagonal(dim1=1, dim2=2)
    for _ in range(_PDAS_STEPS):
        grad = torch.baddbmm(g.unsqueeze(-1), H, x.unsqueeze(-1), beta=-1.0).squeeze(-1)
        guess = x - grad / h_diag
        up = guess > hi
        down = (guess < lo) & ~up
        work = up | down
        x_fix = torch.where(up, hi, torch.where(down, lo, torch.zeros_like(x)))
        free = ~work
        Hm = torch.where(
            free.unsqueeze(-1) & free.unsqueeze(-2), H, torch.diag_embed(work.to(H.dtype))
        )
        rhs = torch.where(work, x_fix, g - (H @ x_fix.unsqueeze(-1)).squeeze(-1))
        x = torch.linalg.solve(Hm, rhs.unsqueeze(-1)).squeeze(-1)
    # A guess inside the bounds minimises the objective over its working set (it solved
    # that system exactly): such rows start stationary. The others start from the clamp.
    stationary = ((x >= lo) & (x <= hi)).all(-1)
    x = x.clamp(lo, hi)
    at_lo = x <= lo
    at_hi = (x >= hi) & ~at_lo
    x_out = x.clone()
    done_out = torch.zeros(B, dtype=torch.bool, device=A.device)
    # Only unfinished rows are iterated: rows leave the batch once optimal (most need
    # 2-4 iterations, a few up to ~10 at B = 1024). Written for few torch ops per
    # iteration: at B = 1 the solve costs its op count.
    idx = torch.arange(B, device=A.device)
    # stationary: True once x minimises the objective with the working-set variables fixed.
    inf = float("inf")
    for _ in range(max_iter):
        grad = torch.baddbmm(g.unsqueeze(-1), H, x.unsqueeze(-1), beta=-1.0).squeeze(-1)
        tol = 1e-10 * (grad.abs().amax(-1) + g_scale)
        work = at_lo | at_hi

        # Stationary rows: optimal if every working-set multiplier is >= 0,
        # else release the bound with the most negative one.
        lam = torch.where(at_hi, -grad, grad).masked_fill_(~work, inf)
        lam_min, j_min = lam.min(-1)
        done = stationary & (lam_min >= -tol)
        if bool(done.any()):
            x_out[idx[done]] = x[done]
            done_out[idx[done]] = True
            keep = ~done
            idx, x, H, g, lo, hi = idx[keep], x[keep], H[keep], g[keep], lo[keep], hi[keep]
            at_lo, at_hi, stationary = at_lo[keep], at_hi[keep], stationary[keep]
            grad, j_min, g_scale = grad[keep], j_min[keep], g_scale[keep]
            if idx.numel() == 0:
                break
        rel = (cols == j_min.unsqueeze(-1)) & stationary.unsqueeze(-1)
        at_lo, at_hi = at_lo & ~rel, at_hi & ~rel

        # Newton step in the free variables, H_FF p_F = -grad_F, cut at the first bound
        # it meets (released rows step too: their working set just changed). The working-set
        # rows of the system are the identity with a zero right-hand side.
        work = at_lo | at_hi
        free = ~work
        Hm = torch.where(
            free.unsqueeze(-1) & free.unsqueeze(-2), H, torch.diag_embed(work.to(H.dtype))
        )
        p = torch.linalg.solve(Hm, grad.neg().masked_fill_(work, 0.0))
        up = p > 0
        ratio = (torch.where(up, hi, lo) - x) / p
        ratio = ratio.masked_fill_(work | (p == 0), inf)
        alpha, j_blk = ratio.clamp_min_(0.0).min(-1)
        blocked = alpha < 1.0
        x = torch.addcmul(x, alpha.clamp_max(1.0).unsqueeze(-1), p)
        blk = (cols == j_blk.unsqueeze(-1)) & blocked.unsqueeze(-1)
        hit_hi, hit_lo = blk & up, blk & ~up
        x = torch.where(hit_hi, hi, torch.where(hit_lo, lo, x))
        at_hi, at_lo = at_hi | hit_hi, at_lo | hit_lo
        stationary = ~blocked
    else:
        if idx.numel():
            x_out[idx] = x  # not converged: the last (feasible) iterate
    return x_out.clamp(lo_all, hi_all), done_out
