"""robot.vision.StereoSampler, the live path from two cameras' frames to 3D samples, on frames
rendered of a ball on a hand-written straight flight: samples where the flight is, in time
order, none twice; a blob seen by one camera only is no sample."""

from __future__ import annotations

import numpy as np
import pytest

from robot.vision import StereoSampler
from ttrl.vision import Camera, DetectorConfig, FrameRenderer, RenderConfig, StereoConfig

RATE = 63.0
P0 = np.array([1.2, 0.3, 1.1])  # launched from the opponent's side, world frame [m]
V = np.array([-4.5, -0.6, 0.4])  # [m/s]; no gravity: the reference is p0 + v t by hand
EXPOSURE = 0.0065


def _rig() -> tuple[list[Camera], list[FrameRenderer]]:
    cams = [Camera.look_at(c.name, c.position, c.target, c.focal_px, c.size)
            for c in StereoConfig().cameras]  # fmt: skip
    cfg = RenderConfig(exposure=EXPOSURE, clutter=12, noise_std=2.0)
    return cams, [FrameRenderer(c, cfg) for c in cams]


def _path(t: float) -> np.ndarray:
    s = np.linspace(-0.5, 0.5, 7)[:, None] * EXPOSURE
    return P0 + (t + s) * V


def test_samples_follow_the_flight() -> None:
    cams, renderers = _rig()
    sampler = StereoSampler(cams, DetectorConfig(), max_gap=0.035)
    for i, r in enumerate(renderers):
        sampler.add_frame(i, -1.0, r.render(None))  # static background: the first frame
    t_a = 0.01 + np.arange(20) / RATE
    t_b = t_a + 0.4 / RATE  # camera b 6 ms behind a
    got = []
    for ta, tb in zip(t_a, t_b, strict=True):
        assert sampler.add_frame(0, ta, renderers[0].render(_path(ta)))
        assert sampler.add_frame(1, tb, renderers[1].render(_path(tb)))
        got += sampler.poll()
    times = np.array([t for t, _ in got])
    pos = np.stack([p for _, p in got])
    # Every camera-a frame that b's frames bracket (all but the first, which comes before
    # b's first), once each, in order.
    np.testing.assert_array_equal(times, t_a[1:])
    err = np.linalg.norm(pos - (P0 + times[:, None] * V), axis=-1)
    # Linear interpolation of b over 16 ms of a straight flight is exact; what remains is
    # the detectors' sub-pixel error (about 0.3 px, a few mm at 2.5 m).
    assert err.max() < 0.006, err
    # After the first two detections the region of interest was searched (fast), not
    # the frame: the detector timings exist for every frame.
    assert len(sampler.detect_wall) == 40


def test_a_ball_one_camera_misses_is_no_sample() -> None:
    cams, renderers = _rig()
    sampler = StereoSampler(cams, DetectorConfig(), max_gap=0.035)
    for i, r in enumerate(renderers):
        sampler.set_background(i, r.render(None))
    t = 0.2 + np.arange(6) / RATE
    for k, tk in enumerate(t):
        sampler.add_frame(0, tk, renderers[0].render(_path(tk)))
        # Camera b sees a ball 30 cm along x from a's (across the epipolar plane, which
        # holds the cameras' y baseline): the two rays pass far apart.
        shifted = _path(tk + 0.002) + np.array([0.3, 0.0, 0.0])
        sampler.add_frame(1, tk + 0.002, renderers[1].render(shifted if k < 3 else None))
    assert sampler.poll() == []
    with pytest.raises(ValueError, match="cameras: the stereo rig has 2"):
        StereoSampler(cams[:1], DetectorConfig(), 0.035)
