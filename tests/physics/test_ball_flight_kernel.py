"""predict's compiled CPU kernel (ttrl/physics/_fast/flight.py) against the torch loop.

The torch loop (``flight._integrate``, the accelerator and autograd path) is an independent
implementation of the same algorithm: vectorised over balls, torch's fused operators, a
gather/scatter of the crossing columns. The kernel runs per-ball scalar code (its plain
steps vectorised over blocks of balls). Both are also checked against scipy's
``solve_ivp`` in test_ball_flight.py (predict on the CPU without autograd is the kernel).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _ball_reference import reference_trajectory
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ttrl.frames import Table
from ttrl.physics import BallModel, predict
from ttrl.physics import flight as flight_mod

MODEL = BallModel()
HORIZON = 1.5
# (dt, substeps, max_step): the simulators' 20 ms steps, the default 10 ms, several samples
# per step, several steps per sample, explicit substeps.
CONFIGS = [
    (1 / 200, None, flight_mod.COARSE_STEP),
    (1 / 200, None, flight_mod.MAX_STEP),
    (0.001, None, flight_mod.MAX_STEP),
    (1 / 63, None, flight_mod.MAX_STEP),
    (0.01, 2, flight_mod.MAX_STEP),
]


def mixed_states(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A quarter each: serves towards the robot (1-3 bounces), slow balls just above the
    table (many bounces, then hops within a step and rest), balls leaving over the sides
    (crossing the plane off the footprint), and random states."""
    rng = np.random.default_rng(seed)
    k = n // 4
    u = rng.uniform
    serve_p = np.stack([u(0.8, 1.6, k), u(-0.5, 0.5, k), u(0.9, 1.3, k)], 1)
    serve_v = np.stack([u(-7, -3, k), u(-1, 1, k), u(-1, 2, k)], 1)
    slow_p = np.stack([u(-1.2, 1.2, k), u(-0.6, 0.6, k), u(0.785, 0.85, k)], 1)
    slow_v = np.stack([u(-0.8, 0.8, k), u(-0.5, 0.5, k), u(-0.5, 0.5, k)], 1)
    side = np.where(rng.random(k) < 0.5, -1.0, 1.0)
    off_p = np.stack([u(-1.0, 1.0, k), u(-0.5, 0.5, k), u(0.9, 1.2, k)], 1)
    off_v = np.stack([u(-6, 6, k), side * u(2.5, 4, k), u(-1, 1, k)], 1)
    m = n - 3 * k
    rand_p = np.stack([u(-1.6, 1.6, m), u(-0.9, 0.9, m), u(0.79, 1.5, m)], 1)
    rand_v = np.stack([u(-8, 8, m), u(-3, 3, m), u(-4, 4, m)], 1)
    return (
        np.concatenate([serve_p, slow_p, off_p, rand_p]),
        np.concatenate([serve_v, slow_v, off_v, rand_v]),
    )


def torch_path(p, v, horizon, dt, substeps=None, max_step=flight_mod.MAX_STEP):
    """The torch loop of predict (CPU, gather/scatter of the crossing balls)."""
    n_out = math.floor(horizon / dt + 1e-9) + 1
    schedule = flight_mod._schedule(n_out, dt, substeps, max_step)
    return flight_mod._integrate(p, v, n_out, dt, schedule, MODEL, sync_free=False)


P_MIXED, V_MIXED = mixed_states(170, seed=11)  # not a multiple of the kernel's block


def test_mixed_batch_covers_every_branch() -> None:
    """The batch below has balls with 0, 1-3 and many bounces, balls at rest on the table
    (hops within a step) and balls passing the plane off the footprint."""
    traj = predict(torch.tensor(P_MIXED), torch.tensor(V_MIXED), HORIZON, 1 / 200, MODEL)
    n = traj.bounce.sum(1)
    at_rest = (traj.vel[:, -1] == 0).all(-1)
    off = (traj.pos[:, -1, 2] < MODEL.table.height) & (n == 0)
    assert int((n == 0).sum()) >= 10 and int(((n >= 1) & (n <= 3)).sum()) >= 40
    assert int((n >= 10).sum()) >= 5 and int(at_rest.sum()) >= 10 and int(off.sum()) >= 20


@pytest.mark.parametrize("dt, substeps, max_step", CONFIGS)
def test_kernel_matches_torch_path_float64(dt, substeps, max_step) -> None:
    p, v = torch.tensor(P_MIXED), torch.tensor(V_MIXED)
    got = predict(p, v, HORIZON, dt, MODEL, substeps=substeps, max_step=max_step)
    ref = torch_path(p, v, HORIZON, dt, substeps, max_step)
    assert torch.equal(got.t, ref.t)
    assert torch.equal(got.bounce, ref.bounce)
    torch.testing.assert_close(got.pos, ref.pos, rtol=0, atol=1e-12)
    # 1e-11 m/s where a ball comes to rest (v jumps to 0 at the end of its hops).
    torch.testing.assert_close(got.vel, ref.vel, rtol=0, atol=1e-10)


@pytest.mark.parametrize("dt, substeps, max_step", CONFIGS)
def test_kernel_matches_torch_path_float32(dt, substeps, max_step) -> None:
    """float32: both paths round each operation to float32, in different groupings (torch's
    fused ``addcmul``), so they agree to a few float32 ulps on the positions. Balls with
    many bounces may flag a late hop one sample apart; those with fewer than 10 (every flight
    the simulators and agents read bounces at most 3 times) flag the same samples."""
    p, v = torch.tensor(P_MIXED, dtype=torch.float32), torch.tensor(V_MIXED, dtype=torch.float32)
    got = predict(p, v, HORIZON, dt, MODEL, substeps=substeps, max_step=max_step)
    ref = torch_path(p, v, HORIZON, dt, substeps, max_step)
    assert got.pos.dtype == got.vel.dtype == got.t.dtype == torch.float32
    torch.testing.assert_close(got.pos, ref.pos, rtol=0, atol=2e-5)
    few = ref.bounce.sum(1) < 10
    assert int(few.sum()) >= 100
    assert torch.equal(got.bounce[few], ref.bounce[few])
    torch.testing.assert_close(got.vel[few], ref.vel[few], rtol=0, atol=1e-3)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("resolve", [0, 1, "per-ball"])
@pytest.mark.parametrize("dt, max_step", [(1 / 200, flight_mod.COARSE_STEP), (1 / 200, 0.01)])
def test_resolve_matches_torch_path_until_the_unresolved_bounce(
    dtype, resolve, dt, max_step
) -> None:
    """``resolve = r``: the first ``r + 1`` bounces of the fully resolved torch path are
    flagged, no later one; the states before the unresolved bounce are the torch path's
    (up to the Hermite samples of its step, taken on the plain step instead of the flight
    split at the crossing: up to ~3e-8 m for fast balls in 20 ms steps; the same for a
    crossing just off the footprint, which a ball past its resolved bounces takes as the
    plain step); balls with at most ``r`` bounces match throughout."""
    p, v = torch.tensor(P_MIXED, dtype=dtype), torch.tensor(V_MIXED, dtype=dtype)
    if resolve == "per-ball":
        resolve = torch.as_tensor(np.random.default_rng(3).integers(0, 4, len(p)))
    left = torch.as_tensor(resolve).expand(len(p))
    got = predict(p, v, HORIZON, dt, MODEL, max_step=max_step, resolve=resolve)
    ref = torch_path(p, v, HORIZON, dt, None, max_step)
    tol = 1e-7 if dtype == torch.float64 else 2e-5
    cut = 0
    for i in range(len(p)):
        flags = ref.bounce[i].nonzero()[:, 0]
        r = int(left[i])
        if dtype == torch.float32 and len(flags) >= 10:
            continue  # late hops may be flagged a sample apart in float32 (see above)
        want = torch.zeros_like(ref.bounce[i])
        want[flags[: r + 1]] = True
        assert torch.equal(got.bounce[i], want), (i, r, flags, got.bounce[i].nonzero())
        end = int(flags[r]) if len(flags) > r else got.pos.shape[1]
        cut += end < got.pos.shape[1]
        torch.testing.assert_close(got.pos[i, :end], ref.pos[i, :end], rtol=0, atol=tol)
    assert cut >= 25  # many balls met an unresolved bounce


def test_unresolved_ball_passes_the_plane_and_flags_nothing_more() -> None:
    """After its unresolved bounce a ball on the CPU passes through the table (free flight,
    against scipy without events) and no later crossing is flagged."""
    p0, v0 = np.array([[1.0, 0.1, 1.0]]), np.array([[-4.0, 0.0, 0.0]])
    traj = predict(torch.tensor(p0), torch.tensor(v0), HORIZON, 1 / 200, MODEL, resolve=0)
    assert int(traj.bounce.sum()) == 1
    free = BallModel(table=Table(length=1e-9, width=1e-9))  # no footprint: no bounce
    rp, _, tb = reference_trajectory(free, p0[0], v0[0], traj.t.numpy())
    assert tb == []
    np.testing.assert_allclose(traj.pos[0].numpy(), rp, atol=1e-6)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    balls=st.lists(
        st.tuples(
            st.floats(-1.8, 1.8),
            st.floats(-1.0, 1.0),
            st.floats(0.79, 1.5),
            st.floats(-8, 8),
            st.floats(-4, 4),
            st.floats(-4, 4),
        ),
        min_size=1,
        max_size=6,
    ),
    config=st.sampled_from(CONFIGS),
    resolve=st.sampled_from([None, 0, 2]),
)
def test_kernel_and_torch_path_agree_on_random_states(balls, config, resolve) -> None:
    dt, substeps, max_step = config
    state = torch.tensor(balls, dtype=torch.float64)
    p, v = state[:, :3].contiguous(), state[:, 3:].contiguous()
    got = predict(p, v, 1.0, dt, MODEL, substeps=substeps, max_step=max_step, resolve=resolve)
    ref = torch_path(p, v, 1.0, dt, substeps, max_step)
    if resolve is None:  # the same trajectory to round-off
        assert torch.equal(got.bounce, ref.bounce)
        torch.testing.assert_close(got.pos, ref.pos, rtol=0, atol=1e-12)
        torch.testing.assert_close(got.vel, ref.vel, rtol=0, atol=1e-9)
        return
    for i in range(len(balls)):  # see test_resolve_matches_torch_path_until_the_unresolved_bounce
        flags = ref.bounce[i].nonzero()[:, 0]
        assert got.bounce[i].nonzero()[:, 0].tolist() == flags[: resolve + 1].tolist()
        end = int(flags[resolve]) if len(flags) > resolve else got.pos.shape[1]
        torch.testing.assert_close(got.pos[i, :end], ref.pos[i, :end], rtol=0, atol=1e-7)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_zero_balls(dtype) -> None:
    p = torch.zeros(0, 3, dtype=dtype)
    for resolve in (None, 1, torch.zeros(0, dtype=torch.int64)):
        traj = predict(p, p, 0.5, 0.01, MODEL, resolve=resolve)
        assert traj.pos.shape == traj.vel.shape == (0, 51, 3) and traj.bounce.shape == (0, 51)
        assert traj.pos.dtype == dtype and traj.t.shape == (51,)


def test_cpu_predict_runs_the_kernel(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without autograd on the CPU predict is the kernel (so test_ball_flight.py's scipy
    comparisons test it), also for inputs that require grad under ``no_grad`` and for
    non-contiguous inputs; with autograd it is the torch loop."""
    calls = []
    kernel = flight_mod.fast.integrate
    monkeypatch.setattr(flight_mod.fast, "integrate", lambda *a: calls.append(1) or kernel(*a))
    p = torch.tensor(P_MIXED[:8])
    v = torch.tensor(V_MIXED[:8]).T.contiguous().T  # column-major
    ref = predict(p, v, 0.5, 0.01, MODEL)
    assert len(calls) == 1
    vg = v.clone().requires_grad_(True)
    with torch.no_grad():
        traj = predict(p, vg, 0.5, 0.01, MODEL)
    assert len(calls) == 2 and torch.equal(traj.pos, ref.pos)
    traj = predict(p, vg, 0.5, 0.01, MODEL)
    assert len(calls) == 2 and traj.pos.requires_grad
    torch.testing.assert_close(traj.pos.detach(), ref.pos, rtol=0, atol=1e-12)


@pytest.mark.parametrize("resolve", [None, 0, 2])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_ball_resting_on_the_table_is_never_flagged(resolve, dtype) -> None:
    """A ball lying on the table (its bottom on the top, at rest or rolling slowly) meets
    the plane every step at a speed below the rest threshold: it stays on the table and no
    bounce is flagged, also for balls past their resolved bounces."""
    zc = MODEL.contact_height
    p = torch.tensor([[0.3, 0.1, zc], [-0.5, 0.2, zc]], dtype=dtype)
    v = torch.tensor([[0.0, 0.0, 0.0], [0.05, -0.02, 0.0]], dtype=dtype)
    got = predict(p, v, 1.0, 1 / 200, MODEL, max_step=flight_mod.COARSE_STEP, resolve=resolve)
    ref = torch_path(p, v, 1.0, 1 / 200, None, flight_mod.COARSE_STEP)
    assert not bool(got.bounce.any()) and not bool(ref.bounce.any())
    if resolve is None:
        assert float(got.pos[:, :, 2].min()) >= zc - 1e-6
        torch.testing.assert_close(got.pos, ref.pos, rtol=0, atol=1e-6)
