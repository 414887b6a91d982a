"""The Kalman tracker against the ball model's own prediction (ttrl.physics.predict, RK4):
convergence, gating, coasting, losing the track, the table bounce."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ttrl.physics import BallModel, predict
from ttrl.vision import TrackerConfig
from ttrl.vision.tracking import BallTracker

MODEL = BallModel()


def _flight(p0, v0, t_end: float, dt: float = 1.0 / 63.0) -> tuple[np.ndarray, np.ndarray]:
    traj = predict(torch.tensor([p0], dtype=torch.float64), torch.tensor([v0], dtype=torch.float64),
                   t_end, 1e-3, MODEL)  # fmt: skip
    t = np.arange(0.0, t_end, dt)
    pos = np.stack([np.interp(t, traj.t.numpy(), traj.pos[0, :, d].numpy()) for d in range(3)], -1)
    vel = np.stack([np.interp(t, traj.t.numpy(), traj.vel[0, :, d].numpy()) for d in range(3)], -1)
    return t, np.concatenate([pos, vel], -1)


def test_converges_to_the_true_state_with_noise() -> None:
    t, truth = _flight([1.4, 0.1, 1.0], [-5.0, 0.2, 1.5], 0.4)
    rng = np.random.default_rng(0)
    cov = np.diag([0.002, 0.002, 0.004]) ** 2
    tr = BallTracker(TrackerConfig(accel_std=1.0), MODEL)
    for ti, x in zip(t, truth, strict=True):
        st = tr.step(ti, x[:3] + rng.multivariate_normal(np.zeros(3), cov), cov)
        assert st.status in ("init", "updated")
    pos, vel = tr.state
    assert np.linalg.norm(pos - truth[-1, :3]) < 0.004
    assert np.linalg.norm(vel - truth[-1, 3:]) < 0.15
    ts, ps = tr.samples(7)
    assert np.allclose(ts, t[-7:]) and ps.shape == (7, 3)


def test_outlier_is_gated_and_the_track_coasts() -> None:
    t, truth = _flight([1.4, 0.0, 1.0], [-5.0, 0.0, 1.0], 0.35)
    cov = np.eye(3) * 1e-6
    tr = BallTracker(TrackerConfig(max_coast=2), MODEL)
    for ti, x in zip(t[:8], truth[:8], strict=True):
        tr.step(ti, x[:3], cov)
    wrong = tr.step(t[8], truth[8, :3] + [0.0, 0.3, 0.0], cov)  # a second ball 30 cm away
    assert wrong.status == "rejected" and wrong.nis > 100
    assert np.linalg.norm(wrong.pos - truth[8, :3]) < 0.01  # the prediction, not the outlier
    assert tr.step(t[9], None).status == "coasted"
    assert tr.step(t[10], truth[10, :3], cov).status == "updated"
    assert len(tr.samples()[0]) == 9  # the outlier is not a sample
    for k in (11, 12):
        assert tr.step(t[k], None).status == "coasted"
    assert tr.step(t[13], None).status == "lost" and not tr.active
    assert tr.step(t[14], truth[14, :3], cov).status == "init"


def test_tracks_through_the_table_bounce() -> None:
    t, truth = _flight([1.2, 0.0, 1.0], [-5.0, 0.0, 0.0], 0.6)
    cov = np.eye(3) * 0.002**2
    tr = BallTracker(TrackerConfig(), MODEL)
    statuses = [tr.step(ti, x[:3], cov).status for ti, x in zip(t, truth, strict=True)]
    assert truth[:, 5].min() < 0 < truth[-1, 5]  # it bounced
    assert statuses.count("rejected") == 0
    assert np.linalg.norm(tr.state[1] - truth[-1, 3:]) < 0.3


def test_bad_calls() -> None:
    tr = BallTracker()
    assert tr.step(0.0, None).status == "lost"
    with pytest.raises(ValueError, match="cov"):
        tr.step(0.0, np.zeros(3))
    tr.step(0.0, np.array([0.0, 0.0, 1.0]), np.eye(3) * 1e-6)
    with pytest.raises(ValueError, match="t: expected a time after"):
        tr.step(0.0, np.array([0.0, 0.0, 1.0]), np.eye(3) * 1e-6)
