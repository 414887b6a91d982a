"""solve_bvp (phi_bvp): round trips through independent integrators, and converged flags."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _ball_reference import free_flight_end

from ttrl.physics import BallModel, predict, solve_bvp

MODEL = BallModel()


def hit_to_target(n: int, seed: int):
    """Hit points over the robot's half, targets over the opponent's half, 0.3-1.2 s."""
    rng = np.random.default_rng(seed)
    start = np.stack(
        [rng.uniform(-1.5, -0.8, n), rng.uniform(-0.6, 0.6, n), rng.uniform(0.9, 1.3, n)], 1
    )
    target = np.stack(
        [rng.uniform(0.3, 1.3, n), rng.uniform(-0.7, 0.7, n), rng.uniform(0.8, 0.9, n)], 1
    )
    return start, target, rng.uniform(0.3, 1.2, n)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_round_trip_through_solve_ivp(dtype: torch.dtype) -> None:
    start, target, t = hit_to_target(24, seed=0)
    vel, ok = solve_bvp(
        torch.tensor(start, dtype=dtype),
        torch.tensor(target, dtype=dtype),
        torch.tensor(t, dtype=dtype),
        MODEL,
    )
    assert vel.dtype == dtype and vel.shape == (24, 3) and ok.shape == (24,)
    assert bool(ok.all())
    for i in range(24):
        end = free_flight_end(MODEL, start[i], vel[i].double().numpy(), t[i])
        # The bound is 1 mm; float64 Newton gets to the micrometre.
        bound = 1e-5 if dtype == torch.float64 else 1e-3
        assert np.linalg.norm(end - target[i]) < bound, (i, np.linalg.norm(end - target[i]))


def test_round_trip_through_predict() -> None:
    """Launch with the returned velocity through ttrl's own predictor (no bounce on the way:
    the arcs stay above the table top)."""
    start, target, t = hit_to_target(8, seed=1)
    vel, ok = solve_bvp(torch.tensor(start), torch.tensor(target), torch.tensor(t), MODEL)
    assert bool(ok.all())
    for i in range(8):
        traj = predict(torch.tensor(start[i : i + 1]), vel[i : i + 1], t[i], t[i] / 200, MODEL)
        assert not bool(traj.bounce.any())
        assert abs(float(traj.t[-1]) - t[i]) < 1e-12
        assert np.linalg.norm(traj.pos[0, -1].numpy() - target[i]) < 1e-5


def test_no_drag_gives_the_ballistic_formula() -> None:
    model = BallModel(drag=0.0)
    start, target, t = hit_to_target(16, seed=2)
    vel, ok = solve_bvp(torch.tensor(start), torch.tensor(target), torch.tensor(t), model)
    g = np.array([0.0, 0.0, -model.gravity])
    expected = (target - start) / t[:, None] - 0.5 * g * t[:, None]
    assert bool(ok.all())
    np.testing.assert_allclose(vel.numpy(), expected, atol=1e-9)


def test_drag_needs_a_faster_launch() -> None:
    """With drag the ball must leave faster than the drag-free solution (sanity of sign)."""
    start, target, t = hit_to_target(16, seed=3)
    args = (torch.tensor(start), torch.tensor(target), torch.tensor(t))
    v_drag, _ = solve_bvp(*args, MODEL)
    v_free, _ = solve_bvp(*args, BallModel(drag=0.0))
    assert bool((v_drag.norm(dim=-1) > v_free.norm(dim=-1)).all())


def test_unreachable_rows_are_flagged_not_raised() -> None:
    """A 1 ms flight over 2.5 m needs 2.5 km/s: that row is not converged, the others are,
    and the batch returns finite velocities throughout."""
    start, target, t = hit_to_target(4, seed=4)
    t = t.copy()
    t[2] = 1e-3
    vel, ok = solve_bvp(torch.tensor(start), torch.tensor(target), torch.tensor(t), MODEL)
    assert ok.tolist() == [True, True, False, True]
    assert bool(torch.isfinite(vel).all())
    for i in (0, 1, 3):
        end = free_flight_end(MODEL, start[i], vel[i].numpy(), t[i])
        assert np.linalg.norm(end - target[i]) < 1e-5


def test_few_iterations_are_reported_as_not_converged() -> None:
    start, target, t = hit_to_target(4, seed=5)
    args = (torch.tensor(start), torch.tensor(target), torch.tensor(t), MODEL)
    _, ok = solve_bvp(*args, max_iter=1, tol=1e-12)
    assert not bool(ok.any())
    vel, ok = solve_bvp(*args)
    assert bool(ok.all())


OK3 = torch.zeros(2, 3, dtype=torch.float64)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(start=torch.full((2, 3), float("nan"), dtype=torch.float64)), "start"),
        (dict(target=torch.ones(2, 2, dtype=torch.float64)), "target"),
        (dict(target=torch.ones(3, 3, dtype=torch.float64)), "target"),
        (dict(flight_time=torch.tensor([0.5, 0.0], dtype=torch.float64)), "flight_time"),
        (dict(flight_time=torch.tensor([0.5, float("inf")], dtype=torch.float64)), "flight_time"),
        (dict(flight_time=torch.tensor([0.5, 0.5])), "flight_time"),  # float32 vs float64
        (dict(flight_time=torch.ones(2, 1, dtype=torch.float64)), "flight_time"),
        (dict(start=OK3.half(), target=OK3.half() + 1, flight_time=torch.ones(2).half()), "start"),
        (dict(model=None), "model"),
        (dict(tol=-1.0), "tol"),
        (dict(steps=0), "steps"),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(kwargs, name) -> None:
    args = dict(
        start=OK3,
        target=OK3 + 1.0,
        flight_time=torch.tensor([0.5, 0.5], dtype=torch.float64),
        model=MODEL,
    )
    args.update(kwargs)
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        solve_bvp(**args)


def test_torch_path_matches_the_numpy_path() -> None:
    """With a start that requires grad the shooting runs in torch (as on a GPU): the same
    velocities as the CPU numpy path, and a gradient that flows."""
    start, target, t = (torch.tensor(x) for x in hit_to_target(16, seed=3))
    vel_np, ok_np = solve_bvp(start, target, t, MODEL)
    start_g = start.clone().requires_grad_(True)
    vel_t, ok_t = solve_bvp(start_g, target, t, MODEL)
    assert torch.equal(ok_t, ok_np) and bool(ok_t.all())
    torch.testing.assert_close(vel_t.detach(), vel_np, atol=1e-9, rtol=0)
    assert vel_t.requires_grad  # the returned iterate carries the start's graph
    vel_t.sum().backward()
    assert start_g.grad is not None and bool(start_g.grad.isfinite().all())


def test_strong_drag_long_flights_still_converge() -> None:
    """Four times the drag and up to 2 s of flight: the chord steps contract slowly there,
    so rows refresh their sensitivities; all converge, and scipy's free flight from the
    returned velocities lands on the targets."""
    model = BallModel(drag=4 * MODEL.drag)
    start, target, t = hit_to_target(32, seed=8)
    t = np.linspace(0.3, 2.0, 32)
    args = (torch.tensor(start), torch.tensor(target), torch.tensor(t), model)
    vel, ok = solve_bvp(*args, steps=400)  # 5 ms steps: the discrete flight is scipy's
    assert bool(ok.all())
    for i in range(32):
        end = free_flight_end(model, start[i], vel[i].numpy(), t[i])
        np.testing.assert_allclose(end, target[i], atol=1e-5)


def test_flight_without_sensitivities_is_the_same_flight() -> None:
    from ttrl.physics.bvp import _shoot

    start, target, t = (torch.tensor(x) for x in hit_to_target(16, seed=9))
    vel = (target - start) / t[:, None]
    h = (t / 40).unsqueeze(-1)
    x_s, sx = _shoot(start, vel, h, 40, MODEL)
    x_p, none = _shoot(start, vel, h, 40, MODEL, sensitivities=False)
    assert none is None and sx.shape == (16, 3, 3)
    assert torch.equal(x_s, x_p)
