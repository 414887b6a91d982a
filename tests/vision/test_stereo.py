"""Triangulation, its error model and timestamp interpolation against independent
references: exact projections, a Monte Carlo of pixel noise, hand-computed interpolation."""

from __future__ import annotations

import numpy as np
import pytest
from _rig import rig_cameras

from ttrl.vision.stereo import interpolate_track, triangulate, triangulation_covariance


def _table_points(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack(
        [rng.uniform(-1.4, 1.4, n), rng.uniform(-0.75, 0.75, n), rng.uniform(0.78, 1.4, n)], -1
    )


def test_exact_pixels_give_the_points_back() -> None:
    a, b = rig_cameras()
    pts = _table_points(200, 0)
    x, err = triangulate(a, b, a.project(pts), b.project(pts))
    assert np.abs(x - pts).max() < 1e-9 and err.max() < 1e-6


def test_distorted_cameras() -> None:
    from ttrl.vision.camera import Camera

    a0, b0 = rig_cameras()
    dist = np.array([-0.12, 0.03, 0.001, -0.0005, 0.0])
    a, b = (Camera(c.name, c.K, dist, c.R, c.t, c.size) for c in (a0, b0))
    pts = _table_points(50, 1)
    x, err = triangulate(a, b, a.project(pts), b.project(pts))
    assert np.abs(x - pts).max() < 1e-6 and err.max() < 1e-4
    # Ignoring the distortion would be off by centimetres: the test can tell.
    x0, _ = triangulate(a0, b0, a.project(pts), b.project(pts))
    assert np.abs(x0 - pts).max() > 0.01


def test_covariance_matches_a_monte_carlo() -> None:
    a, b = rig_cameras()
    p = np.array([[-0.9, 0.4, 1.1]])
    sigma = 0.5
    rng = np.random.default_rng(2)
    n = 4000
    ua = a.project(p) + rng.normal(0, sigma, (n, 2))
    ub = b.project(p) + rng.normal(0, sigma, (n, 2))
    x, err = triangulate(a, b, ua, ub)
    emp = np.cov((x - p).T)
    model = triangulation_covariance(a, b, p, sigma)[0]
    # Every direction's variance within 10 % (the Monte Carlo's own error is ~3 %).
    for d in np.linalg.eigh(model)[1].T:
        assert abs(d @ emp @ d / (d @ model @ d) - 1) < 0.1
    # A wrong pair (another point in camera b) has a large reprojection error.
    _, bad = triangulate(a, b, a.project(p), b.project(p + [[0.1, 0.0, 0.0]]))
    assert bad[0] > 10 * np.median(err)


def test_interpolation_between_frames() -> None:
    t = np.array([0.0, 0.01, 0.02, 0.03, 0.05])
    uv = np.array([[0, 0], [10, 20], [20, 40], [30, 60], [50, 100]], dtype=float)
    valid = np.array([True, True, False, True, True])
    tq = np.array([-0.001, 0.005, 0.015, 0.025, 0.03, 0.04, 0.06])
    out, ok = interpolate_track(tq, t, uv, valid, max_gap=0.0201)
    assert ok.tolist() == [False, True, True, True, True, True, False]
    assert np.allclose(out[1], [5, 10]) and np.allclose(out[2], [15, 30])  # across the lost frame
    assert np.allclose(out[4], [30, 60]) and np.allclose(out[5], [40, 80])
    short, ok2 = interpolate_track(tq, t, uv, valid, max_gap=0.015)
    assert not ok2[2] and not ok2[3] and ok2[1]  # a gap over 15 ms is not bridged
    with pytest.raises(ValueError, match="t: expected strictly increasing"):
        interpolate_track(tq, t[::-1], uv, valid, 0.02)
    with pytest.raises(ValueError, match="uv_b"):
        a, b = rig_cameras()
        triangulate(a, b, uv[:2], uv[:3])
