"""The ball dynamics written once (ttrl.physics.dynamics), and that every consumer uses it.

The functions are checked against hand formulas of eq. (1) and (2) and against autograd;
the last test adds a force term by replacing ONE function and checks that prediction, the
BVP, fitting, the hit-point search and both simulators move as that force says (against
scipy's solve_ivp of the changed equation, or the displacement the force implies).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from ttrl.numerics import use_fast
from ttrl.physics import BallModel, dynamics, fit_parameters, predict, solve_bvp
from ttrl.physics.fitting import synthetic_trajectories

MODEL = BallModel()
# A constant extra acceleration [m/s^2] (a steady wind; its velocity derivative is 0, so
# the BVP's sensitivities stay exact with it).
WIND = (0.8, -0.6, 0.5)


def test_acceleration_is_eq1() -> None:
    rng = np.random.default_rng(0)
    v = rng.normal(0.0, 5.0, (50, 3))
    speed = np.linalg.norm(v, axis=1, keepdims=True)
    want = np.array([0.0, 0.0, -MODEL.gravity]) - MODEL.drag * speed * v
    got = dynamics.ball_acceleration(torch.tensor(v), MODEL).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-14)
    # Floats (the PyBullet world's per-step call) give the same numbers.
    a = dynamics.acceleration(*v[3], MODEL.gravity, MODEL.drag)
    np.testing.assert_allclose(a, want[3], rtol=1e-14, atol=1e-14)


def test_tangent_is_the_derivative_of_the_force() -> None:
    """force_acceleration_tangent is J s with J = d force / d v (autograd), at random and
    tiny speeds."""
    rng = np.random.default_rng(1)
    v = torch.tensor(rng.normal(0.0, 5.0, (20, 3)))
    v[0] = torch.tensor([1e-3, -2e-3, 0.0])
    s = torch.tensor(rng.normal(0.0, 1.0, (20, 3)))

    def force(x: torch.Tensor) -> torch.Tensor:
        return torch.stack(dynamics.force_acceleration(*x, 0.7))

    for i in range(20):
        jac = torch.autograd.functional.jacobian(force, v[i])
        got = torch.stack(dynamics.force_acceleration_tangent(*v[i], *s[i], 0.7))
        torch.testing.assert_close(got, jac @ s[i], rtol=1e-12, atol=1e-12)
    zero = dynamics.force_acceleration_tangent(0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 0.7)
    assert all(np.isfinite(zero)) and zero == (0.0, 0.0, 0.0)  # at rest: no drag, no NaN


def test_force_bound_holds() -> None:
    rng = np.random.default_rng(2)
    v = torch.tensor(rng.normal(0.0, 8.0, (2000, 3)))
    speed = v.norm(dim=-1)
    f = torch.stack(dynamics.force_acceleration(*v.T, MODEL.drag), -1).norm(dim=-1)
    assert bool((f <= dynamics.force_acceleration_bound(speed, MODEL.drag) * (1 + 1e-12)).all())
    a = dynamics.ball_acceleration(v, MODEL).norm(dim=-1)
    assert bool((a <= dynamics.acceleration_bound(speed, MODEL) * (1 + 1e-12)).all())


def test_bounce_maps_are_eq2() -> None:
    k = MODEL.k_table
    assert dynamics.table_bounce(1.0, -2.0, -3.0, *k) == (k[0], -2.0 * k[1], -3.0 * k[2])
    # The racket map with R = I and v = 0 is the table's with k_racket.
    b = torch.tensor([[1.0, -2.0, -3.0]], dtype=torch.float64)
    out = dynamics.racket_bounce_velocity(
        b, torch.zeros_like(b), torch.eye(3, dtype=torch.float64)[None], torch.tensor(k)
    )
    torch.testing.assert_close(out[0], torch.tensor([k[0], -2.0 * k[1], -3.0 * k[2]]).double())


def _wind_rhs(model: BallModel, wind):
    """Eq. (1) plus ``wind``, written again for scipy."""
    g = np.array([0.0, 0.0, -model.gravity]) + np.asarray(wind)

    def f(_t: float, y: np.ndarray) -> np.ndarray:
        v = y[3:]
        return np.concatenate([v, g - model.drag * np.linalg.norm(v) * v])

    return f


def _fly(model: BallModel, p: np.ndarray, v: np.ndarray, t: float, wind=WIND) -> np.ndarray:
    sol = solve_ivp(_wind_rhs(model, wind), (0.0, t), np.r_[p, v], rtol=1e-11, atol=1e-13)
    return sol.y[:3, -1]


@pytest.fixture
def wind(monkeypatch: pytest.MonkeyPatch) -> None:
    """Drag plus WIND: one function of ttrl.physics.dynamics replaced."""
    drag_only = dynamics.force_acceleration

    def with_wind(vx, vy, vz, drag):
        fx, fy, fz = drag_only(vx, vy, vz, drag)
        return fx + WIND[0], fy + WIND[1], fz + WIND[2]

    monkeypatch.setattr(dynamics, "force_acceleration", with_wind)


def _launch() -> tuple[torch.Tensor, torch.Tensor]:
    pos = torch.tensor([[1.5, 0.2, 1.05], [1.4, -0.3, 1.0]], dtype=torch.float64)
    vel = torch.tensor([[-5.0, -0.3, 0.9], [-4.5, 0.4, 1.2]], dtype=torch.float64)
    return pos, vel


def test_a_force_term_in_one_function_reaches_every_consumer(wind) -> None:
    """The done-test of issue 12: with ``force_acceleration`` replaced, predict, solve_bvp,
    fit_parameters, the hit-point search and both simulators' ball flights follow it."""
    assert not use_fast()  # a replaced kernel source: every consumer on the reference path
    pos, vel = _launch()
    t = 0.3  # before the first bounce

    # predict: the flight of the changed equation (scipy).
    traj = predict(pos, vel, t, 0.01, MODEL)
    for i in range(2):
        want = _fly(MODEL, pos[i].numpy(), vel[i].numpy(), t)
        np.testing.assert_allclose(traj.pos[i, -1].numpy(), want, rtol=0, atol=1e-7)

    # solve_bvp: its launch velocity reaches the target under the changed equation.
    target = torch.tensor([[-0.5, 0.1, 0.9], [-0.3, -0.2, 0.85]], dtype=torch.float64)
    ft = torch.tensor([0.45, 0.5], dtype=torch.float64)
    v0, ok = solve_bvp(pos, target, ft, MODEL, steps=200)
    assert bool(ok.all())
    for i in range(2):
        end = _fly(MODEL, pos[i].numpy(), v0[i].numpy(), float(ft[i]))
        np.testing.assert_allclose(end, target[i].numpy(), rtol=0, atol=1e-5)

    # Both simulators: the observed flight moves as scipy's flights with and without the
    # wind say (about 1/2 w t^2: 2-4 cm), against the same simulator without it.
    from ttrl.envs.config import EnvConfig
    from ttrl.envs.launch import Launch
    from ttrl.envs.pybullet_sim import PyBulletSimulator
    from ttrl.envs.torch_sim import TorchSimulator
    from ttrl.kinematics import Arm

    arm, cfg = Arm.default(), EnvConfig()
    launch = Launch(pos, vel, torch.zeros_like(pos), torch.ones(2, dtype=torch.float64))
    times = torch.full((2, 1), t, dtype=torch.float64)
    shift = np.stack(
        [
            _fly(MODEL, pos[i].numpy(), vel[i].numpy(), t)
            - _fly(MODEL, pos[i].numpy(), vel[i].numpy(), t, wind=(0.0, 0.0, 0.0))
            for i in range(2)
        ]
    )
    for make in (TorchSimulator, PyBulletSimulator):
        sim = make(arm, MODEL, cfg)
        with_wind = sim.observe(launch, times)[:, 0].numpy()
        sim.close()
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(dynamics, "force_acceleration", _DRAG_ONLY)
            sim = make(arm, MODEL, cfg)
            without = sim.observe(launch, times)[:, 0].numpy()
            sim.close()
        np.testing.assert_allclose(with_wind - without, shift, rtol=0, atol=2e-4)


_DRAG_ONLY = dynamics.force_acceleration


def test_a_force_term_moves_the_fit_and_the_hit_point(monkeypatch: pytest.MonkeyPatch) -> None:
    """fit_parameters and the hit-point search read the changed equation too: the same
    observed flights fit a different drag, the same ball state gives a different hit."""
    from ttrl.agents.hit_point import select_hit_point
    from ttrl.kinematics import Arm

    data = synthetic_trajectories(3, MODEL, noise=0.0, seed=3)
    arm = Arm.default()
    pos, vel = _launch()
    before_fit = fit_parameters(data, MODEL).model
    before_hit = select_hit_point(pos, vel, arm, arm.home, MODEL)
    drag_only = dynamics.force_acceleration

    def with_wind(vx, vy, vz, drag):
        fx, fy, fz = drag_only(vx, vy, vz, drag)
        return fx + WIND[0], fy + WIND[1], fz + WIND[2]

    monkeypatch.setattr(dynamics, "force_acceleration", with_wind)
    after_fit = fit_parameters(data, MODEL).model
    after_hit = select_hit_point(pos, vel, arm, arm.home, MODEL)
    assert abs(before_fit.drag - MODEL.drag) < 0.01  # noise-free data of MODEL
    assert abs(after_fit.drag - before_fit.drag) > 0.02
    assert bool(before_hit.valid.all()) and bool(after_hit.valid.all())
    assert float((after_hit.pos - before_hit.pos).norm(dim=-1).min()) > 1e-3


def test_kernel_caches_are_dropped_when_a_source_module_changes(monkeypatch) -> None:
    """numba keys a cached kernel on its own bytecode only: refresh_kernel_caches flushes
    the kernels of a module whose kernel-source modules (here dynamics.py) changed."""
    import os

    from ttrl.numerics import dispatch
    from ttrl.physics._fast import flight as fast_flight

    kernel = fast_flight.integrate
    flushed: list[int] = []
    monkeypatch.setattr(kernel._cache, "flush", lambda: flushed.append(1))
    ns = {"__name__": "phys_test_refresh", "integrate": kernel, "f": dynamics.acceleration}
    stamp = os.path.join(kernel._cache.cache_path, "phys_test_refresh.sources")
    with open(stamp, "w") as f:
        f.write("an older dynamics.py")
    try:
        dispatch.refresh_kernel_caches(ns)
        assert flushed == [1]
        dispatch.refresh_kernel_caches(ns)  # the stamp now matches: nothing more
        assert flushed == [1]
    finally:
        os.remove(stamp)
