"""Helpers of the vision tests: the default stereo rig, random balls over the table."""

from __future__ import annotations

import numpy as np

from ttrl.vision import Camera, StereoConfig


def rig_cameras() -> list[Camera]:
    """The two ceiling cameras of the default config."""
    return [
        Camera.look_at(c.name, c.position, c.target, c.focal_px, c.size)
        for c in StereoConfig().cameras
    ]


def random_balls(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` ball positions over the table (0.05-0.55 m above it) and velocities of the
    paper's evaluation speeds (4-7 m/s towards the robot)."""
    rng = np.random.default_rng(seed)
    pos = np.stack(
        [rng.uniform(-1.3, 1.3, n), rng.uniform(-0.7, 0.7, n), rng.uniform(0.81, 1.31, n)], -1
    )
    vel = np.stack([rng.uniform(-7, -4, n), rng.uniform(-1, 1, n), rng.uniform(-3, 3, n)], -1)
    return pos, vel


def exposure_path(pos: np.ndarray, vel: np.ndarray, exposure: float, samples: int) -> np.ndarray:
    """``[samples, 3]`` straight-line positions over the exposure centred on ``pos``."""
    s = np.linspace(-0.5, 0.5, samples)[:, None]
    return pos + s * exposure * vel
