"""Racket-disc distance and event roots against brute force and numpy."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st

from ttrl.envs.geometry import disc_distance, first_root, lever_arms, reach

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


def test_lever_arms_bound_the_racket_distance(arm) -> None:
    lev = lever_arms(arm)
    assert lev.shape == (6,) and bool((lev[:-1] >= lev[1:]).all())
    q = arm.position_limits[:, 0] + torch.rand(2000, 6, dtype=torch.float64) * (
        arm.position_limits[:, 1] - arm.position_limits[:, 0]
    )
    pos, _ = arm.fk(q)
    assert float(pos.norm(dim=-1).max()) <= reach(arm) - arm.racket_radius + 1e-9


def test_racket_pose_matches_pytorch_kinematics() -> None:
    """The simulator's closed-form racket pose against ``Arm.fk_world`` (pytorch-kinematics
    chain built from the URDF description), over random configurations."""
    import copy

    from ttrl.config import load_config
    from ttrl.envs.geometry import RacketPose
    from ttrl.kinematics import Arm

    # The paper's arm, and one with a racket offset that translates and a rotated base.
    cfg = copy.deepcopy(dict(load_config("robot", "paper_arm")))
    cfg["racket_offset"] = {"position": [0.03, -0.02, 0.05], "rpy_deg": [10.0, -5.0, -90.0]}
    cfg["base"] = {"position": [-1.55, 0.1, 0.70], "rpy_deg": [3.0, -2.0, 25.0]}
    for arm in (Arm.default(), Arm.from_config(cfg)):
        gen = torch.Generator().manual_seed(3)
        lim = arm.position_limits
        u = torch.rand(500, 6, generator=gen, dtype=torch.float64)
        q = lim[:, 0] + (lim[:, 1] - lim[:, 0]) * u
        pos_ref, rot_ref = arm.fk_world(q)  # pytorch-kinematics
        racket = RacketPose(arm)
        # The numba kernel (CPU) and the torch ops (other devices, autograd).
        for pos, rot in (racket(q), racket.torch_pose(q)):
            assert torch.allclose(pos, pos_ref, atol=1e-12, rtol=0.0)
            assert torch.allclose(rot, rot_ref, atol=1e-12, rtol=0.0)
