"""Racket-disc distance and event roots against brute force and numpy."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st

from ttrl.envs.geometry import disc_distance, first_root

R, HT = 0.075, 0.005


def _brute(p: np.ndarray) -> float:
    """Distance to the solid cylinder by dense sampling of its surface (outside points)."""
    th = np.linspace(0, 2 * np.pi, 721)
    rr = np.linspace(0, R, 151)
    zz = np.linspace(-HT, HT, 21)
    caps = np.stack(np.meshgrid(rr, th, [-HT, HT], indexing="ij"), -1).reshape(-1, 3)
    side = np.stack(np.meshgrid([R], th, zz, indexing="ij"), -1).reshape(-1, 3)
    pts = np.concatenate([caps, side])
    xyz = np.stack([pts[:, 0] * np.cos(pts[:, 1]), pts[:, 0] * np.sin(pts[:, 1]), pts[:, 2]], -1)
    return float(np.linalg.norm(xyz - p, axis=-1).min())


@settings(max_examples=40, deadline=None)
@given(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.floats(-0.1, 0.1))
def test_disc_distance_matches_brute_force(x: float, y: float, z: float) -> None:
    p = np.array([x, y, z])
    d = float(disc_distance(torch.tensor(p), R, HT))
    inside = np.hypot(x, y) <= R and abs(z) <= HT
    if inside:
        assert d <= 0 and abs(d + min(R - np.hypot(x, y), HT - abs(z))) < 1e-12
    else:
        assert abs(d - _brute(p)) < 1.5e-3  # sampling resolution of the brute force


@settings(max_examples=80, deadline=None)
@given(st.floats(-1, 1), st.floats(-10, 10), st.floats(-30, 30))
# Found by hypothesis in CI: just past the level and moving away, the next crossing is
# the later root, not s = 0.
@example(-1.2038653047855692e-76, -0.00390625, 1.0)
# Found by hypothesis: the discriminant of such tiny coefficients underflowed to 0.
@example(-2.2125954368750077e-259, 2.2250738585e-313, 7.087094272697396e-150)
def test_first_root_is_the_first_sign_change(c0: float, c1: float, c2: float) -> None:
    h = 0.01
    s = float(
        first_root(
            torch.tensor(c0, dtype=torch.float64),
            torch.tensor(c1, dtype=torch.float64),
            torch.tensor(c2, dtype=torch.float64),
            h,
        )
    )

    def poly(x):
        return c0 + c1 * x + 0.5 * c2 * x * x

    grid = np.linspace(0.0, h, 20001)
    vals = poly(grid)
    change = np.nonzero(np.sign(vals[1:]) != np.sign(vals[:-1]))[0]
    if c0 == 0.0:
        assert s == 0.0
    elif change.size:  # a crossing inside [0, h]: s is the first one
        assert grid[change[0]] - 1e-9 <= s <= grid[change[0] + 1] + 1e-9
        assert abs(poly(s)) < 1e-9 * (1 + abs(c1) + abs(c2))
    else:
        assert s == h or abs(poly(s)) < 1e-12
