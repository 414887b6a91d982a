"""fit_parameters (II-B-3) recovers known C_d and K_table from synthetic 63 Hz flights."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ttrl.physics import BallModel, ObservedTrajectory, fit_parameters, synthetic_trajectories


def rel_errors(fit: BallModel, true: BallModel) -> np.ndarray:
    return np.abs(np.array([fit.drag, *fit.k_table]) / np.array([true.drag, *true.k_table]) - 1)


@pytest.mark.parametrize(
    "true, n, noise, seed",
    [
        (BallModel(drag=0.18, k_table=(0.75, 0.62, -0.92)), 20, 1e-3, 0),
        (BallModel(drag=0.12, k_table=(0.62, 0.78, -0.84)), 30, 2e-3, 1),
    ],
)
def test_recovers_known_parameters_within_5_percent(true, n, noise, seed) -> None:
    """Start from the default model (C_d 0.1414, K (0.68, 0.72, -0.88)), i.e. 5-30 % off.
    Over seeds the worst error seen was ~2 % (k_y, from the smallest velocities)."""
    data = synthetic_trajectories(n, true, noise=noise, seed=seed)
    fit = fit_parameters(data)
    err = rel_errors(fit, true)
    assert err.max() < 0.05, (fit.drag, fit.k_table, err)
    # Parameters not seen by table bounces are kept from the starting model.
    assert fit.k_racket == BallModel().k_racket and fit.gravity == BallModel().gravity


def test_synthetic_trajectories_are_63_hz_with_the_stated_noise() -> None:
    true = BallModel(drag=0.15)
    clean = synthetic_trajectories(12, true, noise=0.0, seed=3)
    noisy = synthetic_trajectories(12, true, noise=2e-3, seed=3)
    diffs = []
    for c, n in zip(clean, noisy, strict=True):
        np.testing.assert_allclose(np.diff(c.t.numpy()), 1 / 63.0, rtol=1e-9)
        assert torch.equal(c.t, n.t)
        diffs.append((n.pos - c.pos).numpy())
        # Each flight bounces once on the robot's half: the lowest sample is near the table.
        low = c.pos[int(c.pos[:, 2].argmin())]
        assert float(low[0]) < 0 and float(low[2]) < true.contact_height + 0.06
        assert 0.6 < float(c.t[-1]) < 1.05
    d = np.concatenate(diffs)
    assert abs(d.std() / 2e-3 - 1) < 0.1 and abs(d.mean()) < 3e-4


def test_without_bounces_k_is_kept_and_drag_fitted() -> None:
    true = BallModel(drag=0.2)
    data = synthetic_trajectories(10, true, noise=5e-4, seed=4)
    # Only the pre-bounce part of each flight.
    pre = [ObservedTrajectory(d.t[:20], d.pos[:20]) for d in data]
    fit = fit_parameters(pre, BallModel(k_table=(0.7, 0.7, -0.9)))
    assert fit.k_table == (0.7, 0.7, -0.9)
    assert abs(fit.drag / 0.2 - 1) < 0.05


def test_accepts_tuples() -> None:
    data = synthetic_trajectories(6, BallModel(), noise=0.0, seed=5)
    fit = fit_parameters([(d.t.numpy(), d.pos.numpy()) for d in data])
    assert rel_errors(fit, BallModel()).max() < 0.02


@pytest.mark.parametrize(
    "trajectories, name",
    [
        ([], "trajectories"),
        (ObservedTrajectory(torch.arange(10.0), torch.zeros(10, 3)), "trajectories"),
        ([(torch.arange(10.0).double(), torch.zeros(9, 3).double())], r"trajectories\[0\]\.pos"),
        ([(torch.arange(3.0).double(), torch.zeros(3, 3).double())], r"trajectories\[0\]"),
        ([(torch.arange(10.0).flip(0), torch.zeros(10, 3))], r"trajectories\[0\]\.t"),
        ([(torch.arange(10.0), torch.full((10, 3), float("nan")))], r"trajectories\[0\]\.pos"),
        (["abc"], r"trajectories\[0\]"),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(trajectories, name) -> None:
    with pytest.raises(ValueError, match=rf"^{name}"):
        fit_parameters(trajectories)


def test_bad_options_raise() -> None:
    data = synthetic_trajectories(2, BallModel(), noise=0.0, seed=6)
    for kw, name in (({"sigma": 0.0}, "sigma"), ({"window": 2}, "window"), ({"model": 1}, "model")):
        with pytest.raises(ValueError, match=rf"^{name}\b"):
            fit_parameters(data, **kw)
    with pytest.raises(ValueError, match=r"^noise\b"):
        synthetic_trajectories(2, BallModel(), noise=-1.0)
    with pytest.raises(ValueError, match=r"^n\b"):
        synthetic_trajectories(0, BallModel())
