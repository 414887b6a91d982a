"""estimate_state (II-B-2): exact on parabolas, least-squares covariance under noise."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ttrl.physics import estimate_state

G = 9.802


def parabola(t: np.ndarray, p0: np.ndarray, v0: np.ndarray, gz: float = G):
    """Drag-free flight (x, y linear, z quadratic) at times t [..., M] -> [..., M, 3]."""
    pos = p0[..., None, :] + v0[..., None, :] * t[..., None]
    pos[..., 2] -= 0.5 * gz * t**2
    return pos


@settings(max_examples=40, deadline=None)
@given(
    m=st.integers(3, 12),
    t0=st.floats(-5.0, 100.0),
    rate=st.floats(30.0, 300.0),
    jitter=st.floats(0.0, 0.45),
    seed=st.integers(0, 2**31 - 1),
)
def test_exact_on_a_noiseless_parabola(m, t0, rate, jitter, seed) -> None:
    """State at the latest sample, for any M >= 3, irregular times and any time origin."""
    rng = np.random.default_rng(seed)
    b = 4
    dt = (1.0 + rng.uniform(-jitter, jitter, (b, m))) / rate
    t = t0 + np.cumsum(dt, axis=1)
    p0 = rng.uniform(-1.5, 1.5, (b, 3))
    v0 = rng.uniform(-8.0, 8.0, (b, 3))
    pos = parabola(t - t0, p0, v0)
    t_last = t[:, -1] - t0
    want_p = parabola(t_last[:, None], p0, v0)[:, 0]
    want_v = v0.copy()
    want_v[:, 2] -= G * t_last
    got_p, got_v = estimate_state(torch.tensor(t), torch.tensor(pos))
    np.testing.assert_allclose(got_p.numpy(), want_p, atol=1e-8)
    np.testing.assert_allclose(got_v.numpy(), want_v, atol=1e-6)


def test_exact_in_float32() -> None:
    rng = np.random.default_rng(1)
    t = np.cumsum(np.full((16, 7), 1 / 63.0), axis=1)
    p0, v0 = rng.uniform(-1, 1, (16, 3)), rng.uniform(-6, 6, (16, 3))
    pos = parabola(t, p0, v0)
    p, v = estimate_state(
        torch.tensor(t, dtype=torch.float32), torch.tensor(pos, dtype=torch.float32)
    )
    assert p.dtype == torch.float32 and v.dtype == torch.float32
    want_v = v0.copy()
    want_v[:, 2] -= G * t[:, -1]
    np.testing.assert_allclose(p.double().numpy(), parabola(t[:, -1:], p0, v0)[:, 0], atol=1e-5)
    np.testing.assert_allclose(v.double().numpy(), want_v, atol=1e-3)


def test_m_equals_3_interpolates() -> None:
    t = torch.tensor([[0.0, 0.02, 0.05]], dtype=torch.float64)
    pos = torch.tensor(
        parabola(t.numpy(), np.array([[0.1, 0.2, 1.0]]), np.array([[-4.0, 1.0, 2.0]]))
    )
    p, v = estimate_state(t, pos)
    np.testing.assert_allclose(p[0].numpy(), pos[0, -1].numpy(), atol=1e-12)
    np.testing.assert_allclose(v[0].numpy(), [-4.0, 1.0, 2.0 - G * 0.05], atol=1e-9)


def ls_std_at_last_sample(t: np.ndarray, order: int) -> tuple[float, float]:
    """Std of the fitted value and slope at t[-1] for unit noise: OLS covariance
    (A^T A)^-1 with the design in unscaled time around t[-1]."""
    a = np.vander(t - t[-1], order + 1, increasing=True)
    cov = np.linalg.inv(a.T @ a)
    return float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[1, 1]))


def test_noisy_errors_follow_the_least_squares_covariance() -> None:
    """7 samples at 63 Hz with 2 mm i.i.d. noise. Stated bound: every component within
    6 sigma of the OLS covariance, and the empirical std within 8 % of it (N = 4000 rows,
    so the std estimate itself scatters ~1.1 %)."""
    n, m, noise = 4000, 7, 2e-3
    rng = np.random.default_rng(7)
    t = np.arange(m) / 63.0
    p0, v0 = np.array([1.2, 0.1, 1.0]), np.array([-5.0, 0.4, 1.5])
    clean = parabola(t, p0, v0)
    pos = clean[None] + rng.normal(0.0, noise, (n, m, 3))
    got_p, got_v = estimate_state(torch.tensor(np.tile(t, (n, 1))), torch.tensor(pos))
    want_v = v0.copy()
    want_v[2] -= G * t[-1]
    err_p, err_v = got_p.numpy() - clean[-1], got_v.numpy() - want_v
    for axis, order in enumerate((1, 1, 2)):
        sp, sv = (noise * s for s in ls_std_at_last_sample(t, order))
        assert np.abs(err_p[:, axis]).max() < 6 * sp and np.abs(err_v[:, axis]).max() < 6 * sv
        assert abs(err_p[:, axis].std() / sp - 1) < 0.08, (axis, err_p[:, axis].std(), sp)
        assert abs(err_v[:, axis].std() / sv - 1) < 0.08, (axis, err_v[:, axis].std(), sv)
        assert abs(err_p[:, axis].mean()) < 5 * sp / np.sqrt(n)  # unbiased
        assert abs(err_v[:, axis].mean()) < 5 * sv / np.sqrt(n)


def test_custom_order() -> None:
    """order=(2, 2, 2) recovers a constant x acceleration too."""
    t = np.linspace(0, 0.1, 7)[None]
    pos = parabola(t, np.array([[0.0, 0.0, 1.0]]), np.array([[3.0, 0.0, 0.0]]))
    pos[..., 0] += 0.5 * -2.0 * t**2
    _, v = estimate_state(torch.tensor(t), torch.tensor(pos), order=(2, 2, 2))
    np.testing.assert_allclose(v[0].numpy(), [3.0 - 0.2, 0.0, -G * 0.1], atol=1e-9)


T7 = torch.linspace(0, 0.1, 7, dtype=torch.float64).repeat(2, 1)
P7 = torch.zeros(2, 7, 3, dtype=torch.float64)


@pytest.mark.parametrize(
    "t, pos, kw, name",
    [
        (T7[:, :2], P7[:, :2], {}, "t"),  # M < 3
        (T7.flip(-1), P7, {}, "t"),  # decreasing
        (torch.cat([T7[:, :3], T7[:, 2:6]], 1), P7, {}, "t"),  # repeated time
        (T7.clone().index_fill_(1, torch.tensor([3]), float("nan")), P7, {}, "t"),
        (T7, P7.clone().index_fill_(1, torch.tensor([3]), float("inf")), {}, "pos"),
        (T7, P7[:, :, :2], {}, "pos"),
        (T7, P7[:, :6], {}, "pos"),
        (T7, P7[:1], {}, "pos"),
        (T7[0], P7[0], {}, "t"),
        (T7, P7.float(), {}, "pos"),
        (T7, P7, {"order": (1, 1)}, "order"),
        (T7, P7, {"order": (0, 1, 2)}, "order"),
        (T7[:, :3], P7[:, :3], {"order": (1, 1, 3)}, "t"),  # M <= order
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(t, pos, kw, name) -> None:
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        estimate_state(t, pos, **kw)


def test_matches_numpy_least_squares_per_row() -> None:
    """Noisy samples with irregular times (dropped frames): the fitted value and slope at
    the last sample against numpy's lstsq on the unscaled times, row by row."""
    rng = np.random.default_rng(11)
    b, m = 64, 7
    t = np.sort(rng.uniform(0.0, 0.2, (b, m)), axis=1) + np.arange(m) * 1e-3
    pos = rng.normal(0.0, 1.0, (b, m, 3))
    p, v = estimate_state(torch.tensor(t), torch.tensor(pos), order=(1, 2, 3))
    for i in range(b):
        dt = t[i] - t[i, -1]
        for axis, o in enumerate((1, 2, 3)):
            a = np.stack([dt**k for k in range(o + 1)], 1)
            c = np.linalg.lstsq(a, pos[i, :, axis], rcond=None)[0]
            np.testing.assert_allclose(p[i, axis].item(), c[0], rtol=0, atol=1e-9)
            np.testing.assert_allclose(v[i, axis].item(), c[1], rtol=1e-9, atol=1e-7)


def test_estimate_ball_recovers_a_spinning_ball_on_uneven_stamps() -> None:
    """Synthetic topspin balls (known state and spin), 7 samples at uneven stamps (gaps
    6-30 ms), 1 mm noise: the state at the last sample within 4 stated sigmas, and the
    stated sigmas match the spread over balls; spin across the flight recovered."""
    from ttrl.physics import BallModel
    from ttrl.physics.estimation import estimate_ball
    from ttrl.physics.flight import predict_at

    model = BallModel(lift=0.003)
    g = torch.Generator().manual_seed(0)
    b = 64
    pos = torch.tensor([1.2, 0.0, 1.05], dtype=torch.float64).repeat(b, 1)
    vel = torch.tensor([-5.0, 0.0, 0.8], dtype=torch.float64) + 0.3 * torch.randn(
        b, 3, generator=g, dtype=torch.float64
    )
    spin = torch.tensor([0.0, -150.0, 0.0], dtype=torch.float64) + 40 * torch.randn(
        b, 3, generator=g, dtype=torch.float64
    )
    gaps = 0.006 + 0.024 * torch.rand(b, 6, generator=g, dtype=torch.float64)
    t = torch.cat([torch.zeros(b, 1, dtype=torch.float64), gaps.cumsum(1)], 1)
    truth = predict_at(pos, vel, t, model, spin=spin)
    meas = truth.pos + 1e-3 * torch.randn(truth.pos.shape, generator=g, dtype=torch.float64)
    est = estimate_ball(t, meas, model, spin_mean=(0.0, -150.0, 0.0), spin_std=40.0, noise=1e-3)
    want = torch.cat([truth.pos[:, -1], truth.vel[:, -1], truth.spin[:, -1]], -1)
    got = torch.cat([est.pos, est.vel, est.spin], -1)
    z = (got - want) / est.std
    assert float(z.abs().max()) < 4.5
    # The stated sigmas are right on average (a chi-square over balls and entries).
    assert 0.6 < float(z.pow(2).mean()) < 1.5
    # 7 samples see the spin across the flight better than the prior's 40 rad/s.
    assert float(est.std[:, 8].mean()) < 40.0
    with pytest.raises(ValueError, match=r"^t\b"):
        estimate_ball(t * 1000, meas, model)
