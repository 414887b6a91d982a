"""predict (phi_ivp, eq. 1 + table bounces by eq. 2) against scipy solve_ivp with events."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _ball_reference import free_flight_end, reference_trajectory
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ttrl.physics import BallModel, BallTrajectory, predict
from ttrl.physics import flight as flight_mod

MODEL = BallModel()
HORIZON, DT = 1.5, 1.0 / 200
TOL = 1e-3  # the bound [m] over 1.5 s


def launch_states(n: int, seed: int, slow: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Serves from the opponent's side towards the robot (1-3 bounces, then off the end),
    plus (``slow``) two slow balls that bounce 5 and 7 times within the horizon."""
    rng = np.random.default_rng(seed)
    pos = np.stack(
        [rng.uniform(0.8, 1.6, n), rng.uniform(-0.5, 0.5, n), rng.uniform(0.9, 1.3, n)], 1
    )
    vel = np.stack([rng.uniform(-7, -3, n), rng.uniform(-1, 1, n), rng.uniform(-1, 2, n)], 1)
    if not slow:
        return pos, vel
    slow_pos = np.array([[0.3, 0.0, 1.0], [-0.2, 0.3, 0.85]])
    slow_vel = np.array([[-0.5, 0.1, 0.0], [0.3, -0.2, 1.0]])
    return np.concatenate([pos, slow_pos]), np.concatenate([vel, slow_vel])


def compare_with_reference(traj: BallTrajectory, pos0, vel0, model=MODEL):
    """Max position / velocity errors over all balls and reference bounce times per ball."""
    t = traj.t.double().numpy()
    errs_p, errs_v, bounces = [], [], []
    for i in range(len(pos0)):
        rp, rv, tb = reference_trajectory(model, pos0[i], vel0[i], t)
        errs_p.append(np.abs(traj.pos[i].detach().double().numpy() - rp).max())
        errs_v.append(np.abs(traj.vel[i].detach().double().numpy() - rv).max())
        bounces.append(tb)
    return max(errs_p), max(errs_v), bounces


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_predict_matches_solve_ivp_with_events(dtype: torch.dtype) -> None:
    pos0, vel0 = launch_states(10, seed=0)
    traj = predict(
        torch.tensor(pos0, dtype=dtype), torch.tensor(vel0, dtype=dtype), HORIZON, DT, MODEL
    )
    assert traj.pos.dtype == dtype and traj.vel.dtype == dtype and traj.t.dtype == dtype
    err_p, err_v, bounces = compare_with_reference(traj, pos0, vel0)
    # The issue asks for < 1 mm; RK4 at 5 ms with the in-step bounce is far better in float64.
    assert err_p < (1e-6 if dtype == torch.float64 else TOL), err_p
    assert err_v < (1e-6 if dtype == torch.float64 else 1e-2), err_v
    n_bounces = [len(b) for b in bounces]
    assert min(n_bounces[:10]) == 0 and max(n_bounces[:10]) == 3 and n_bounces[10:] == [5, 7]


def test_ball_coming_to_rest_stays_on_the_table() -> None:
    """A slow ball hops ever lower (eq. 2 applied infinitely often, Zeno) and comes to rest:
    it must never sink through the table top, and must follow the reference's hops."""
    zc = MODEL.contact_height
    pos0, vel0 = np.array([[0.9, -0.2, 0.80]]), np.array([[-1.2, 0.0, -0.5]])
    traj = predict(torch.tensor(pos0), torch.tensor(vel0), HORIZON, DT, MODEL)
    rp, rv, tb = reference_trajectory(MODEL, pos0[0], vel0[0], traj.t.numpy())
    assert len(tb) > 20  # the reference walked through many bounces
    assert float(traj.pos[0, :, 2].min()) >= zc - 1e-9
    np.testing.assert_allclose(traj.pos[0].numpy(), rp, atol=1e-4)
    np.testing.assert_array_equal(traj.vel[0, -1].numpy(), np.zeros(3))
    np.testing.assert_array_equal(rv[-1], np.zeros(3))
    # Resting contact is not reported as bounces: flags stop once the ball is at rest.
    rest = int(np.argmax(np.all(traj.vel[0].numpy() == 0.0, axis=1)))
    assert rest > 0 and not bool(traj.bounce[0, rest + 1 :].any())


def test_resting_displacement_matches_the_geometric_series() -> None:
    """Drag-free: a ball dropped from height d with speed u along x travels
    u t1 + u k_x (2 |k_z| w / g) / (1 - k_x |k_z|) in total (w = sqrt(2 g d))."""
    model = BallModel(drag=0.0)
    kx, kz, g, d, u = model.k_table[0], -model.k_table[2], model.gravity, 0.01, 0.3
    zc = model.contact_height
    traj = predict(
        torch.tensor([[0.0, 0.0, zc + d]], dtype=torch.float64),
        torch.tensor([[u, 0.0, 0.0]], dtype=torch.float64),
        1.5,
        DT,
        model,
    )
    w = math.sqrt(2 * g * d)
    x_end = u * w / g + u * kx * (2 * kz * w / g) / (1 - kx * kz)
    np.testing.assert_allclose(traj.pos[0, -1].numpy(), [x_end, 0.0, zc], atol=1e-9)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    x=st.floats(-1.2, 1.6),
    y=st.floats(-0.7, 0.7),
    z=st.floats(0.79, 1.5),
    vx=st.floats(-8, 8),
    vy=st.floats(-3, 3),
    vz=st.floats(-4, 4),
)
def test_predict_random_states_match_reference(x, y, z, vx, vy, vz) -> None:
    pos0, vel0 = np.array([[x, y, z]]), np.array([[vx, vy, vz]])
    traj = predict(torch.tensor(pos0), torch.tensor(vel0), HORIZON, DT, MODEL)
    err_p, _, _ = compare_with_reference(traj, pos0, vel0)
    assert err_p < 1e-4, err_p  # 1e-6 unless the ball comes to rest (drag-free last hops)


def test_bounce_flags_at_first_sample_after_each_bounce() -> None:
    pos0, vel0 = launch_states(10, seed=1)  # incl. the 5- and 7-bounce slow balls
    traj = predict(torch.tensor(pos0), torch.tensor(vel0), HORIZON, DT, MODEL)
    _, _, bounces = compare_with_reference(traj, pos0, vel0)
    for i, tb in enumerate(bounces):
        expected = torch.zeros(traj.t.shape[0], dtype=torch.bool)
        for te in tb:
            expected[math.ceil(te / DT - 1e-9)] = True  # bounce in (t[j-1], t[j]] flags j
        assert torch.equal(traj.bounce[i], expected), (i, tb, traj.bounce[i].nonzero())
    assert traj.bounce.dtype == torch.bool and traj.bounce.shape == traj.pos.shape[:2]


@pytest.mark.parametrize("dt", [DT, 0.01])
def test_unresolved_bounces_are_flagged_as_the_reference_bounces(dt: float) -> None:
    """``resolve``: the first ``resolve`` bounces are applied, the next one is flagged at
    the scipy reference's instant, the states before it match the reference, and nothing
    is flagged after it."""
    pos0, vel0 = launch_states(10, seed=1)
    resolve = torch.tensor([0, 1, 2] * 4)[: len(pos0)]
    traj = predict(torch.tensor(pos0), torch.tensor(vel0), HORIZON, dt, MODEL, resolve=resolve)
    t = traj.t.numpy()
    for i in range(len(pos0)):
        rp, _, tb = reference_trajectory(MODEL, pos0[i], vel0[i], t)
        r = int(resolve[i])
        expected = torch.zeros(t.shape[0], dtype=torch.bool)
        for te in tb[: r + 1]:
            expected[math.ceil(te / dt - 1e-9)] = True
        assert torch.equal(traj.bounce[i], expected), (i, tb, traj.bounce[i].nonzero())
        if len(tb) > r:  # states up to the unresolved bounce are the reference's
            before = t < tb[r]
            err = np.abs(traj.pos[i].numpy()[before] - rp[before]).max()
            assert err < 1e-6, (i, err)


@pytest.mark.parametrize("dt", [DT, 0.01])
def test_coarse_step_matches_reference_within_its_slack(dt: float) -> None:
    """``max_step=COARSE_STEP`` (the simulators' 20 ms RK4 steps): within 1e-6 m and 1e-5 m/s
    of scipy over 1.5 s, the same bounce flags, and chunked prediction repeats one call."""
    pos0, vel0 = launch_states(10, seed=0)
    p, v = torch.tensor(pos0), torch.tensor(vel0)
    step = flight_mod.COARSE_STEP
    traj = predict(p, v, HORIZON, dt, MODEL, max_step=step)
    err_p, err_v, bounces = compare_with_reference(traj, pos0, vel0)
    assert err_p < 1e-6 and err_v < 1e-5, (err_p, err_v)
    for i, tb in enumerate(bounces):
        expected = torch.zeros(traj.t.shape[0], dtype=torch.bool)
        for te in tb:
            expected[math.ceil(te / dt - 1e-9)] = True
        assert torch.equal(traj.bounce[i], expected)
    k = flight_mod.chunk_samples(dt, 0.1, step)
    first = predict(p, v, k * dt, dt, MODEL, max_step=step)
    rest = predict(first.pos[:, -1], first.vel[:, -1], HORIZON - k * dt, dt, MODEL, max_step=step)
    n = rest.pos.shape[1]
    assert torch.equal(rest.pos, traj.pos[:, k : k + n])
    assert torch.equal(rest.vel, traj.vel[:, k : k + n])


def test_bounce_instant_found_inside_a_long_step() -> None:
    """One 20 ms RK4 step per sample: late detection would cost energy; the in-step root
    finding keeps the post-bounce trajectory on the reference."""
    pos0, vel0 = launch_states(6, seed=2)
    dt = 0.02
    traj = predict(torch.tensor(pos0), torch.tensor(vel0), HORIZON, dt, MODEL, substeps=1)
    err_p, err_v, _ = compare_with_reference(traj, pos0, vel0)
    assert err_p < 1e-4 and err_v < 1e-3, (err_p, err_v)


@pytest.mark.parametrize("dt, max_step", [(DT, 0.02), (0.001, 0.01), (0.01, 0.02)])
def test_cpu_kernel_and_torch_paths_agree(dt: float, max_step: float) -> None:
    """The compiled CPU kernel (per ball, scalar code) against the torch loop (one Hermite
    sample at a time over the batch), slow hopping balls included: the same trajectory
    (more in test_ball_flight_kernel.py)."""
    pos0, vel0 = launch_states(10, seed=3)
    p, v = torch.tensor(pos0), torch.tensor(vel0)
    fast = predict(p, v, HORIZON, dt, MODEL, max_step=max_step)
    n_out = fast.t.shape[0]
    schedule = flight_mod._schedule(n_out, dt, None, max_step)
    ref = flight_mod._integrate(p, v, n_out, dt, schedule, MODEL, sync_free=False)
    assert torch.equal(fast.bounce, ref.bounce)
    assert torch.allclose(fast.pos, ref.pos, rtol=0, atol=1e-12)
    assert torch.allclose(fast.vel, ref.vel, rtol=0, atol=1e-11)


@pytest.mark.parametrize(
    "pos0, vel0",
    [
        ([0.5, 0.5, 1.0], [-1.0, 2.5, 0.0]),  # off the side (|y| > 0.7625 at the plane)
        ([-1.0, 0.0, 1.0], [-3.0, 0.0, 0.0]),  # off the robot's end (x < -1.37)
    ],
)
def test_ball_off_the_footprint_passes_the_plane(pos0, vel0) -> None:
    traj = predict(
        torch.tensor([pos0], dtype=torch.float64),
        torch.tensor([vel0], dtype=torch.float64),
        1.0,
        DT,
        MODEL,
    )
    assert not bool(traj.bounce.any())
    assert float(traj.pos[0, -1, 2]) < MODEL.table.height  # it fell past the table top
    end = free_flight_end(MODEL, pos0, vel0, float(traj.t[-1]))
    np.testing.assert_allclose(traj.pos[0, -1].numpy(), end, atol=1e-6)


@pytest.mark.parametrize("dt, substeps", [(DT, None), (1 / 63, None), (0.01, 2)])
def test_sync_free_path_matches_reference(dt, substeps) -> None:
    """The accelerator path (no host synchronisation, all-column bounce branch) on CPU."""
    pos0, vel0 = launch_states(6, seed=3)
    n_out = math.floor(HORIZON / dt + 1e-9) + 1
    schedule = flight_mod._schedule(n_out, dt, substeps)
    for dtype, tol in ((torch.float64, 1e-6), (torch.float32, TOL)):
        p, v = torch.tensor(pos0, dtype=dtype), torch.tensor(vel0, dtype=dtype)
        traj = flight_mod._integrate(p, v, n_out, dt, schedule, MODEL, sync_free=True)
        err_p, _, bounces = compare_with_reference(traj, pos0, vel0)
        assert err_p < tol, (dtype, err_p)
        ref = predict(p, v, HORIZON, dt, MODEL, substeps=substeps)
        assert torch.equal(traj.bounce, ref.bounce)
        assert int(traj.bounce.sum()) == sum(len(b) for b in bounces)


@pytest.mark.parametrize("dt, substeps", [(1e-3, None), (1 / 63, None), (0.004, 3)])
def test_other_sample_rates_match_reference(dt, substeps) -> None:
    """Many samples per RK4 step (Hermite dense output), several steps per sample, and
    explicit substeps all stay on the reference, with the bounce flags where they belong."""
    pos0, vel0 = launch_states(5, seed=6)
    traj = predict(torch.tensor(pos0), torch.tensor(vel0), 1.2, dt, MODEL, substeps=substeps)
    assert traj.t.shape[0] == math.floor(1.2 / dt + 1e-9) + 1
    err_p, err_v, bounces = compare_with_reference(traj, pos0, vel0)
    assert err_p < 1e-6 and err_v < 1e-5, (err_p, err_v)
    for i, tb in enumerate(bounces):
        want = sorted({math.ceil(te / dt - 1e-9) for te in tb})
        assert traj.bounce[i].nonzero()[:, 0].tolist() == want


def test_model_parameters_are_used() -> None:
    """A different model (no drag, other K) is followed, not the defaults."""
    model = BallModel(gravity=9.81, drag=0.0, k_table=(0.9, 0.5, -0.7))
    pos0, vel0 = launch_states(4, seed=4)
    traj = predict(torch.tensor(pos0), torch.tensor(vel0), HORIZON, DT, model)
    err_p, _, _ = compare_with_reference(traj, pos0, vel0, model)
    assert err_p < 1e-6


def test_output_layout() -> None:
    pos0, vel0 = launch_states(2, seed=5)
    traj = predict(torch.tensor(pos0), torch.tensor(vel0), 0.1, 0.03, MODEL)
    b = pos0.shape[0]
    assert traj.t.shape == (4,) and traj.pos.shape == (b, 4, 3) and traj.vel.shape == (b, 4, 3)
    np.testing.assert_allclose(traj.t.numpy(), [0.0, 0.03, 0.06, 0.09])
    np.testing.assert_array_equal(traj.pos[:, 0].numpy(), pos0)
    np.testing.assert_array_equal(traj.vel[:, 0].numpy(), vel0)


GOOD_P, GOOD_V = torch.zeros(2, 3, dtype=torch.float64) + 1.0, torch.ones(2, 3, dtype=torch.float64)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(pos=torch.full((2, 3), float("nan"), dtype=torch.float64)), "pos"),
        (dict(vel=torch.tensor([[1.0, float("inf"), 0.0]] * 2, dtype=torch.float64)), "vel"),
        (dict(pos=torch.ones(2, 2, dtype=torch.float64)), "pos"),
        (dict(vel=torch.ones(3, 3, dtype=torch.float64)), "vel"),
        (dict(vel=torch.ones(2, 3, dtype=torch.float32)), "vel"),
        (dict(pos=torch.ones(2, 3, dtype=torch.int64)), "pos"),
        (dict(horizon=0.0), "horizon"),
        (dict(horizon=float("inf")), "horizon"),
        (dict(dt=-0.01), "dt"),
        (dict(dt=float("nan")), "dt"),
        (dict(model="default"), "model"),
        (dict(substeps=0), "substeps"),
        (dict(max_step=0.0), "max_step"),
        (dict(resolve=-1), "resolve"),
        (dict(resolve=torch.zeros(3, dtype=torch.int64)), "resolve"),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(kwargs, name) -> None:
    args = dict(pos=GOOD_P, vel=GOOD_V, horizon=0.5, dt=0.01, model=MODEL)
    substeps = kwargs.pop("substeps", None)
    resolve = kwargs.pop("resolve", None)
    extra = {"max_step": kwargs.pop("max_step")} if "max_step" in kwargs else {}
    args.update(kwargs)
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        predict(**args, substeps=substeps, resolve=resolve, **extra)


def test_autograd_path_matches_finite_differences_and_reference() -> None:
    """With inputs that require grad the bounce branch runs in torch: same trajectory, and
    d(final position)/d(launch velocity) through a bounce matches central differences."""
    pos0, vel0 = launch_states(3, seed=7, slow=False)
    v = torch.tensor(vel0, requires_grad=True)
    traj = predict(torch.tensor(pos0), v, 1.0, DT, MODEL)
    assert bool(traj.bounce.any(1).all())
    err_p, _, _ = compare_with_reference(traj, pos0, vel0)
    assert err_p < 1e-6
    traj.pos[:, -1].sum().backward()
    eps, fd = 1e-6, np.zeros_like(vel0)
    for j in range(3):
        d = np.zeros_like(vel0)
        d[:, j] = eps
        with torch.no_grad():
            up = predict(torch.tensor(pos0), torch.tensor(vel0 + d), 1.0, DT, MODEL).pos[:, -1]
            dn = predict(torch.tensor(pos0), torch.tensor(vel0 - d), 1.0, DT, MODEL).pos[:, -1]
        fd[:, j] = ((up - dn).sum(-1) / (2 * eps)).numpy()
    np.testing.assert_allclose(v.grad.numpy(), fd, atol=1e-5)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        # A NaN with another bad argument: the first argument in predict's order is named,
        # as by the full checks (the fast path only tests finiteness after the rest).
        (dict(pos=torch.tensor([[1.0, 1.0, 1.0], [1.0, float("nan"), 1.0]]), dt=-0.01), "pos"),
        (dict(vel=torch.tensor([[1.0, 1.0, 1.0], [1.0, 1.0, float("-inf")]]), dt=-0.01), "vel"),
        (dict(pos=torch.tensor([[1.0, 1.0, 1.0], [1.0, float("nan"), 1.0]])), "pos"),
        (dict(vel=torch.tensor([[1.0, 1.0, 1.0], [1.0, 1.0, float("inf")]])), "vel"),
        (dict(pos=torch.ones(2, 3, dtype=torch.float16)), "vel"),  # not the kernel's dtype
        (dict(horizon=float("nan")), "horizon"),
        (dict(horizon=True), "horizon"),
        (dict(dt=np.float64(-0.01)), "dt"),
        (dict(max_step=float("inf")), "max_step"),
        (dict(substeps=True), "substeps"),
        (dict(substeps=-2), "substeps"),
    ],
)
def test_bad_input_raises_the_full_checks_error(kwargs, name) -> None:
    """Bad input that the fast path's cheap tests pass on to the full checks (float32
    batches, with the bad value in the last row)."""
    args = dict(pos=GOOD_P.float(), vel=GOOD_V.float(), horizon=0.5, dt=0.01, model=MODEL)
    args.update(kwargs)
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        predict(**args)


def test_inputs_outside_the_fast_path_give_the_same_trajectory() -> None:
    """Arguments that the full checks accept but the fast path does not (ints and numpy
    scalars, 0-d tensors, a non-contiguous batch, inputs requiring grad under no_grad) give
    the same trajectory as plain floats, which matches solve_ivp."""
    pos0, vel0 = launch_states(3, seed=11)
    p, v = torch.tensor(pos0), torch.tensor(vel0)
    plain = predict(p, v, 1.0, 0.01, MODEL, max_step=0.02)
    err_p, err_v, _ = compare_with_reference(plain, pos0, vel0)
    assert err_p < 1e-6 and err_v < 1e-5, (err_p, err_v)
    strided = torch.tensor(np.concatenate([pos0, vel0], 1)).T.contiguous().T  # column-major
    step = torch.tensor(0.02, dtype=torch.float64)  # a 0-d tensor
    with torch.no_grad():
        others = [
            predict(p, v, 1, np.float64(0.01), MODEL, max_step=step),
            predict(strided[:, :3], strided[:, 3:], 1.0, 0.01, MODEL, max_step=0.02),
            predict(p.requires_grad_(), v, 1.0, 0.01, MODEL, max_step=0.02),
        ]
    assert not strided[:, :3].is_contiguous()
    for traj in others:
        for a, b in zip(
            (traj.t, traj.pos, traj.vel, traj.bounce),
            (plain.t, plain.pos, plain.vel, plain.bounce),
            strict=True,
        ):
            assert torch.equal(a, b)


def test_outputs_are_not_shared_between_calls() -> None:
    """The per-setting cache (sample times, kernel tables) never leaks into a caller's
    tensors: writing into one trajectory leaves the next call's unchanged."""
    p, v = GOOD_P.clone(), GOOD_V.clone()
    first = predict(p, v, 0.5, 0.01, MODEL)
    first.t.add_(1.0)
    first.pos.zero_()
    second = predict(p, v, 0.5, 0.01, MODEL)
    np.testing.assert_allclose(second.t.numpy(), np.arange(51) * 0.01, rtol=0, atol=1e-15)
    assert torch.equal(second.pos[:, 0], p)
