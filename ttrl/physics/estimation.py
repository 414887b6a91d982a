"""Initial ball state estimation from a few noisy positions (section II-B-2).

:func:`estimate_state` is the paper's polynomial fit; :func:`estimate_ball` fits the ball
model itself (drag, spin, bounces) with the spin's uncertainty, on any time stamps.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from ttrl.physics._checks import check_batch, check_increasing, check_like, check_tensor
from ttrl.physics.model import BallModel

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


@dataclass(frozen=True)
class BallEstimate:
    """A model-based state estimate at the latest sample (:func:`estimate_ball`).

    Attributes:
        pos [B, 3] [m], vel [B, 3] [m/s], spin [B, 3] [rad/s]: the state at ``t[:, -1]``.
        cov: its covariance [B, 9, 9] (pos, vel, spin), from the Gauss-Newton Hessian of
            the weighted residuals (the spin prior included).
        rms: root mean square position residual per ball [B] [m].
    """

    pos: torch.Tensor
    vel: torch.Tensor
    spin: torch.Tensor
    cov: torch.Tensor
    rms: torch.Tensor

    @property
    def std(self) -> torch.Tensor:
        """1-sigma of each state entry [B, 9]."""
        return torch.diagonal(self.cov, dim1=-2, dim2=-1).clamp_min(0).sqrt()


def estimate_ball(
    t: torch.Tensor,
    pos: torch.Tensor,
    model: BallModel,
    *,
    spin_mean: torch.Tensor | Sequence[float] | None = None,
    spin_std: float = 100.0,
    noise: float = 2e-3,
    iterations: int = 8,
    state_prior: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> BallEstimate:
    """Ball state with spin at the latest sample from ``M >= 3`` positions at any time
    stamps, by the model itself: the maximum a posteriori fit of the flight
    (:func:`ttrl.physics.flight.predict_at`, eq. 1 with drag and Magnus, table bounces
    included) to the samples, with a Gaussian prior on the spin (a ball's spin bends its
    flight only by ``lift * w x v``, a few mm over 7 samples, so the prior carries the
    spin seen before, e.g. the mean spin :func:`ttrl.physics.fit_parameters` found).

    Gauss-Newton from the quadratic-fit state (and ``spin_mean``), each ball's 9 x 9
    Jacobian by central finite differences in one batched :func:`predict_at` call.
    With ``model.lift = 0`` the spin is unobservable and stays at its prior.

    Args:
        t: sample times [B, M] [s], strictly increasing per row (any spacing).
        pos: measured positions [B, M, 3] [m], world frame, float64 advised.
        model: the ball model.
        spin_mean: prior mean spin [3] or [B, 3] [rad/s] (default 0).
        spin_std: prior std of each spin component [rad/s].
        noise: measurement noise std [m].
        iterations: Gauss-Newton steps.
        state_prior: an optional Gaussian prior on the position and velocity at the FIRST
            sample ``t[:, 0]``: ``(mean [6] or [B, 6], cov [6, 6] or [B, 6, 6])`` [m, m/s]
            (e.g. the states of earlier flights from the same launcher); None (default):
            the samples alone decide them.

    Returns:
        :class:`BallEstimate` at ``t[:, -1]``.

    Raises:
        ValueError: naming the argument, as :func:`estimate_state`, or for a bad option.
    """
    from ttrl.physics._checks import check_model, check_positive, check_positive_int
    from ttrl.physics.flight import MAX_QUERY_TIME, predict_at

    t = check_tensor("t", t, (None, None))
    pos = check_tensor("pos", pos, (None, t.shape[1], 3))
    check_like(("t", "pos"), (t, pos))
    b = check_batch(("t", "pos"), (t, pos))
    model = check_model(model)
    spin_std = check_positive("spin_std", spin_std)
    noise = check_positive("noise", noise)
    iterations = check_positive_int("iterations", iterations)
    m = t.shape[1]
    if m < 3:
        raise ValueError(f"t: need M >= 3 samples, got M = {m}")
    check_increasing("t", t)
    rel = t - t[:, :1]
    if float(rel[:, -1].max()) > MAX_QUERY_TIME:
        raise ValueError("t: the samples span more than 10 s (milliseconds instead of seconds?)")
    mean = (
        torch.zeros(b, 3, dtype=t.dtype)
        if spin_mean is None
        else torch.as_tensor(spin_mean, dtype=t.dtype).expand(b, 3)
    )
    mean = check_tensor("spin_mean", mean.clone(), (b, 3))
    # Start: quadratic fits of every axis at the first sample.
    span = rel[:, -1:]
    a_mat = fit_design(rel / span, 2)
    coef = torch.linalg.lstsq(a_mat, pos).solution  # [B, 3, 3]: rows are powers
    x = torch.cat((coef[:, 0], coef[:, 1] / span, mean), -1)  # [B, 9]
    prior_l = None
    if state_prior is not None:
        if not isinstance(state_prior, tuple | list) or len(state_prior) != 2:
            raise ValueError("state_prior: expected (mean [6] or [B, 6], cov [6, 6] or [B, 6, 6])")
        try:
            p_mean = torch.as_tensor(state_prior[0], dtype=t.dtype).expand(b, 6).clone()
            p_cov = torch.as_tensor(state_prior[1], dtype=t.dtype).expand(b, 6, 6).clone()
        except (RuntimeError, TypeError, ValueError) as err:
            raise ValueError(
                f"state_prior: expected mean [6] or [{b}, 6] and cov [6, 6] or [{b}, 6, 6]: {err}"
            ) from err
        p_mean = check_tensor("state_prior", p_mean)
        p_cov = check_tensor("state_prior", p_cov)
        # cholesky reads only the lower triangle: an asymmetric matrix would pass unseen.
        scale = p_cov.abs().amax(dim=(-2, -1), keepdim=True).clamp(min=1e-300)
        if not torch.allclose(p_cov / scale, p_cov.mT / scale, rtol=0.0, atol=1e-9):
            raise ValueError("state_prior: the covariance is not symmetric")
        prior_l, info = torch.linalg.cholesky_ex(p_cov)
        if bool((info != 0).any()):
            raise ValueError("state_prior: the covariance is not positive definite")
    w_pos, w_spin = 1.0 / noise, 1.0 / spin_std
    eps = torch.tensor([1e-5] * 3 + [1e-4] * 3 + [1e-2] * 3, dtype=t.dtype)

    def residual(xs: torch.Tensor, times: torch.Tensor) -> torch.Tensor:
        """Weighted residuals [N, 3 M + 3] of states ``xs [N, 9]`` at their rows' times."""
        out = predict_at(xs[:, :3], xs[:, 3:6], times, model, spin=xs[:, 6:])
        meas = pos.repeat(xs.shape[0] // b, 1, 1)
        r_p = ((out.pos - meas) * w_pos).reshape(xs.shape[0], -1)
        r_w = (xs[:, 6:] - mean.repeat(xs.shape[0] // b, 1)) * w_spin
        if prior_l is None:
            return torch.cat((r_p, r_w), -1)
        n = xs.shape[0] // b
        d = (xs[:, :6] - p_mean.repeat(n, 1)).unsqueeze(-1)
        r_s = torch.linalg.solve_triangular(prior_l.repeat(n, 1, 1), d, upper=False)
        return torch.cat((r_p, r_w, r_s.squeeze(-1)), -1)

    times2 = rel.repeat(19, 1)
    steps = torch.eye(9, dtype=t.dtype)
    jtj = torch.empty(b, 9, 9, dtype=t.dtype)
    for _ in range(iterations):
        xs = torch.cat([x] + [x + eps[j] * steps[j] for j in range(9)]
                       + [x - eps[j] * steps[j] for j in range(9)])  # fmt: skip
        r = residual(xs, times2).reshape(19, b, -1)
        jac = ((r[1:10] - r[10:19]) / (2 * eps).view(9, 1, 1)).permute(1, 2, 0)  # [B, R, 9]
        jtj = jac.transpose(1, 2) @ jac
        g = jac.transpose(1, 2) @ r[0].unsqueeze(-1)
        x = x - torch.linalg.solve(jtj + 1e-9 * torch.eye(9, dtype=t.dtype), g).squeeze(-1)
    cov0 = torch.linalg.inv(jtj)
    # Carry the state and its covariance to the latest sample (its 9 x 9 flow Jacobian).
    last = span.repeat(19, 1)
    xs = torch.cat([x] + [x + eps[j] * steps[j] for j in range(9)]
                   + [x - eps[j] * steps[j] for j in range(9)])  # fmt: skip
    out = predict_at(xs[:, :3], xs[:, 3:6], last, model, spin=xs[:, 6:])
    s = torch.cat((out.pos[:, 0], out.vel[:, 0], out.spin[:, 0]), -1).reshape(19, b, 9)
    flow = ((s[1:10] - s[10:19]) / (2 * eps).view(9, 1, 1)).permute(1, 2, 0)  # [B, 9, 9]
    cov = flow @ cov0 @ flow.transpose(1, 2)
    r0 = residual(x, rel)[:, : 3 * m].reshape(b, m, 3) / w_pos
    rms = r0.pow(2).sum(-1).mean(-1).sqrt()
    return BallEstimate(s[0, :, :3], s[0, :, 3:6], s[0, :, 6:], cov, rms)
