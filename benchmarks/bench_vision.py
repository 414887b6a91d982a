"""Ball detection latency per 1280x800 frame: with the region of interest vs the whole frame.

Rendered frames of the default rig's left camera (motion blur, noise, clutter), balls over
the whole table. Each frame is detected twice, alternating: with the ROI around a predicted
position (the true one plus up to 10 px of tracker error, as the pipeline's prediction) and
on the whole frame (the baseline, what the detector does when the ball is lost), one OpenCV
thread. Also the whole frame with the colour conversion over the full image (no foreground
gating: the straightforward HSV-then-background order of the paper's description). Prints
p50 / p90 [ms] and the ratios; the target is < 3.5 ms with the ROI (IV-A's figure).

    python benchmarks/bench_vision.py [--frames 300]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from ttrl.envs.config import EnvConfig
from ttrl.vision import BallDetector, FrameRenderer
from ttrl.vision.pipeline import rig_cameras


def _full_hsv(det: BallDetector, frame: np.ndarray) -> None:
    """Baseline: HSV threshold on the whole frame, then the background difference, contours."""
    cfg = det.cfg
    lo, hi = cfg.hsv_range
    mask = cv2.inRange(cv2.cvtColor(frame, cv2.COLOR_BGR2HSV), np.array(lo), np.array(hi))
    assert det.background is not None
    diff = cv2.cvtColor(cv2.absdiff(frame, det.background), cv2.COLOR_BGR2GRAY)
    mask = cv2.bitwise_and(mask, cv2.inRange(diff, cfg.fg_threshold, 255))
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    cfg = EnvConfig.default().stereo
    cam = rig_cameras(cfg)[0]
    renderer = FrameRenderer(cam, cfg.render)
    det = BallDetector(cfg.detector, renderer.background)
    rng = np.random.default_rng(args.seed)
    t_roi, t_full, t_base, found = [], [], [], [0, 0]
    clock = time.perf_counter
    for _ in range(args.frames):
        p = np.array([rng.uniform(-1.3, 1.3), rng.uniform(-0.7, 0.7), rng.uniform(0.81, 1.31)])
        v = np.array([rng.uniform(-7, -4), rng.uniform(-1, 1), rng.uniform(-3, 3)])
        path = (
            p + np.linspace(-0.5, 0.5, cfg.render.blur_samples)[:, None] * cfg.render.exposure * v
        )
        frame = renderer.render(path)
        pred = cam.project(path).mean(0) + rng.uniform(-10, 10, 2)
        t0 = clock()
        a = det.detect(frame, predicted=(float(pred[0]), float(pred[1])))
        t1 = clock()
        b = det.detect(frame)
        t2 = clock()
        _full_hsv(det, frame)
        t3 = clock()
        t_roi.append(t1 - t0)
        t_full.append(t2 - t1)
        t_base.append(t3 - t2)
        found[0] += a.found and a.roi
        found[1] += b.found

    def q(x: list[float]) -> str:
        return f"p50 {1e3 * np.median(x):.3f} ms, p90 {1e3 * np.percentile(x, 90):.3f} ms"

    w, h = cam.size
    print(f"{args.frames} frames {w}x{h}, one OpenCV thread")
    print(f"ROI ({2 * cfg.detector.roi_half + 1} px square): {q(t_roi)}  found in ROI {found[0]}")
    print(f"whole frame (foreground-gated colour): {q(t_full)}  found {found[1]}")
    print(f"whole frame, HSV over the full image (baseline): {q(t_base)}")
    verdict = "met" if np.median(t_roi) < 3.5e-3 else "missed"
    print(f"ratio whole frame / ROI (p50): {np.median(t_full) / np.median(t_roi):.1f}x; "
          f"HSV baseline / ROI: {np.median(t_base) / np.median(t_roi):.1f}x; "
          f"target < 3.5 ms with ROI: {verdict}")  # fmt: skip


if __name__ == "__main__":
    main()
