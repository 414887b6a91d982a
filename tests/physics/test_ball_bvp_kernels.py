"""solve_bvp's compiled CPU kernels (ttrl.physics._fast.bvp) against independent references.

The shots are compared with the torch shots of bvp.py (to round-off), with
finite differences (the sensitivities) and with scipy's solve_ivp (the flight); the
whole-solve kernel with the batched torch state machine it replaces on the CPU (with the
same shots: the same velocities and converged flags bit for bit) on ordinary and
adversarial rows and hypothesis batches, with the torch loop on torch shots (autograd:
round-off apart), and with scipy's root finder on scipy's flight.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _ball_reference import free_flight_end
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import root

from ttrl.numerics import reference_path
from ttrl.physics import BallModel, bvp, solve_bvp
from ttrl.physics._fast import bvp as kernels
from ttrl.physics.bvp import _fly_x, _newton_torch, _shoot_x

MODEL = BallModel()
DTYPES = {torch.float64: np.float64, torch.float32: np.float32}


def kernel_args(p, v, h, model, dtype):
    np_dtype = DTYPES[dtype]
    arrays = (np.ascontiguousarray(a, np_dtype) for a in (p, v, h))
    return (*arrays, kernels.constants(model, dtype, bvp._SLOW))


def torch_shot(p, v, h, steps, model, dtype):
    """The torch shots of bvp.py on component-major tensors: (x [B, 3], S [B, 3, 3], x)."""
    x, v, hv = (torch.tensor(np.ascontiguousarray(a.T), dtype=dtype) for a in (p, v, h[:, None]))
    eye = torch.eye(3, dtype=dtype)[:, :, None]
    xs, sxs = _shoot_x(x, v, hv, eye, steps, model)
    xf = _fly_x(x, v, hv, steps, model)
    return xs.T.numpy(), sxs.permute(2, 0, 1).numpy(), xf.T.numpy()


def shot_rows(n: int, seed: int):
    """Random launches plus adversarial rows: at rest, 1 km/s, NaN, inf, tiny and long steps."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-2.0, 2.0, (n, 3))
    v = rng.normal(0.0, 6.0, (n, 3))
    h = rng.uniform(1e-4, 0.05, n)
    v[0] = 0.0
    v[1] = (1e3, -1e3, 1e3)
    v[2, 1] = np.nan
    v[3, 0] = np.inf
    h[4], h[5] = 1e-9, 1.0
    v[6] = (1e-300, 0.0, 0.0)  # below the 1e-12 floor of the sensitivities' 1/|v|
    return p, v, h


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("steps", [1, 25])
def test_kernel_shots_match_the_torch_shots(dtype, steps) -> None:
    """The kernel's shots against the torch loop's (the reference path) to round-off, NaN
    and inf rows alike."""
    p, v, h = shot_rows(300, seed=0)
    args = kernel_args(p, v, h, MODEL, dtype)
    x, s = kernels.shoot(*args, steps)
    xf = kernels.fly(*args, steps)
    x_ref, s_ref, xf_ref = torch_shot(*args[:3], steps, MODEL, dtype)
    assert x.dtype == s.dtype == DTYPES[dtype] and s.shape == (300, 3, 3)
    tol = {"rtol": 1e-12, "atol": 1e-12} if dtype == torch.float64 else {"rtol": 1e-5, "atol": 1e-5}
    finite = np.isfinite(x_ref).all(-1)
    np.testing.assert_allclose(x[finite], x_ref[finite], **tol)
    np.testing.assert_allclose(s[finite], s_ref[finite], **tol)
    np.testing.assert_allclose(xf[finite], xf_ref[finite], **tol)
    assert (np.isfinite(x).all(-1) == finite).all()
    np.testing.assert_allclose(xf, x, **tol)  # the same flight with or without S
    assert not np.isfinite(x[2:4]).any() and np.isfinite(x[4:7]).all()


def test_kernel_flight_matches_solve_ivp() -> None:
    p, v, _ = shot_rows(40, seed=1)
    t = np.random.default_rng(1).uniform(0.2, 1.5, 40)
    p, v, t = p[7:], v[7:], t[7:]  # the finite, ordinary rows
    x = kernels.fly(*kernel_args(p, v, t / 400, MODEL, torch.float64), 400)
    for i in range(len(p)):
        end = free_flight_end(MODEL, p[i], v[i], t[i])
        np.testing.assert_allclose(x[i], end, rtol=0, atol=1e-8)


def test_kernel_sensitivities_match_finite_differences() -> None:
    """S = dx(T)/dv0 against central differences of the kernel's flight (S is the exact
    derivative of the RK4 map, so only the difference quotient's error remains)."""
    model = BallModel(drag=1.0)  # strong drag: S far from T * I
    p, v, h = shot_rows(30, seed=2)
    p, v, h = p[7:], v[7:], h[7:] * 0 + 0.02
    args = kernel_args(p, v, h, model, torch.float64)
    _, s = kernels.shoot(*args, 40)
    eps = 1e-6
    for j in range(3):
        dv = np.zeros(3)
        dv[j] = eps
        hi = kernels.fly(args[0], args[1] + dv, *args[2:], 40)
        lo = kernels.fly(args[0], args[1] - dv, *args[2:], 40)
        np.testing.assert_allclose(s[:, :, j], (hi - lo) / (2 * eps), rtol=0, atol=1e-7)
    assert np.abs(s - 0.8 * np.eye(3)).max() > 0.05  # the drag terms are exercised


def solve3(a: np.ndarray, r: np.ndarray) -> tuple[bool, np.ndarray]:
    out = np.empty(3)
    ok = kernels._solve3(a.copy(), r.copy(), out)
    return ok, out


def test_solve3_matches_numpy_and_pivots() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        a, r = rng.normal(size=(3, 3)), rng.normal(size=3)
        ok, x = solve3(a, r)
        assert ok
        np.testing.assert_allclose(x, np.linalg.solve(a, r), rtol=1e-9, atol=1e-12)
    # Zero leading pivots need row swaps; without pivoting these would divide by zero.
    perm = np.array([[0.0, 0.0, 2.0], [0.0, 3.0, 1.0], [5.0, 1.0, 0.0]])
    ok, x = solve3(perm, np.array([1.0, 2.0, 3.0]))
    assert ok
    np.testing.assert_allclose(perm @ x, [1.0, 2.0, 3.0], rtol=0, atol=1e-14)
    # A tiny pivot next to a large one: pivoting keeps the solve accurate.
    a = np.array([[1e-18, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    ok, x = solve3(a, np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(x, [1.0, 1.0, 3.0], rtol=1e-12)


def test_torch_solve3_is_the_kernel_solve3_bit_for_bit() -> None:
    """The torch loop's elimination (GPUs, autograd) repeats the kernel's operations."""
    rng = np.random.default_rng(4)
    a = rng.normal(size=(500, 3, 3)) * 10 ** rng.uniform(-8, 8, (500, 1, 1))
    a[:50, 0, 0] = 0.0  # pivoting needed
    a[50:60] = 0.0  # singular
    a[60:70, 2] = a[60:70, 0]  # rank 2
    r = rng.normal(size=(500, 3))
    for dtype, np_dtype in DTYPES.items():
        x, solved = bvp._solve3(torch.tensor(a, dtype=dtype), torch.tensor(r, dtype=dtype))
        for i in range(500):
            out = np.empty(3, np_dtype)
            ok = kernels._solve3(a[i].astype(np_dtype), r[i].astype(np_dtype), out)
            assert bool(solved[i]) == ok, i
            if ok:
                np.testing.assert_array_equal(x[i].numpy(), out)
        assert not bool(solved[50:60].any())
        # A backward-stable solve: residual within a few eps of |a| |x| (float64 residuals).
        xs, a64 = x[100:].double().numpy(), a[100:].astype(np_dtype).astype(np.float64)
        resid = np.abs(np.einsum("nij,nj->ni", a64, xs) - r[100:].astype(np_dtype)).max(-1)
        bound = np.abs(a64).max((1, 2)) * np.abs(xs).max(-1) * np.finfo(np_dtype).eps
        assert (resid <= 16 * bound).all()


def test_solve3_flags_exactly_singular_matrices() -> None:
    for a in (
        np.zeros((3, 3)),
        np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 1.0]]),  # rank 2
        np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]),
    ):
        ok, _ = solve3(a, np.ones(3))
        assert not ok
        assert int(torch.linalg.solve_ex(torch.tensor(a), torch.ones(3, 1).double())[1]) > 0


def torch_loop(start, target, t, model, steps=100, max_iter=20, tol=None):
    """solve_bvp with its batched torch state machine (what GPUs and autograd run), from the
    same guess as solve_bvp's; on the CPU without autograd its shots are the kernel's (so
    the two state machines see the same shots; :func:`test_reference_path_solves_alike`
    runs the torch shots too)."""
    if tol is None:
        tol = 1e-4 if start.dtype == torch.float32 else 1e-6
    h, ft, g = (t / steps).unsqueeze(-1), t.unsqueeze(-1), model.gravity_vector(start)
    vel = (target - start) / ft - 0.5 * g * ft
    corrected = vel + (0.4 * model.drag) * vel.norm(dim=-1, keepdim=True) * vel * ft
    vel = torch.where(torch.isfinite(corrected), corrected, vel)
    return _newton_torch(start, target, h, vel, model, steps, max_iter, tol)


def table_rows(n: int, rng: np.random.Generator):
    start = np.stack(
        [rng.uniform(-1.5, 1.5, n), rng.uniform(-0.8, 0.8, n), rng.uniform(0.8, 1.4, n)], 1
    )
    target = np.stack(
        [rng.uniform(-1.5, 1.5, n), rng.uniform(-0.8, 0.8, n), rng.uniform(0.7, 1.0, n)], 1
    )
    return start, target


def adversarial_case(name: str, n: int = 128):
    rng = np.random.default_rng(CASES.index(name))
    start, target = table_rows(n, rng)
    t, model = rng.uniform(0.1, 1.5, n), MODEL
    if name == "huge drag":
        model = BallModel(drag=5.0)
    elif name == "tiny flight times":
        t = 10 ** rng.uniform(-6, -2, n)
    elif name == "long flight times":
        t = 10 ** rng.uniform(0.5, 2, n)
    elif name == "unreachable targets":
        target = target * 10 ** rng.uniform(0, 6, (n, 1))
    elif name == "target at the start":
        target = start.copy()
    elif name == "no drag":
        model = BallModel(drag=0.0)
    return start, target, t, model


CASES = [
    "ordinary",
    "huge drag",
    "tiny flight times",
    "long flight times",
    "unreachable targets",
    "target at the start",
    "no drag",
]


def assert_same_solution(vel, ok, vel_ref, ok_ref) -> None:
    """Bit for bit: the same converged flags and the same velocities."""
    assert torch.equal(ok, ok_ref)
    assert bool(torch.isfinite(vel).all())
    assert torch.equal(vel, vel_ref), float((vel - vel_ref).abs().max())


def assert_close_solution(vel, ok, vel_ref, ok_ref) -> None:
    """Float64 round-off apart (torch's shots differ from the kernel's in the last bits)."""
    assert torch.equal(ok, ok_ref)
    scale = vel_ref.abs().amax(-1, keepdim=True).clamp_min(1.0)
    assert float(((vel - vel_ref).abs() / scale).max()) < 1e-11


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("steps, max_iter", [(25, 20), (10, 3)])
def test_kernel_solve_matches_the_torch_loop(dtype, case, steps, max_iter) -> None:
    start, target, t, model = adversarial_case(case)
    args = [torch.tensor(a, dtype=dtype) for a in (start, target, t)]
    vel, ok = solve_bvp(*args, model, steps=steps, max_iter=max_iter)
    vel_ref, ok_ref = torch_loop(*args, model, steps, max_iter)
    assert vel.dtype == dtype and ok.dtype == torch.bool
    assert_same_solution(vel, ok, vel_ref, ok_ref)
    if case == "ordinary" and max_iter == 20:
        assert bool(ok.all())
    if case in ("tiny flight times", "unreachable targets"):
        assert 0 < int(ok.sum()) < len(ok)  # both kinds of row in one batch


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 12),
    log_t=st.tuples(st.floats(-4.0, 1.0), st.floats(0.0, 2.0)),
    drag=st.sampled_from([0.0, 0.1414, 1.0, 10.0]),
    spread=st.sampled_from([1.0, 10.0, 1e3]),
    dtype=st.sampled_from([torch.float64, torch.float32]),
    max_iter=st.integers(1, 20),
)
def test_kernel_solve_matches_the_torch_loop_on_random_batches(
    seed, n, log_t, drag, spread, dtype, max_iter
) -> None:
    rng = np.random.default_rng(seed)
    start = rng.normal(0.0, 1.0, (n, 3))
    target = start + rng.normal(0.0, spread, (n, 3))
    t = 10 ** rng.uniform(log_t[0], log_t[0] + log_t[1], n)
    model = BallModel(drag=drag)
    args = [torch.tensor(a, dtype=dtype) for a in (start, target, t)]
    vel, ok = solve_bvp(*args, model, steps=20, max_iter=max_iter)
    vel_ref, ok_ref = torch_loop(*args, model, 20, max_iter)
    assert_same_solution(vel, ok, vel_ref, ok_ref)


@pytest.mark.parametrize("case", ["ordinary", "huge drag", "no drag"])
def test_reference_path_solves_alike(case) -> None:
    """solve_bvp on the reference path (torch shots and loop) against the kernel: the same
    converged rows, velocities to round-off."""
    start, target, t, model = adversarial_case(case)
    args = [torch.tensor(a) for a in (start, target, t)]
    vel, ok = solve_bvp(*args, model, steps=25)
    with reference_path():
        vel_ref, ok_ref = solve_bvp(*args, model, steps=25)
    assert int(ok.sum()) > (len(ok) // 2 if case == "ordinary" else 0)
    assert_close_solution(vel, ok, vel_ref, ok_ref)


def test_kernel_solve_matches_scipy_root_on_scipy_flights() -> None:
    """Velocities from scipy's root finder on solve_ivp's flight (both independent of ttrl):
    the kernel's (400 RK4 steps) are the same to the discretisation error."""
    rng = np.random.default_rng(5)
    start, target = table_rows(6, rng)
    t = rng.uniform(0.3, 1.2, 6)
    model = BallModel(drag=0.5)
    vel, ok = solve_bvp(
        torch.tensor(start), torch.tensor(target), torch.tensor(t), model, steps=400, tol=1e-9
    )
    assert bool(ok.all())
    for i in range(6):
        guess = (target[i] - start[i]) / t[i]
        sol = root(lambda v, i=i: free_flight_end(model, start[i], v, t[i]) - target[i], guess)
        assert sol.success
        np.testing.assert_allclose(vel[i].numpy(), sol.x, rtol=0, atol=1e-7)


def test_empty_batch() -> None:
    empty = torch.zeros(0, 3, dtype=torch.float64)
    vel, ok = solve_bvp(empty, empty, torch.zeros(0, dtype=torch.float64), MODEL)
    assert vel.shape == (0, 3) and ok.shape == (0,)


def test_inputs_that_require_grad_under_no_grad_take_the_kernel() -> None:
    """Under ``torch.no_grad`` there is no graph to keep: the kernel runs (no numpy error
    on tensors that require grad) and gives the torch loop's solution."""
    start, target = table_rows(8, np.random.default_rng(7))
    args = [torch.tensor(a) for a in (start, target, np.full(8, 0.5))]
    grad_start = args[0].clone().requires_grad_(True)
    with torch.no_grad():
        vel, ok = solve_bvp(grad_start, *args[1:], MODEL)
    assert not vel.requires_grad
    vel_ref, ok_ref = solve_bvp(grad_start, *args[1:], MODEL)  # the torch loop
    assert vel_ref.requires_grad
    assert_close_solution(vel, ok, vel_ref.detach(), ok_ref)
