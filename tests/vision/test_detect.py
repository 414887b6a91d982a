"""Ball detection (IV-A): sub-pixel centres against independent references (OpenCV's own
sub-pixel circle drawing, the analytic projection of the ball), the ROI and its fallback,
the robustness cases of issue 16 and bad input."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from _rig import exposure_path, random_balls

from ttrl.vision import BallDetector, DetectorConfig, FrameRenderer, RenderConfig

SHIFT = 8  # sub-pixel bits for the hand-drawn references


def _disc_frame(
    centres: list[tuple[float, float]], radius: float = 7.0
) -> tuple[np.ndarray, np.ndarray]:
    """(background, frame): a blue-grey plane and orange discs drawn by OpenCV at sub-pixel
    centres (the reference the detector must recover)."""
    bg = np.full((240, 320, 3), (110, 70, 40), dtype=np.uint8)
    img = bg.copy()
    for u, v in centres:
        c = (int(round(u * 2**SHIFT)), int(round(v * 2**SHIFT)))
        cv2.circle(img, c, int(round(radius * 2**SHIFT)), (0, 128, 255), -1, cv2.LINE_AA, SHIFT)
    return bg, img


def test_subpixel_centre_of_drawn_discs() -> None:
    rng = np.random.default_rng(0)
    errs = []
    for _ in range(20):
        u, v = rng.uniform(40, 280), rng.uniform(40, 200)
        bg, img = _disc_frame([(u, v)])
        det = BallDetector(DetectorConfig(), bg).detect(img)
        assert det.found and det.reason == "ok"
        errs.append(math.hypot(det.center[0] - u, det.center[1] - v))
        assert abs(det.radius - 7.0) < 1.0
    # Whole-pixel (integer) centroids would be off by up to 0.7 px, 0.38 on average.
    assert np.median(errs) < 0.05 and max(errs) < 0.15, errs


def test_rendered_balls_across_the_table(renderer: FrameRenderer) -> None:
    cam, cfg = renderer.camera, renderer.cfg
    det = BallDetector(DetectorConfig(), renderer.background)
    pos, vel = random_balls(40, seed=1)
    errs, radius_err = [], []
    for p, v in zip(pos, vel, strict=True):
        path = exposure_path(p, v, cfg.exposure, cfg.blur_samples)
        # Reference: OpenCV's projection of the rendered positions, averaged over the
        # exposure (the mid-exposure image of the ball), and the pinhole radius f r / z.
        uv = cv2.projectPoints(path, cam.rvec, cam.t, cam.K, cam.dist)[0].reshape(-1, 2).mean(0)
        z = float(np.mean(path @ cam.R[2] + cam.t[2]))
        d = det.detect(renderer.render(path))
        assert d.found, (p, d)
        errs.append(float(np.hypot(*(np.array(d.center) - uv))))
        radius_err.append(abs(d.radius - cam.K[0, 0] * 0.02 / z))
    assert np.median(errs) < 0.1 and np.percentile(errs, 90) < 0.3, np.round(errs, 3)
    assert np.median(radius_err) < 1.0


def test_roi_and_full_frame_fallback(renderer: FrameRenderer) -> None:
    det = BallDetector(DetectorConfig(), renderer.background)
    path = np.array([[0.4, 0.2, 1.0]])
    u, v = renderer.camera.project(path)[0]
    img = renderer.render(path)
    full = det.detect(img)
    roi = det.detect(img, predicted=(u + 10.0, v - 8.0))
    assert full.found and not full.roi
    assert roi.found and roi.roi
    assert np.allclose(roi.center, full.center, atol=0.05)
    far = det.detect(img, predicted=(50.0, 50.0))  # a wrong prediction: the whole frame
    assert far.found and not far.roi and np.allclose(far.center, full.center, atol=0.05)
    # A radius prediction far from the truth rejects the ball.
    assert not det.detect(img, expected_radius=25.0).found


def test_no_ball_two_balls_and_prediction() -> None:
    bg, empty = _disc_frame([])
    det = BallDetector(DetectorConfig(), bg)
    none = det.detect(empty)
    assert not none.found and none.reason == "no ball" and math.isnan(none.center[0])
    _, one = _disc_frame([(100.3, 120.7)])
    _, two = _disc_frame([(100.3, 120.7), (220.6, 80.2)])
    single, double = det.detect(one), det.detect(two)
    assert double.found and double.reason == "ambiguous"
    assert double.confidence < 0.75 * single.confidence
    near = det.detect(two, predicted=(218.0, 83.0))
    assert near.found and math.hypot(near.center[0] - 220.6, near.center[1] - 80.2) < 0.15


def test_over_exposed_and_clipped(renderer: FrameRenderer) -> None:
    det = BallDetector(DetectorConfig(), renderer.background)
    path = np.array([[0.2, -0.1, 1.0]])
    normal = det.detect(renderer.render(path))
    assert normal.found and normal.reason == "ok"
    burnt = det.detect(renderer.render(path, gain=6.0))  # everything saturates
    assert not burnt.found or burnt.confidence < normal.confidence
    # A ball half outside the image (left edge): found with lower confidence, or not.
    bg, _ = _disc_frame([])
    det2 = BallDetector(DetectorConfig(), bg)
    _, cut = _disc_frame([(2.0, 100.0)])
    d = det2.detect(cut)
    assert not d.found or (d.reason == "clipped" and d.confidence <= 0.5)
    _, gone = _disc_frame([(-6.5, 100.0)])  # a sliver
    assert not det2.detect(gone).found or det2.detect(gone).confidence <= 0.5


def test_white_ball_preset(cameras) -> None:
    r = FrameRenderer(cameras[1], RenderConfig(ball="white"))
    det = BallDetector(DetectorConfig(ball="white"), r.background)
    p = np.array([[-0.6, 0.3, 0.95]])
    d = det.detect(r.render(p))
    assert d.found
    assert np.hypot(*(np.array(d.center) - r.camera.project(p)[0])) < 0.3
    # The orange preset does not see a white ball.
    assert not BallDetector(DetectorConfig(), r.background).detect(r.render(p)).found


def test_mog2_background_learns_the_scene(cameras) -> None:
    r = FrameRenderer(cameras[0], RenderConfig(clutter=20))
    det = BallDetector(DetectorConfig(background="mog2"))
    for _ in range(15):
        assert not det.detect(r.render(None)).found  # clutter includes orange objects
    p = np.array([[0.8, 0.0, 1.1]])
    d = det.detect(r.render(p))
    assert d.found and np.hypot(*(np.array(d.center) - r.camera.project(p)[0])) < 0.5


def test_bad_input_names_the_argument() -> None:
    bg, img = _disc_frame([(100.0, 100.0)])
    det = BallDetector(DetectorConfig(), bg)
    with pytest.raises(ValueError, match="frame: expected dtype uint8"):
        det.detect(img.astype(np.float32))
    with pytest.raises(ValueError, match=r"frame: expected shape \[H, W, 3\]"):
        det.detect(img[..., 0])
    with pytest.raises(ValueError, match="frame: expected 320x240"):
        det.detect(img[:100])
    with pytest.raises(ValueError, match="frame: expected a numpy array"):
        det.detect([[1, 2, 3]])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="predicted"):
        det.detect(img, predicted=(1.0,))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="expected_radius"):
        det.detect(img, expected_radius=-1.0)
    with pytest.raises(ValueError, match="background"):
        BallDetector(DetectorConfig()).detect(img)
    with pytest.raises(ValueError, match="detector.ball"):
        DetectorConfig(ball="pink")
    with pytest.raises(ValueError, match="detector.radius"):
        DetectorConfig(radius=(5.0, 2.0))
