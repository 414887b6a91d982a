"""Eq. (3) racket hitting state: our batched LM against scipy.optimize.minimize and closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from ttrl.agents.racket import (
    DEFAULT_FACE_RPY,
    RacketStateBounds,
    face_matrix,
    facing_rotation,
    facing_to_rpy,
    racket_normal,
    solve_racket_state,
)
from ttrl.frames import rpy_to_matrix
from ttrl.physics import racket_bounce

D = math.radians
BOUNDS = RacketStateBounds(
    vel_low=(-1.5, -1.5, -1.5),
    vel_high=(3.0, 1.5, 2.0),
    angle_low=(D(-30), D(-60), D(-30)),
    angle_high=(D(60), D(60), D(30)),
)


FACE = Rotation.from_euler("xyz", DEFAULT_FACE_RPY).as_matrix()


def _rz(t: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ry(t: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _np_rotation(angles: np.ndarray) -> np.ndarray:
    """Independent R(e, a, s) = Rz(a) Ry(-e) R_face Rz(s), R_face from scipy's Rotation."""
    e, a, s = angles
    return _rz(a) @ _ry(-e) @ FACE @ _rz(s)


def _np_cost(x: np.ndarray, b_out, b_in, k, bounds: RacketStateBounds) -> float:
    v, ang = x[:3], x[3:]
    rot = _np_rotation(ang)
    kr = rot @ np.diag(k) @ rot.T
    r = b_out - (np.eye(3) - kr) @ v - kr @ b_in
    return 0.5 * (r @ r + bounds.vel_reg * v @ v + bounds.spin_reg * ang[2] ** 2)


def _cases(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    b_in = torch.stack(
        [
            -4 + torch.randn(n, generator=g),
            0.5 * torch.randn(n, generator=g),
            torch.randn(n, generator=g),
        ],
        -1,
    ).double()
    b_out = torch.stack(
        [
            4 + torch.randn(n, generator=g),
            0.5 * torch.randn(n, generator=g),
            1.5 + torch.randn(n, generator=g),
        ],
        -1,
    ).double()
    return b_out, b_in


@pytest.mark.parametrize("k", [(1.0, 1.0, -0.78), (0.75, 0.9, -0.7)])
def test_matches_scipy_minimize(k: tuple[float, float, float]) -> None:
    n = 14
    b_out, b_in = _cases(n, seed=3)
    # A few rows whose exact solution is outside the velocity box: bounds become active.
    b_out[:4, 0] += 8.0
    vel, ang, _ = solve_racket_state(b_out, b_in, k, BOUNDS)
    lo = np.array([*BOUNDS.vel_low, *BOUNDS.angle_low])
    hi = np.array([*BOUNDS.vel_high, *BOUNDS.angle_high])
    assert (vel.numpy() >= lo[:3] - 1e-12).all() and (vel.numpy() <= hi[:3] + 1e-12).all()
    assert (ang.numpy() >= lo[3:] - 1e-12).all() and (ang.numpy() <= hi[3:] + 1e-12).all()
    rng = np.random.default_rng(0)
    active_rows = 0
    for i in range(n):
        args = (b_out[i].numpy(), b_in[i].numpy(), np.array(k), BOUNDS)
        best = math.inf
        starts = [0.5 * (lo + hi), rng.uniform(lo, hi)]
        for x0 in starts:
            res = minimize(
                _np_cost,
                x0,
                args=args,
                method="L-BFGS-B",
                bounds=list(zip(lo, hi, strict=True)),
                options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 5000},
            )
            best = min(best, res.fun)
        ours = _np_cost(np.concatenate([vel[i].numpy(), ang[i].numpy()]), *args)
        assert ours <= best + 1e-9 + 1e-6 * best, (i, ours, best)
        x = np.concatenate([vel[i].numpy(), ang[i].numpy()])
        active_rows += bool(np.isclose(x, lo).any() or np.isclose(x, hi).any())
    assert active_rows >= 4  # the bound-active cases are really exercised


def test_frictionless_solution_reproduces_ball_out_through_physics() -> None:
    """Interior optimum: the racket state found sends the ball out at bdot_out under eq. (2)."""
    b_out, b_in = _cases(64, seed=7)
    k = (1.0, 1.0, -0.78)
    vel, ang, residual = solve_racket_state(b_out, b_in, k, BOUNDS)
    inside = residual < 1e-3
    assert inside.float().mean() > 0.8
    rot = rpy_to_matrix(facing_to_rpy(ang, face_matrix(DEFAULT_FACE_RPY, ang)))
    out = racket_bounce(b_in, vel, rot, k)
    torch.testing.assert_close(out[inside], b_out[inside], atol=2e-3, rtol=0)
    # The slowest racket: its velocity lies along the normal (tangential speed is useless).
    n = racket_normal(ang)
    tangential = vel - (vel * n).sum(-1, keepdim=True) * n
    assert tangential[inside].norm(dim=-1).max() < 1e-2


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1.4, 1.4), min_size=3, max_size=3))
def test_facing_angles(angles: list[float]) -> None:
    ang = torch.tensor([angles], dtype=torch.float64)
    face = face_matrix(DEFAULT_FACE_RPY, ang)
    rot = facing_rotation(ang, face)[0].numpy()
    e, a, s = angles
    ref = (
        Rotation.from_euler("z", a)
        * Rotation.from_euler("y", -e)
        * Rotation.from_euler("xyz", DEFAULT_FACE_RPY)
        * Rotation.from_euler("z", s)
    )
    np.testing.assert_allclose(rot, ref.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(
        rot[:, 2], [math.cos(a) * math.cos(e), math.sin(a) * math.cos(e), math.sin(e)], atol=1e-12
    )
    # world rpy (HitAction) describes the same rotation
    back = rpy_to_matrix(facing_to_rpy(ang, face))[0].numpy()
    np.testing.assert_allclose(back, rot, atol=1e-9)


def test_bad_inputs() -> None:
    z = torch.zeros(2, 3)
    with pytest.raises(ValueError, match="ball_out"):
        solve_racket_state(torch.zeros(3), z, (1, 1, -0.8), BOUNDS)
    with pytest.raises(ValueError, match="ball_in"):
        solve_racket_state(z, torch.zeros(3, 3), (1, 1, -0.8), BOUNDS)
    with pytest.raises(ValueError, match="k_racket"):
        solve_racket_state(z, z, (1, 1), BOUNDS)
    with pytest.raises(ValueError, match="vel_low"):
        RacketStateBounds((0, 0, 0), (-1, 1, 1), (0, 0, 0), (1, 1, 1))
    # Non-finite rows: finite placeholder, infinite residual, other rows untouched.
    b_out, b_in = _cases(3, seed=1)
    b_out[1, 0] = float("nan")
    vel, ang, res = solve_racket_state(b_out, b_in, (1, 1, -0.78), BOUNDS)
    assert torch.isfinite(vel).all() and torch.isfinite(ang).all()
    assert math.isinf(float(res[1])) and bool(torch.isfinite(res[[0, 2]]).all())
