"""The real-data protocol's options (issue 15, no-spin target), each against an independent
reference: the tracker's frame clock (:func:`ttrl.physics.data.camera_period`,
:func:`regular_times`) on stamps built by hand around a known clock; the estimator's state
prior (``estimate_ball(state_prior=)``) against the closed-form Gaussian posterior of a
drag-free flight (linear in its state) and on drag flights integrated by scipy; the
gravity-frame fit (:func:`ttrl.physics.protocol.flight_up`) on scipy flights seen in a
frame tilted by a known rotation; the protocol's refusals (:func:`run_split` without stamps
for the clock, :func:`cross_validate` with a refused fold) counted by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tests.physics._ball_reference import reference_trajectory
from ttrl.physics import BallModel, protocol
from ttrl.physics.data import FrameTransform, camera_period, regular_times
from ttrl.physics.estimation import estimate_ball
from ttrl.physics.fitting import ObservedTrajectory
from ttrl.physics.protocol import FileResult, cross_validate, flight_up, run_split

PERIOD = 1.0 / 180.0  # the shared recordings' clock (5.556 ms)


def _stamps(rng: np.random.Generator, n: int, jitter: float) -> tuple[np.ndarray, np.ndarray]:
    """True frame times (a 180 Hz clock with ~3 % dropped frames) and stamps jittered by
    ``jitter`` s (Gaussian, clipped at 3 sigma)."""
    gaps = rng.choice([1, 2, 3], size=n - 1, p=[0.97, 0.02, 0.01])
    true = 0.37 + PERIOD * np.concatenate([[0], np.cumsum(gaps)])
    noise = np.clip(rng.normal(0.0, jitter, n), -3 * jitter, 3 * jitter)
    return true, true + noise


def test_camera_period_and_regular_times_recover_the_clock() -> None:
    rng = np.random.default_rng(3)
    jitter = 3e-4  # the recordings' ~0.3 ms
    flights, truths = [], []
    for _ in range(12):
        true, stamps = _stamps(rng, 160, jitter)
        flights.append(ObservedTrajectory(torch.as_tensor(stamps), torch.zeros(160, 3)))
        truths.append(true)
    period = camera_period(flights)
    # One flight's line fit leaves ~jitter * sqrt(12) / N^1.5 ~ 1e-6 s of period error.
    assert period == pytest.approx(PERIOD, abs=2e-7)
    for fl, true in zip(flights, truths, strict=True):
        reg = regular_times(fl.t.numpy(), period)
        err = reg - true
        # The jitter is gone; what is left is the mean offset (jitter / sqrt(N)) and the
        # period error times the frame count (< 2e-7 * 170).
        assert np.abs(err - err.mean()).max() < 5e-5
        assert abs(err.mean()) < 4 * jitter / math.sqrt(len(true))
        assert np.std(fl.t.numpy() - true) > 2e-4  # the stamps themselves did jitter
    # Seven samples at ~63 Hz (every third frame), as the estimator gets them.
    true, stamps = _stamps(rng, 21, jitter)
    reg = regular_times(stamps[::3], PERIOD)
    assert np.abs(np.diff(reg) - np.diff(true[::3])).max() < 1e-12


def test_one_late_stamp_does_not_shift_the_rest() -> None:
    """A stamp half a frame late (one of the topspin flights has one, 2.9 ms): counted gap
    by gap the frames after it would slip by one (its gap rounds to 2 frames, the next to
    1); on the clock only that stamp can be a frame off, every other one is right."""
    rng = np.random.default_rng(5)
    true, stamps = _stamps(rng, 120, 2e-4)
    stamps[50] = true[50] + 0.52 * PERIOD
    stamps[51] = true[51] + 0.13 * PERIOD
    by_gap = np.concatenate([[0.0], np.cumsum(np.round(np.diff(stamps) / PERIOD))])
    frames = np.round((true - true[0]) / PERIOD)
    assert (by_gap[51:] - frames[51:] == 1).all()  # the slip the gap count makes
    err = regular_times(stamps, PERIOD) - true
    rest = np.delete(err, 50)
    assert np.abs(rest - rest.mean()).max() < 5e-5
    assert abs(err[50] - rest.mean()) <= PERIOD + 5e-5


def test_regular_times_names_bad_input() -> None:
    with pytest.raises(ValueError, match="period"):
        regular_times(np.array([0.0, 0.01]), 0.0)
    with pytest.raises(ValueError, match="t:"):
        regular_times(np.array([0.0, 0.01, 0.005]), PERIOD)
    with pytest.raises(ValueError, match="one frame"):
        regular_times(np.array([0.0, 0.0005, 0.001, 0.0015]), PERIOD)  # 4 within a frame
    # One stamp 0.9 frame late: its frame is taken, so it goes back to its own, where the
    # clock (offset: the mean lateness 0.09 frame) leaves it 0.81 frame off.
    late = np.arange(10) * PERIOD
    late[5] += 0.9 * PERIOD
    with pytest.raises(ValueError, match=r"t: stamp 5 is 0\.81 frames off"):
        regular_times(late, PERIOD)
    with pytest.raises(ValueError, match="trajectories"):
        camera_period([ObservedTrajectory(torch.zeros(2, dtype=torch.float64), torch.zeros(2, 3))])


def _posterior(t: np.ndarray, y: np.ndarray, g: float, noise: float, mean, cov):
    """Closed-form Gaussian posterior mean of the state (p0, v0) at ``t[0]`` of a drag-free
    flight ``p(t) = p0 + v0 s + g s^2 / 2`` (``s = t - t[0]``) from positions ``y [M, 3]``
    with i.i.d. noise and the prior N(mean, cov): the information-weighted combination."""
    s = t - t[0]
    a = np.zeros((3 * len(t), 6))
    for i, si in enumerate(s):
        a[3 * i : 3 * i + 3, :3] = np.eye(3)
        a[3 * i : 3 * i + 3, 3:] = si * np.eye(3)
    known = np.concatenate([[0.0, 0.0, -0.5 * g * si * si] for si in s])
    info = a.T @ a / noise**2 + np.linalg.inv(cov)
    rhs = a.T @ (y.ravel() - known) / noise**2 + np.linalg.solve(cov, mean)
    return np.linalg.solve(info, rhs)


def test_state_prior_gives_the_gaussian_posterior_of_a_drag_free_flight() -> None:
    model = BallModel(drag=0.0)
    rng = np.random.default_rng(0)
    t = np.array([0.0, 0.0167, 0.0333, 0.05, 0.0667, 0.0833, 0.1])
    noise = 2e-3
    p0, v0 = np.array([1.3, 0.02, 1.2]), np.array([-4.2, 0.05, 1.5])
    y = p0 + np.outer(t, v0) + np.outer(0.5 * t * t, [0.0, 0.0, -model.gravity])
    y = y + rng.normal(0.0, noise, y.shape)
    mean = np.concatenate([p0 + 0.004, v0 - 0.03])
    cov = np.diag([5e-3] * 3 + [0.04] * 3) ** 2
    cov[0, 3] = cov[3, 0] = 0.5 * 5e-3 * 0.04  # a correlated prior
    x = _posterior(t, y, model.gravity, noise, mean, cov)
    span = t[-1]
    want_p = x[:3] + x[3:] * span + np.array([0.0, 0.0, -0.5 * model.gravity * span**2])
    want_v = x[3:] + np.array([0.0, 0.0, -model.gravity * span])
    est = estimate_ball(
        torch.as_tensor(t)[None], torch.as_tensor(y)[None], model, noise=noise,
        state_prior=(torch.as_tensor(mean), torch.as_tensor(cov)),
    )  # fmt: skip
    # predict_at's RK4 is exact on a parabola; Gauss-Newton on a linear problem converges
    # in one step: float64 round-off and the finite-difference Jacobian are what is left.
    assert np.abs(est.pos[0].numpy() - want_p).max() < 1e-7
    assert np.abs(est.vel[0].numpy() - want_v).max() < 1e-6
    plain = estimate_ball(torch.as_tensor(t)[None], torch.as_tensor(y)[None], model, noise=noise)
    assert np.abs(plain.vel[0].numpy() - want_v).max() > 1e-3  # the prior did move it


def test_state_prior_on_scipy_drag_flights() -> None:
    """Drag flights integrated by scipy: a prior around the true first state (its spread
    that of a launcher, 3 mm / 0.04 m/s) makes the 7-sample velocity estimate better than
    the samples alone, and a vanishing prior returns the plain estimate."""
    model = BallModel()
    rng = np.random.default_rng(1)
    t = np.arange(7) * (1 / 63)
    sd = np.array([3e-3] * 3 + [0.04] * 3)
    n = 24
    truth_p, truth_v, ys, means = [], [], [], []
    for _ in range(n):
        p0 = np.array([1.3, 0.0, 1.2]) + rng.normal(0.0, sd[:3])
        v0 = np.array([-4.2, 0.0, 1.5]) + rng.normal(0.0, sd[3:])
        pos, vel, _ = reference_trajectory(model, p0, v0, t)
        truth_p.append(pos[-1])
        truth_v.append(vel[-1])
        ys.append(pos + rng.normal(0.0, 2.5e-3, pos.shape))
        # the prior: where the launcher's flights are on average, not this ball's state
        means.append(np.concatenate([p0, v0]) + rng.normal(0.0, sd))
    tt = torch.as_tensor(np.tile(t, (n, 1)))
    yy = torch.as_tensor(np.stack(ys))
    prior = (torch.as_tensor(np.stack(means)), torch.as_tensor(np.diag(sd**2)))
    with_prior = estimate_ball(tt, yy, model, noise=2.5e-3, state_prior=prior)
    plain = estimate_ball(tt, yy, model, noise=2.5e-3)
    tv = torch.as_tensor(np.stack(truth_v))
    err_prior = (with_prior.vel - tv).norm(dim=-1).pow(2).mean().sqrt()
    err_plain = (plain.vel - tv).norm(dim=-1).pow(2).mean().sqrt()
    # Per axis the posterior variance is 1 / (1/s_v^2 + 1/s_prior^2) with s_v ~ 0.045 m/s
    # (7 samples at 2.5 mm over 0.1 s) and s_prior = 0.04 * sqrt(2) (prior mean and the
    # ball each drawn with 0.04): about 0.78 of the plain error; 0.9 leaves room for 24 balls.
    assert float(err_prior) < 0.9 * float(err_plain)
    wide = (prior[0], prior[1] * 1e8)
    vague = estimate_ball(tt, yy, model, noise=2.5e-3, state_prior=wide)
    assert torch.allclose(vague.vel, plain.vel, atol=1e-6)
    assert torch.allclose(vague.pos, plain.pos, atol=1e-8)


def test_state_prior_names_bad_input() -> None:
    t = torch.linspace(0, 0.1, 7, dtype=torch.float64)[None]
    y = torch.zeros(1, 7, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="state_prior: the covariance is not positive"):
        estimate_ball(t, y, BallModel(), state_prior=(torch.zeros(6), -torch.eye(6)))
    skew = torch.eye(6, dtype=torch.float64)
    skew[0, 3] = 50.0  # the lower triangle alone is the identity: cholesky would accept it
    with pytest.raises(ValueError, match="state_prior: the covariance is not symmetric"):
        estimate_ball(t, y, BallModel(), state_prior=(torch.zeros(6), skew))
    with pytest.raises(ValueError, match="state_prior"):
        estimate_ball(t, y, BallModel(), state_prior=(torch.zeros(5), torch.eye(6)))
    with pytest.raises(ValueError, match="state_prior"):
        estimate_ball(t, y, BallModel(), state_prior=torch.zeros(6))  # type: ignore[arg-type]


def _rot(ax: float, ay: float) -> np.ndarray:
    """Rotation by ``ax`` about x, then ``ay`` about y."""
    cx, sx, cy, sy = math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    return ry @ rx


@pytest.mark.parametrize(("noise", "n", "tol"), [(1e-5, 8, 2e-4), (1e-3, 24, 5e-3)])
def test_flight_up_finds_gravity_in_a_tilted_frame(noise: float, n: int, tol: float) -> None:
    """Drag flights (C_d 0.115 and a table bounce k_table (0.5, 0.72, -0.8), neither the
    model's default) integrated by scipy, in a frame tilted by 2.4 deg about y and 0.4 deg
    about x, recorded at 180 Hz in a data frame turned 0.4 rad about z from it (and
    shifted): the fitted up is gravity's up in the data frame (C_d fitted alongside). One
    more flight has its bounce in a gap (no recorded bounce): kept whole, its post-bounce
    samples moved the up 0.05-0.1 rad (measured); it is left out and counted. Nearly
    noise-free the up is exact (3e-5 rad measured); with the recordings' ~1 mm noise on 24
    flights the fit's own 1-sigma is ~1.6e-3 rad, the tolerance 3 sigma (the tilt itself
    is 0.043 rad)."""
    truth_model = BallModel(drag=0.115, k_table=(0.5, 0.72, -0.8))
    rng = np.random.default_rng(2)
    ax, ay, az = 0.007, -0.042, 0.4
    tilt = _rot(ax, ay)  # ours = tilt @ gravity-frame positions
    frame = FrameTransform.about_z(az, (0.1, -0.2, 0.05))  # ours = rot @ data + offset
    rot, off = frame.rot.numpy(), frame.offset.numpy()
    t = np.arange(110) * PERIOD  # the bounce at ~0.47 s
    flights = []
    for i in range(n + 1):
        p0 = np.array([1.3, 0.0, 1.2]) + rng.normal(0.0, 0.02, 3)
        v0 = np.array([-4.2, 0.0, 1.5]) + rng.normal(0.0, 0.1, 3)
        pos, _, bounces = reference_trajectory(truth_model, p0, v0, t)
        assert len(bounces) == 1
        keep = np.ones(len(t), bool)
        if i == n:  # the bounce in a gap from 30 ms before to 70 ms after it
            keep = (t < bounces[0] - 0.03) | (t > bounces[0] + 0.07)
        seen = (pos @ tilt.T - off) @ rot + rng.normal(0.0, noise, pos.shape)
        flights.append(ObservedTrajectory(torch.as_tensor(t[keep]), torch.as_tensor(seen[keep])))
    up, left_out = flight_up(flights, frame, None)
    assert left_out == 1
    # By hand: tilt e_z = (sin ay cos ax, -sin ax, cos ay cos ax) in ours; the data frame's
    # axes are ours turned by -az about z.
    u = (math.sin(ay) * math.cos(ax), -math.sin(ax), math.cos(ay) * math.cos(ax))
    c, s = math.cos(az), math.sin(az)
    want = np.array([c * u[0] + s * u[1], -s * u[0] + c * u[1], u[2]])
    angle = math.acos(min(1.0, float(up @ want) / float(np.linalg.norm(up))))
    assert angle < tol
    # No flight with a recorded bounce: refused, naming the argument.
    with pytest.raises(ValueError, match="trajectories: no flight has a recorded bounce"):
        flight_up(flights[-1:], frame, None)


def test_run_split_refuses_a_clock_without_stamps() -> None:
    """Training flights with 2 stamps each: no frame period to find, so a clock variant's
    fit is refused in ``fit_error`` like the other refusals, not raised."""
    two = ObservedTrajectory(torch.tensor([0.0, PERIOD], dtype=torch.float64), torch.zeros(2, 3))
    res = run_split("f", [two, two], [two], "spinless_clock")
    assert res.fit_error is not None and "3 time stamps" in res.fit_error
    assert (res.n_fit, res.n_test, res.errors) == (2, 1, {})


def test_cross_validate_leaves_a_refused_fold_out(monkeypatch: pytest.MonkeyPatch) -> None:
    """12 flights, first half 6, 3 folds of 2 test flights each (cuts 0, 2, 4, 6); a split
    whose test flights include flight 3 is refused: fold 1 adds nothing, the others 4
    fitted and 2 tested flights each. Every fold refused: ``fit_error`` names them all."""
    flights = [ObservedTrajectory(torch.tensor([float(i)]), torch.zeros(1, 3)) for i in range(12)]
    monkeypatch.setattr(protocol, "recording_path", lambda name: name)
    monkeypatch.setattr(protocol, "load_recordings", lambda path: flights)
    bad = {3}

    def split(name, train, test, kind, *, diagnose=False) -> FileResult:
        ids = [int(tr.t[0]) for tr in test]
        if bad & set(ids):
            return FileResult(name, kind, len(train), len(test), fit_error=f"no {ids}")
        res = FileResult(name, kind, len(train), len(test), errors={"e": [float(i) for i in ids]})
        res.left_out = {"n": 1}
        return res

    monkeypatch.setattr(protocol, "run_split", split)
    res = cross_validate("f", "spinless", 3)
    assert (res.n_fit, res.n_test) == (8, 4)
    assert res.errors == {"e": [0.0, 1.0, 4.0, 5.0]} and res.left_out == {"n": 2}
    assert res.fold_errors == [(1, "no [2, 3]")] and res.fit_error is None
    assert [f["fold"] for f in res.fitted["folds"]] == [0, 2]  # type: ignore[index, union-attr]
    note = res.summary()["note"]
    assert "fold(s) [1] of 3" in note and "other 2" in note  # type: ignore[operator]
    bad.update(range(6))
    res = cross_validate("f", "spinless", 3)
    assert (res.n_fit, res.n_test, res.errors) == (0, 0, {})
    assert res.fit_error == "fold 0: no [0, 1]; fold 1: no [2, 3]; fold 2: no [4, 5]"
