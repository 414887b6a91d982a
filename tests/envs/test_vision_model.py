"""Vision observation model (IV-A): 63 Hz frames, noise, dropout, state estimate."""

from __future__ import annotations

import math

import pytest
import torch

from ttrl.envs import TableTennisEnv
from ttrl.envs.config import EnvConfig, VisionConfig
from ttrl.envs.vision_model import frame_times, observe


def test_frame_times_without_dropout() -> None:
    cfg = VisionConfig()
    t = frame_times(50, cfg, torch.Generator().manual_seed(0))
    assert t.shape == (50, 7)
    assert torch.allclose(t.diff(dim=-1), torch.full((50, 6), 1 / 63, dtype=t.dtype))
    assert bool((t[:, 0] >= 0).all() and (t[:, 0] <= 1 / 63).all())


def test_dropout_keeps_seven_frames_on_the_63hz_grid() -> None:
    cfg = VisionConfig(dropout=0.4)
    t = frame_times(2000, cfg, torch.Generator().manual_seed(1))
    gaps = t.diff(dim=-1) * 63.0
    assert bool((gaps > 0.99).all())
    assert torch.allclose(gaps, gaps.round(), atol=1e-9)
    # Geometric gaps: mean frames per detection 1 / (1 - p).
    assert abs(float(gaps.mean()) - 1 / 0.6) < 0.05


def test_noise_level_and_noise_free_estimate() -> None:
    n = 4000
    t = torch.arange(7, dtype=torch.float64).expand(n, 7) / 63.0
    p0 = torch.tensor([1.3, 0.1, 1.0], dtype=torch.float64)
    v0 = torch.tensor([-5.0, 0.3, 1.2], dtype=torch.float64)
    g = torch.tensor([0, 0, -9.8], dtype=torch.float64)
    true = p0 + v0 * t[..., None] + 0.5 * g * t[..., None] ** 2  # exactly the fitted model
    cfg = VisionConfig(noise_std=0.003)
    obs = observe(true, t, cfg, torch.Generator().manual_seed(2))
    assert abs(float((obs.pos - true).std()) - 0.003) < 1e-4
    clean = observe(true[:3], t[:3], VisionConfig(noise_std=0.0), torch.Generator())
    t_last = 6 / 63
    assert torch.allclose(
        clean.est_pos, (p0 + v0 * t_last + 0.5 * g * t_last**2).expand(3, 3), atol=1e-9
    )
    assert torch.allclose(clean.est_vel, (v0 + g * t_last).expand(3, 3), atol=1e-7)
    assert torch.allclose(clean.relative_times[0, -1], torch.zeros((), dtype=torch.float64))
    assert math.isclose(float(clean.relative_times[0, 0]), -6 / 63)


def test_per_axis_noise() -> None:
    n = 20000
    t = torch.arange(7, dtype=torch.float64).expand(n, 7) / 63.0
    true = torch.zeros(n, 7, 3, dtype=torch.float64)
    cfg = VisionConfig(noise_std_xyz=(0.001, 0.002, 0.004))
    obs = observe(true, t, cfg, torch.Generator().manual_seed(3))
    std = obs.pos.reshape(-1, 3).std(0)
    assert torch.allclose(std, torch.tensor([0.001, 0.002, 0.004], dtype=torch.float64), rtol=0.02)
    with pytest.raises(ValueError, match="vision.noise_std_xyz"):
        VisionConfig(noise_std_xyz=(0.001, -1.0, 0.0))


def test_observation_vision_renders_and_tracks() -> None:
    # The default stays the Gaussian noise model (the Table III sweep's observation).
    assert EnvConfig().observation == "noise"
    cfg = {"observation": "vision", "backend": "pybullet"}
    env = TableTennisEnv(cfg, batch_size=3, seed=4)
    ref = TableTennisEnv({"backend": "pybullet"}, batch_size=3, seed=4)
    try:
        td = env.reset()
        ref.reset()
        ep = env.episode
        assert ep is not None and ref.episode is not None
        # Same launches and targets as the noise model from the same seed.
        assert torch.equal(ep.launch.pos, ref.episode.launch.pos)
        assert torch.equal(ep.target, ref.episode.target)
        truth = env.simulator.observe(ep.launch, ep.obs.times)
        err = (ep.obs.pos - truth).norm(dim=-1)
        assert float(err.median()) < 0.002 and float(err.max()) < 0.01
        gaps = ep.obs.times.diff(dim=-1) * 63.0
        assert bool((gaps > 0.99).all()) and torch.allclose(gaps, gaps.round(), atol=1e-6)
        assert bool(torch.isfinite(td["ball_state"]).all())
        out = env.step(td.set("action", env.action_spec.zero()))
        assert out["next", "done"].all()
    finally:
        env.close()
        ref.close()


def test_unseen_ball_is_nan_not_an_exception() -> None:
    away = {"target": [0.0, 0.0, 10.0]}  # both cameras look at the ceiling
    cams = [{"name": "left", **away}, {"name": "right", "position": [0.0, 1.1, 3.0], **away}]
    env = TableTennisEnv({"observation": "vision", "stereo": {"cameras": cams}}, batch_size=2,
                         seed=0)  # fmt: skip
    td = env.reset()
    assert env.vision is not None and env.vision.stats["unseen"] == 2
    assert bool(torch.isnan(td["ball_state"]).all())
    out = env.step(td.set("action", env.action_spec.zero()))
    assert not out["next", "info", "hit"].any()
