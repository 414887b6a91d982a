"""Spin in the ball physics: the Magnus term and the friction contact against hand formulas
and conservation laws, the spinning flight against scipy, the compiled kernel against the
torch loop, and zero spin against the spinless model."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from ttrl.numerics import reference_path
from ttrl.physics import BallModel, dynamics, predict
from ttrl.physics.flight import predict_at

SPIN_MODEL = BallModel(lift=0.003, spin_decay=0.4, table_friction=0.25)


def _launch(n: int = 32, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    pos = torch.tensor([1.2, 0.0, 1.05], dtype=torch.float64) + 0.05 * torch.randn(
        n, 3, generator=g, dtype=torch.float64
    )
    vel = torch.tensor([-5.0, 0.0, 0.5], dtype=torch.float64) + 0.5 * torch.randn(
        n, 3, generator=g, dtype=torch.float64
    )
    spin = 80.0 * torch.randn(n, 3, generator=g, dtype=torch.float64)
    return pos, vel, spin


def test_magnus_is_lift_times_w_cross_v() -> None:
    g = np.random.default_rng(0)
    v, w = g.normal(0, 5, (20, 3)), g.normal(0, 100, (20, 3))
    got = np.stack(dynamics.magnus_acceleration(*v.T, *w.T, 0.004), 1)
    np.testing.assert_allclose(got, 0.004 * np.cross(w, v), rtol=1e-12)
    # Topspin of a ball flying to -x (w along -y) pushes it down.
    assert dynamics.magnus_acceleration(-5.0, 0.0, 0.0, 0.0, -100.0, 0.0, 0.004)[2] < 0


def _contact(v, w, k=(0.7, 0.7, -0.9), mu=np.inf, r=0.02, inertia=2 / 3):
    inv = 0.0 if np.isinf(mu) else 1.0 / mu
    out = dynamics.contact_bounce(*v, *w, *k, inv, r, inertia)
    return np.array(out[:3]), np.array(out[3:])


def test_zero_spin_without_a_cap_is_eq2() -> None:
    v, w = _contact((3.0, -1.0, -2.5), (0.0, 0.0, 0.0))
    np.testing.assert_allclose(v, [0.7 * 3.0, 0.7 * -1.0, 0.9 * 2.5], rtol=1e-14)


def test_rolling_and_sliding_cases_of_nakashima() -> None:
    """k_t = 0.6 (hollow shell): the contact point ends at rest (rolling); with a small
    mu the tangential impulse is mu (1 + e) |vz| against the slip (sliding)."""
    r = 0.02
    v, w = _contact((4.0, 1.0, -3.0), (10.0, -50.0, 5.0), k=(0.6, 0.6, -0.9))
    slip = (v[0] - r * w[1], v[1] + r * w[0])
    np.testing.assert_allclose(slip, 0.0, atol=1e-12)
    v0, w0 = np.array([4.0, 1.0, -3.0]), np.array([10.0, -50.0, 5.0])
    v, w = _contact(v0, w0, k=(0.6, 0.6, -0.9), mu=0.1)
    u0 = np.array([v0[0] - r * w0[1], v0[1] + r * w0[0]])
    want = v0[:2] - 0.1 * (1 + 0.9) * 3.0 * u0 / np.linalg.norm(u0)
    np.testing.assert_allclose(v[:2], want, rtol=1e-12)
    assert w[2] == w0[2]


@settings(max_examples=200, deadline=None)
@given(
    v=st.tuples(*[st.floats(-8, 8)] * 2, st.floats(-8, -0.01)),
    w=st.tuples(*[st.floats(-300, 300)] * 3),
    kt=st.floats(0.6, 1.0),
    kz=st.floats(-1.0, -0.1),
    mu=st.one_of(st.just(np.inf), st.floats(0.01, 2.0)),
)
def test_contact_keeps_angular_momentum_and_makes_no_energy(v, w, kt, kz, mu) -> None:
    """About the contact point the impulse has no moment: L = I w + m (r n) x v is kept
    (m = 1, I = 2/3 r^2); kinetic energy never grows for k_t in [0.6, 1], |k_z| <= 1."""
    r, inertia = 0.02, 2 / 3
    v0, w0 = np.array(v), np.array(w)
    v1, w1 = _contact(v0, w0, k=(kt, kt, kz), mu=mu, r=r, inertia=inertia)
    n = np.array([0.0, 0.0, r])

    def momentum(vel, spin):
        return inertia * r * r * spin + np.cross(n, vel)

    np.testing.assert_allclose(momentum(v1, w1)[:2], momentum(v0, w0)[:2], atol=1e-9)

    def energy(vel, spin):
        return vel @ vel + inertia * r * r * (spin @ spin)

    assert energy(v1, w1) <= energy(v0, w0) * (1 + 1e-12) + 1e-12


def _spin_rhs(m: BallModel):
    def f(_t, y):
        v, w = y[3:6], y[6:9]
        a = np.array([0, 0, -m.gravity]) - m.drag * np.linalg.norm(v) * v + m.lift * np.cross(w, v)
        return np.concatenate([v, a, -m.spin_decay * w])

    return f


def test_spinning_flight_matches_scipy_before_and_after_the_bounce() -> None:
    """Against solve_ivp of (x, v, w) with Magnus and decay, through the bounce with the
    contact written out here (sliding or rolling, Nakashima et al.)."""
    pos, vel, spin = _launch(4)
    m = SPIN_MODEL
    out = predict(pos, vel, 1.0, 0.01, m, spin=spin)
    r, zc = m.radius, m.contact_height
    for i in range(4):
        y0 = np.concatenate([pos[i], vel[i], spin[i]]).astype(float)

        def hit(_t, y):
            return y[2] - zc

        hit.terminal, hit.direction = True, -1
        sol = solve_ivp(
            _spin_rhs(m), (0, 1.0), y0, rtol=1e-11, atol=1e-12, events=hit, dense_output=True
        )
        tb, yb = sol.t_events[0][0], sol.y_events[0][0]
        v, w = yb[3:6].copy(), yb[6:9].copy()
        u = np.array([v[0] - r * w[1], v[1] + r * w[0]])
        j = -(1 - np.array(m.k_table[:2])) * u
        cap = m.table_friction * (1 - m.k_table[2]) * abs(v[2])
        j *= min(1.0, cap / np.linalg.norm(j))
        v[:2] += j
        v[2] *= m.k_table[2]
        w += np.array([j[1], -j[0], 0.0]) / (m.inertia * r)
        after = solve_ivp(
            _spin_rhs(m), (tb, 1.0), np.concatenate([yb[:3], v, w]), rtol=1e-11, atol=1e-12,
            dense_output=True,
        )  # fmt: skip
        flags = out.bounce[i].nonzero()[:, 0].tolist() + [len(out.t)]
        for k in range(flags[1]):  # up to the second bounce
            tk = float(out.t[k])
            want = sol.sol(tk) if tk < tb else after.sol(tk)
            np.testing.assert_allclose(out.pos[i, k].numpy(), want[:3], atol=1e-6)
            np.testing.assert_allclose(out.spin[i, k].numpy(), want[6:9], atol=1e-4)
        assert bool(out.bounce[i].any())


def test_zero_spin_is_the_spinless_model() -> None:
    """Default model (lift 0): every sample, bounces included, equals the spinless
    prediction; a spin-aware model equals it up to the first bounce and in the bounce's
    velocity (the bounce then gives the ball spin, which the spinless model ignores; the
    zero-spin contact itself is eq. (2): test_zero_spin_without_a_cap_is_eq2)."""
    pos, vel, _ = _launch()
    zero = torch.zeros_like(pos)
    a = predict(pos, vel, 1.5, 0.005, BallModel())
    b = predict(pos, vel, 1.5, 0.005, BallModel(), spin=zero)
    torch.testing.assert_close(b.pos, a.pos, atol=1e-12, rtol=0)
    torch.testing.assert_close(b.vel, a.vel, atol=1e-11, rtol=0)
    assert torch.equal(a.bounce, b.bounce) and float(b.spin.abs().max()) == 0.0
    m = BallModel(lift=0.004)
    c = predict(pos, vel, 1.5, 0.005, m, spin=zero)
    first = a.bounce.int().argmax(1)
    for i in range(pos.shape[0]):
        f = int(first[i])
        torch.testing.assert_close(c.pos[i, :f], a.pos[i, :f], atol=1e-12, rtol=0)
        # Sample f lies up to 5 ms after the bounce: the new spin's Magnus force has
        # acted that long (lift |w| |v| dt ~ 0.004 * 150 * 5 * 0.005 = 0.015 m/s).
        torch.testing.assert_close(c.vel[i, f], a.vel[i, f], atol=0.02, rtol=0)
        assert float(c.spin[i, f].abs().max()) > 10.0  # friction spun it
    # predict_at on the kernel too.
    q = torch.rand(pos.shape[0], 30, dtype=torch.float64)
    s = predict_at(pos, vel, q, BallModel(), spin=zero)
    p = predict_at(pos, vel, q, BallModel())
    torch.testing.assert_close(s.pos, p.pos, atol=2e-6, rtol=0)


@pytest.mark.parametrize("model", [BallModel(), SPIN_MODEL])
def test_kernel_agrees_with_the_torch_loop(model) -> None:
    pos, vel, spin = _launch()
    q = 1.4 * torch.rand(pos.shape[0], 40, dtype=torch.float64)
    fast = predict_at(pos, vel, q, model, spin=spin)
    with reference_path():
        ref = predict_at(pos, vel, q, model, spin=spin, max_step=0.002)
    torch.testing.assert_close(fast.pos, ref.pos, atol=1e-6, rtol=0)
    torch.testing.assert_close(fast.vel, ref.vel, atol=1e-4, rtol=0)
    torch.testing.assert_close(fast.spin, ref.spin, atol=1e-3, rtol=0)


def test_predict_at_matches_predict_on_its_grid_and_checks_times() -> None:
    pos, vel, _ = _launch(8)
    traj = predict(pos, vel, 1.2, 0.001, BallModel(), max_step=0.001)
    idx = torch.randint(0, 1200, (8, 25))
    q = traj.t[idx]
    out = predict_at(pos, vel, q, BallModel())
    rows = torch.arange(8).unsqueeze(1)
    torch.testing.assert_close(out.pos, traj.pos[rows, idx], atol=2e-6, rtol=0)
    with pytest.raises(ValueError, match=r"^times\b.*millisec"):
        predict_at(pos, vel, q * 1000, BallModel())
    with pytest.raises(ValueError, match=r"^times\b"):
        predict_at(pos, vel, -q, BallModel())
    with pytest.raises(ValueError, match=r"^spin\b"):
        predict_at(pos, vel, q, BallModel(), spin=torch.zeros(3, 3, dtype=torch.float64))


def test_racket_contact_with_spin() -> None:
    """Zero spin or a frictionless racket: eq. (2)'s velocity; a ball meeting the back face
    is the mirror image of one meeting the front."""
    g = torch.Generator().manual_seed(0)
    b = 16
    rot = torch.linalg.qr(torch.randn(b, 3, 3, generator=g, dtype=torch.float64))[0]
    rot = rot * torch.linalg.det(rot).sign().view(b, 1, 1)
    ball = torch.randn(b, 3, generator=g, dtype=torch.float64) * 4
    racket = torch.randn(b, 3, generator=g, dtype=torch.float64)
    k = torch.tensor([0.8, 0.8, -0.78], dtype=torch.float64)
    want = dynamics.racket_bounce_velocity(ball, racket, rot, k)
    v, w = dynamics.racket_bounce_spin(
        ball, torch.zeros_like(ball), racket, rot, k, 0.0, 0.02, 2 / 3
    )
    torch.testing.assert_close(v, want)
    spin = 100 * torch.randn(b, 3, generator=g, dtype=torch.float64)
    v, w = dynamics.racket_bounce_spin(ball, spin, racket, rot, torch.tensor([1.0, 1.0, -0.78],
                                       dtype=torch.float64), 0.0, 0.02, 2 / 3)  # fmt: skip
    torch.testing.assert_close(
        v, dynamics.racket_bounce_velocity(ball, racket, rot, k.new_tensor([1.0, 1.0, -0.78]))
    )
    torch.testing.assert_close(w, spin)
    # Mirror: flip the racket's z (and x, to stay a rotation): the same contact seen from
    # the other face gives the same world-frame result.
    flip = torch.diag(torch.tensor([-1.0, 1.0, -1.0], dtype=torch.float64))
    a = dynamics.racket_bounce_spin(ball, spin, racket, rot, k, 2.0, 0.02, 2 / 3)
    c = dynamics.racket_bounce_spin(ball, spin, racket, rot @ flip, k, 2.0, 0.02, 2 / 3)
    torch.testing.assert_close(a[0], c[0])
    torch.testing.assert_close(a[1], c[1])


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(lift=-0.1), "lift"),
        (dict(spin_decay=float("nan")), "spin_decay"),
        (dict(table_friction=0.0), "table_friction"),
        (dict(racket_friction=True), "racket_friction"),
        (dict(inertia=0.0), "inertia"),
    ],
)
def test_model_spin_fields_are_checked(kw, name) -> None:
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        BallModel(**kw)
