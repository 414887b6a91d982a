"""The whole pipeline on rendered sequences: 3D error across the table (issue 16: median
< 10 mm) against the simulated ball, and the robustness cases: a frame missing from one
camera, an over-exposed frame, a second ball-like blob, no ball at all."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from ttrl.physics import BallModel, predict
from ttrl.vision import StereoConfig
from ttrl.vision.pipeline import StereoPipeline

PERIOD = 1.0 / 63.0


@pytest.fixture(scope="module")
def pipe() -> StereoPipeline:
    return StereoPipeline(StereoConfig())


def _ball(p0, v0, t_end: float = 0.7):
    """Position function of a simulated flight (ttrl.physics.predict, RK4 + bounce)."""
    tr = predict(torch.tensor([p0], dtype=torch.float64), torch.tensor([v0], dtype=torch.float64),
                 t_end, 5e-4, BallModel())  # fmt: skip
    tt, pp = tr.t.numpy(), tr.pos[0].numpy()
    return lambda t: np.stack([np.interp(t, tt, pp[:, d]) for d in range(3)], -1)


def _run(pipe: StereoPipeline, at, n: int = 12, phase: float = 0.4, corrupt=None, t0=0.01):
    t_a = t0 + np.arange(n) * PERIOD
    t_b = t0 + (phase - 1.0) * PERIOD + np.arange(n + 1) * PERIOD
    return pipe.run(t_a, at(pipe.exposure_times(t_a)), t_b, at(pipe.exposure_times(t_b)),
                    corrupt=corrupt)  # fmt: skip


def test_error_across_the_table(pipe: StereoPipeline) -> None:
    rng = np.random.default_rng(0)
    errs = []
    for _ in range(4):  # launches from the opponent's end to the robot's, through a bounce
        p0 = [1.5, rng.uniform(-0.4, 0.4), 0.76 + rng.uniform(0.1, 0.3)]
        v0 = [rng.uniform(-6.0, -4.5), rng.uniform(-0.5, 0.5), rng.uniform(0.5, 1.5)]
        at = _ball(p0, v0)
        seq = _run(pipe, at, n=36, phase=rng.uniform(), t0=0.02)
        ok = np.isfinite(seq.frame_pos[:, 0])
        assert ok.mean() > 0.8
        errs += list(np.linalg.norm(seq.frame_pos[ok] - at(seq.frame_times[ok]), axis=-1))
    assert np.median(errs) < 0.010 and np.percentile(errs, 95) < 0.02, np.median(errs)


def test_lost_frame_of_one_camera(pipe: StereoPipeline) -> None:
    at = _ball([1.4, 0.1, 1.0], [-5.0, 0.0, 1.0])
    lose_b = _run(pipe, at, corrupt=lambda cam, k, img: None if (cam, k) == (1, 5) else img)
    # Camera b's neighbours bridge its lost frame: every a frame still triangulates.
    assert all(s in ("init", "updated") for s in lose_b.status[1:])
    lose_a = _run(pipe, at, corrupt=lambda cam, k, img: None if (cam, k) == (0, 5) else img)
    assert lose_a.status[5] == "coasted" and lose_a.status[6] == "updated"
    assert np.isnan(lose_a.frame_pos[5, 0])


def test_over_exposed_frame_and_a_second_blob(pipe: StereoPipeline) -> None:
    at = _ball([1.4, -0.1, 1.0], [-5.5, 0.2, 1.2])
    burn = _run(pipe, at, corrupt=lambda cam, k, img: cv2.convertScaleAbs(img, alpha=6.0)
                if (cam, k) == (0, 6) else img)  # fmt: skip
    assert burn.status[6] == "coasted" and burn.status[7] == "updated"
    assert burn.detections[0][6].reason == "over-exposed"

    cam_a = pipe.cameras[0]

    def blob(cam: int, k: int, img: np.ndarray) -> np.ndarray:
        if (cam, k) != (0, 7):
            return img
        u, v = cam_a.project(at(pipe.exposure_times(np.array([0.01 + 7 * PERIOD]))[0]).mean(0))[0]
        out = img.copy()
        cv2.circle(out, (int(u) + 40, int(v) + 25), 7, (0, 128, 255), -1, cv2.LINE_AA)
        return out

    two = _run(pipe, at, corrupt=blob)
    assert two.status[7] == "updated"  # the ROI and the prediction pick the right ball
    err = np.linalg.norm(two.frame_pos[7] - at(np.array([0.01 + 7 * PERIOD]))[0])
    assert err < 0.01
    assert two.detections[0][7].confidence < 1.0


def test_no_ball_in_view(pipe: StereoPipeline) -> None:
    at = _ball([1.4, 0.0, 1.0], [-5.0, 0.0, 1.0])
    none = _run(pipe, lambda t: at(t) + [0.0, 0.0, 10.0])  # above the cameras: never seen
    assert len(none.times) == 0 and set(none.status) == {"lost"}
    assert np.isnan(none.track_pos).all()
