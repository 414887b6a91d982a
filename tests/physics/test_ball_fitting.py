"""fit_parameters (II-B-3) recovers known parameters from synthetic flights (spinless and
spinning, bounces included), reports its uncertainty and counts, and refuses bad input and
energy-creating bounces."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ttrl.physics import (
    BallModel,
    ObservedTrajectory,
    fit_parameters,
    predict,
    synthetic_trajectories,
)


def rel_errors(fit: BallModel, true: BallModel) -> np.ndarray:
    return np.abs(np.array([fit.drag, *fit.k_table]) / np.array([true.drag, *true.k_table]) - 1)


@pytest.mark.parametrize(
    "true, n, noise, seed",
    [
        (BallModel(drag=0.18, k_table=(0.75, 0.62, -0.92)), 20, 1e-3, 0),
        (BallModel(drag=0.12, k_table=(0.62, 0.78, -0.84)), 30, 2e-3, 1),
    ],
)
def test_recovers_known_parameters_within_2_percent(true, n, noise, seed) -> None:
    """Start from the default model (C_d 0.1414, K (0.68, 0.72, -0.88)), i.e. 5-30 % off;
    the stated 1-sigma covers the error within 4 sigma and the residuals are the noise."""
    data = synthetic_trajectories(n, true, noise=noise, seed=seed)
    fit = fit_parameters(data)
    err = rel_errors(fit.model, true)
    assert err.max() < 0.02, (fit.values, err)
    truth = {
        "drag": true.drag,
        **{f"k_table_{a}": v for a, v in zip("xyz", true.k_table, strict=True)},
    }
    for name, v in truth.items():
        assert abs(fit.values[name] - v) < 4 * fit.std[name] + 1e-4, (name, fit.values, fit.std)
    # 3-D distance of isotropic noise: rms = sqrt(3) * noise.
    assert fit.rms == pytest.approx(np.sqrt(3) * noise, rel=0.1)
    assert fit.n_flights == n and fit.n_bounces == n
    assert fit.n_samples == sum(len(d.t) for d in data)
    # Parameters not seen by table bounces are kept from the starting model.
    assert fit.model.k_racket == BallModel().k_racket and fit.model.gravity == BallModel().gravity


def test_spinning_balls_lift_gravity_friction_and_spins() -> None:
    """Topspin-like balls (~100 rad/s) with a Magnus lift and a Coulomb-capped bounce: the
    fit recovers gravity, drag, lift, K_table and each flight's spin from positions."""
    true = BallModel(drag=0.15, k_table=(0.7, 0.7, -0.9), lift=0.003, table_friction=0.25)
    g = np.random.default_rng(1)
    spin = np.stack([g.normal(0, 20, 8), g.normal(-100, 20, 8), g.normal(0, 20, 8)], 1)
    data = synthetic_trajectories(8, true, noise=5e-4, seed=1, spin=torch.tensor(spin))
    fit = fit_parameters(
        data, BallModel(), fit=("gravity", "drag", "lift", "k_table", "table_friction")
    )
    m = fit.model
    assert m.gravity == pytest.approx(true.gravity, rel=0.01)
    assert m.drag == pytest.approx(true.drag, rel=0.05)
    assert m.lift == pytest.approx(true.lift, rel=0.1)
    np.testing.assert_allclose(m.k_table, true.k_table, atol=0.01)
    # Spin perpendicular to the flight within 10 rad/s (along it only the bounce shows it).
    assert np.abs(fit.states[:, 6:9] - spin)[:, 1].max() < 10.0
    assert fit.n_bounces == 8 and fit.rms < 2e-3


def test_without_bounces_k_is_kept_and_drag_fitted() -> None:
    true = BallModel(drag=0.2)
    data = synthetic_trajectories(10, true, noise=5e-4, seed=4)
    # Only the pre-bounce part of each flight.
    pre = [ObservedTrajectory(d.t[:20], d.pos[:20]) for d in data]
    fit = fit_parameters(pre, BallModel(k_table=(0.7, 0.7, -0.9)))
    assert fit.model.k_table == (0.7, 0.7, -0.9) and fit.n_bounces == 0
    assert np.isnan(fit.std["k_table_x"])
    assert abs(fit.model.drag / 0.2 - 1) < 0.05


def test_a_bounce_with_one_sample_after_it_counts() -> None:
    """The old fitter needed 6 samples after the lowest one; now one is enough."""
    true = BallModel(drag=0.15, k_table=(0.75, 0.65, -0.8))
    data = synthetic_trajectories(12, true, noise=5e-4, seed=7)
    cut = []
    for d in data:
        low = int(d.pos[:, 2].argmin())
        cut.append(ObservedTrajectory(d.t[: low + 2], d.pos[: low + 2]))
    fit = fit_parameters(cut, fit=("drag", "k_table_x", "k_table_z"))
    assert fit.n_bounces == 12
    assert fit.model.k_table[2] == pytest.approx(-0.8, abs=0.03)


def test_an_energy_creating_bounce_is_refused() -> None:
    """Flights sped up by 1.5x at the bounce (as if hit): K_z would be -1.35."""
    model = BallModel(drag=0.1)
    data = synthetic_trajectories(6, model, noise=0.0, seed=2)
    hit = []
    for d in data:
        low = int(d.pos[:, 2].argmin()) + 1
        t, p = d.t, d.pos
        v = (p[low + 1] - p[low - 1]) / (t[low + 1] - t[low - 1])
        after = predict(p[low : low + 1], 1.5 * v[None], float(t[-1] - t[low]), 1 / 63, model)
        n = len(t) - low
        hit.append(ObservedTrajectory(t, torch.cat([p[:low], after.pos[0, :n]])))
    with pytest.raises(ValueError, match=r"^trajectories: the fitted table bounce creates energy"):
        fit_parameters(hit)


def test_accepts_tuples() -> None:
    data = synthetic_trajectories(6, BallModel(), noise=0.0, seed=5)
    fit = fit_parameters([(d.t.numpy(), d.pos.numpy()) for d in data])
    assert rel_errors(fit.model, BallModel()).max() < 0.01


@pytest.mark.parametrize(
    "trajectories, name",
    [
        ([], "trajectories"),
        (ObservedTrajectory(torch.arange(10.0), torch.zeros(10, 3)), "trajectories"),
        ([(torch.arange(10.0).double(), torch.zeros(9, 3).double())], r"trajectories\[0\]\.pos"),
        ([(torch.arange(3.0).double(), torch.zeros(3, 3).double())], r"trajectories\[0\]"),
        ([(torch.arange(10.0).flip(0), torch.zeros(10, 3))], r"trajectories\[0\]\.t"),
        ([(torch.arange(10.0), torch.full((10, 3), float("nan")))], r"trajectories\[0\]\.pos"),
        ([(torch.arange(10.0) * 16.0, torch.zeros(10, 3))], r"trajectories\[0\]\.t.*millisec"),
        (["abc"], r"trajectories\[0\]"),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(trajectories, name) -> None:
    with pytest.raises(ValueError, match=rf"^{name}"):
        fit_parameters(trajectories)


def test_bad_options_raise() -> None:
    data = synthetic_trajectories(2, BallModel(), noise=0.0, seed=6)
    for kw, name in (
        ({"noise": 0.0}, "noise"),
        ({"init_window": -1.0}, "init_window"),
        ({"fit": ("drag", "mass")}, "fit"),
        ({"fit": "drag"}, "fit"),
        ({"model": 1}, "model"),
    ):
        with pytest.raises(ValueError, match=rf"^{name}\b"):
            fit_parameters(data, **kw)
    with pytest.raises(ValueError, match=r"^noise\b"):
        synthetic_trajectories(2, BallModel(), noise=-1.0)
    with pytest.raises(ValueError, match=r"^n\b"):
        synthetic_trajectories(0, BallModel())


def test_the_table_plane_of_data_in_a_tilted_frame() -> None:
    """Flights recorded in a frame tilted by known small angles and shifted in height:
    fitting ``plane`` recovers the tilt and the offset (and K_table as if untilted)."""
    from ttrl.physics.fitting import apply_plane

    true = BallModel(drag=0.15, k_table=(0.7, 0.7, -0.9))
    data = synthetic_trajectories(12, true, rate=120.0, noise=5e-4, seed=8)
    tilt = (0.02, -0.03, 0.01)  # rad, rad, m: the data = inverse of this correction
    ax, ay, dz = tilt
    cx, sx, cy, sy = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay)
    rot = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]]) @ np.array(
        [[1, 0, 0], [0, cx, -sx], [0, sx, cx]]
    )
    moved = [
        ObservedTrajectory(d.t, torch.as_tensor((d.pos.numpy() - [0, 0, dz]) @ rot)) for d in data
    ]
    back = apply_plane(moved[0].pos, tilt)
    torch.testing.assert_close(back, data[0].pos)  # the test's inverse is right
    fit = fit_parameters(moved, fit=("drag", "k_table", "plane"))
    got = (fit.values["tilt_x"], fit.values["tilt_y"], fit.values["height"])
    np.testing.assert_allclose(got, tilt, atol=2e-3)
    np.testing.assert_allclose(fit.model.k_table, true.k_table, atol=0.01)
    assert fit.plane == pytest.approx(got)
