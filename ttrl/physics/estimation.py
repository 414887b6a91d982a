"""Initial ball state estimation from a few noisy positions (section II-B-2)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ttrl.physics._checks import check_batch, check_increasing, check_like, check_tensor

# The paper estimates from seven measurements (II-B-2).
N_SAMPLES = 7


def fit_design(s: torch.Tensor, order: int) -> torch.Tensor:
    """Vandermonde matrix ``[s^0 .. s^order]`` [B, M, order + 1] for scaled times ``s [B, M]``."""
    return torch.stack([s**p for p in range(order + 1)], -1)


def estimate_state(
    t: torch.Tensor,
    pos: torch.Tensor,
    order: Sequence[int] = (1, 1, 2),
) -> tuple[torch.Tensor, torch.Tensor]:
    """Ball state at the latest sample by least-squares polynomial fits (II-B-2).

    x and y are fitted by 1st-order and z by 2nd-order polynomials of time (the paper's
    choice, from ``N_SAMPLES = 7`` samples; any M >= 3 works); the fitted polynomial and
    its derivative are evaluated at the latest sample ``t[:, -1]``. Time is shifted to the
    last sample and scaled by the window span, so the design matrix is well conditioned in
    float32 too. Exact for a drag-free parabola; with i.i.d. noise of std ``s`` the errors
    have the ordinary least-squares covariance ``s^2 (A^T A)^-1`` (A the design matrix).
    The polynomial ignores drag: for a 5 m/s ball over 7 samples at 63 Hz that biases the
    horizontal velocity by about 0.15 m/s (the paper's model, kept as published).

    Args:
        t: sample times [B, M] [s], strictly increasing per row, M >= 3 and > max(order).
        pos: measured ball positions [B, M, 3] [m], world frame.
        order: polynomial order per axis (x, y, z), each >= 1.

    Returns:
        ``(pos [B, 3] [m], vel [B, 3] [m/s])`` at ``t[:, -1]``, dtype/device of ``t``.

    Raises:
        ValueError: naming the argument, for NaN/inf, wrong shapes, mismatched dtypes or
            devices, M < 3, non-increasing times or a bad ``order``.
    """
    t = check_tensor("t", t, (None, None))
    pos = check_tensor("pos", pos, (None, t.shape[1], 3))
    check_like(("t", "pos"), (t, pos))
    check_batch(("t", "pos"), (t, pos))
    try:
        orders = tuple(int(o) for o in order)
    except (TypeError, ValueError) as err:
        raise ValueError(f"order: expected 3 ints, got {order!r}") from err
    if (
        len(orders) != 3
        or min(orders) < 1
        or any(o != float(q) for o, q in zip(orders, order, strict=False))
    ):
        raise ValueError(f"order: expected 3 ints >= 1, got {order!r}")
    m = t.shape[1]
    if m < 3 or m <= max(orders):
        raise ValueError(f"t: need M >= 3 and M > max(order) samples, got M = {m}")
    check_increasing("t", t)

    span = (t[:, -1] - t[:, 0]).unsqueeze(-1)  # [B, 1]
    s = (t - t[:, -1:]) / span  # in [-1, 0], 0 at the evaluation time
    out_pos: list[torch.Tensor | None] = [None] * 3
    out_vel: list[torch.Tensor | None] = [None] * 3
    # Axes of one order share the design matrix: one solve for all of them.
    for o in sorted(set(orders)):
        axes = [i for i in range(3) if orders[i] == o]
        a_mat, y = fit_design(s, o), pos[:, :, axes]
        if t.dtype == torch.float64:
            # Normal equations: much cheaper than batched lstsq on [B, M, o + 1] here, and
            # on the scaled times the Gram matrix is well conditioned (1e-14 m off lstsq).
            a_t = a_mat.transpose(1, 2)
            coef = torch.linalg.solve(a_t @ a_mat, a_t @ y)
        else:  # float32: lstsq (QR), the squared condition number would cost digits
            coef = torch.linalg.lstsq(a_mat, y).solution
        for j, axis in enumerate(axes):
            out_pos[axis] = coef[:, 0, j]
            out_vel[axis] = coef[:, 1, j] / span[:, 0]
    return torch.stack(out_pos, -1), torch.stack(out_vel, -1)
