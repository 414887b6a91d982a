"""Arm.fk / jacobian / link_points / lever_bounds against an independent Table II reference,
on both FK paths (the fast kernel and the pytorch-kinematics reference: ``path`` fixture),
and the two paths against each other at the stated tolerance (1e-12 m, 1e-12)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _dh_reference import BASE_IN_WORLD, frames, racket_pose, rot_log
from hypothesis import given, settings
from hypothesis import strategies as st

from ttrl.frames import Table
from ttrl.kinematics import Arm, reference_path

ARM = Arm.default()
LIM = ARM.position_limits


def random_q(n: int, seed: int, margin: float = 0.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(n, 6, generator=g, dtype=torch.float64)
    lo, hi = LIM[:, 0] + margin, LIM[:, 1] - margin
    return lo + u * (hi - lo)


def test_fk_matches_hand_written_dh_product(path: str) -> None:
    q = random_q(200, 0)
    pos, rot = ARM.fk(q)
    ref = np.stack([racket_pose(qi) for qi in q.numpy()])
    np.testing.assert_allclose(pos.numpy(), ref[:, :3, 3], rtol=0, atol=1e-12)  # issue: 1e-9 m
    np.testing.assert_allclose(rot.numpy(), ref[:, :3, :3], rtol=0, atol=1e-12)
    pos2, rot2, _ = ARM.fk_jacobian(q.reshape(4, 50, 6))  # batch dims kept
    np.testing.assert_allclose(pos2.reshape(-1, 3).numpy(), ref[:, :3, 3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(rot2.reshape(-1, 3, 3).numpy(), ref[:, :3, :3], rtol=0, atol=1e-12)
    pos_w, rot_w = ARM.fk_world(q)
    np.testing.assert_allclose(pos_w.numpy(), ref[:, :3, 3] + BASE_IN_WORLD, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rot_w.numpy(), ref[:, :3, :3], rtol=0, atol=1e-12)


def test_fast_path_agrees_with_pytorch_kinematics() -> None:
    """The stated tolerance between the two paths (1e-12), also far outside the limits and for
    a rotated base (world frame), pose, Jacobian and link points."""
    g = torch.Generator().manual_seed(11)
    q = torch.cat([random_q(300, 12), 40.0 * torch.randn(100, 6, generator=g, dtype=torch.float64)])
    arm = Arm(ARM.dh, base_position=(1.0, -2.0, 0.5), base_rpy=(0.3, -0.7, 2.5),
              racket_position=(0.01, -0.02, 0.03), racket_rpy=(0.2, 0.1, -1.0))  # fmt: skip
    for a in (ARM, arm):
        fast = (*a.fk_jacobian(q), *a.fk_world(q), a.link_points(q))
        with reference_path():
            ref = (*a.fk_jacobian(q), *a.fk_world(q), a.link_points(q))
        for x, y in zip(fast, ref, strict=True):
            torch.testing.assert_close(x, y, atol=1e-12, rtol=0)


def test_fk_known_configuration() -> None:
    # Hand derivation at q = 0 from Table II: shoulder at z = 0.18, upper arm 0.5 up to the
    # elbow (z = 0.68), elbow offset a3 = 0.07 further up, forearm d4 = 0.5 along +x, wrist
    # offset d5 = 0.08 along +y, flange d6 = 0.2 straight up: racket centre
    # (0.5, 0.08, 0.95) in the base frame, racket normal +z.
    pos, rot = ARM.fk(torch.zeros(6, dtype=torch.float64))
    np.testing.assert_allclose(pos.numpy(), [0.5, 0.08, 0.95], atol=1e-12)
    np.testing.assert_allclose(rot[:, 2].numpy(), [0.0, 0.0, 1.0], atol=1e-12)


def test_fk_batch_shapes_and_float32() -> None:
    q = random_q(24, 1).reshape(2, 3, 4, 6)
    pos, rot = ARM.fk(q)
    assert pos.shape == (2, 3, 4, 3) and rot.shape == (2, 3, 4, 3, 3)
    pos32, rot32 = ARM.fk(q.float())
    assert pos32.dtype == torch.float32
    torch.testing.assert_close(pos32.double(), pos, atol=1e-5, rtol=0)
    torch.testing.assert_close(rot32.double(), rot, atol=1e-5, rtol=0)
    empty_pos, _ = ARM.fk(torch.zeros(0, 6, dtype=torch.float64))
    assert empty_pos.shape == (0, 3)


def test_fk_world_and_frame_helpers() -> None:
    q = random_q(50, 2)
    pos_b, rot_b = ARM.fk(q)
    pos_w, rot_w = ARM.fk_world(q)
    np.testing.assert_allclose(pos_w.numpy(), pos_b.numpy() + BASE_IN_WORLD, atol=1e-12)
    np.testing.assert_allclose(rot_w.numpy(), rot_b.numpy(), atol=1e-12)  # base not rotated
    torch.testing.assert_close(ARM.world_to_base(pos_w), pos_b, atol=1e-12, rtol=0)
    # A rotated base: world_to_base inverts base_to_world, rotations compose.
    arm = Arm(ARM.dh, ARM.position_limits, base_position=(1.0, 2.0, 3.0), base_rpy=(0.1, -0.4, 2.0))
    p = torch.randn(10, 3, dtype=torch.float64)
    torch.testing.assert_close(arm.world_to_base(arm.base_to_world(p)), p, atol=1e-12, rtol=0)
    t, r = arm.base_pose
    np.testing.assert_allclose(
        arm.fk_world(q)[0].numpy(), (arm.fk(q)[0] @ r.T + t).numpy(), atol=1e-12
    )


def _fd_jacobian(q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences of the reference FK: linear rows from the position, angular rows
    from log(R(q + h e_j) R(q - h e_j)^T) / 2h (the spatial angular velocity)."""
    jac = np.zeros((6, 6))
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        tp, tm = racket_pose(q + dq), racket_pose(q - dq)
        jac[:3, j] = (tp[:3, 3] - tm[:3, 3]) / (2 * h)
        jac[3:, j] = rot_log(tp[:3, :3] @ tm[:3, :3].T) / (2 * h)
    return jac


def test_jacobian_matches_finite_differences(path: str) -> None:
    q = random_q(30, 3)
    jac = ARM.jacobian(q)
    assert jac.shape == (30, 6, 6)
    ref = np.stack([_fd_jacobian(qi) for qi in q.numpy()])
    np.testing.assert_allclose(jac.numpy(), ref, rtol=0, atol=1e-8)
    for n in (1, 5):
        pos, rot, jac3 = ARM.fk_jacobian(q[:n])
        np.testing.assert_allclose(jac3.numpy(), ref[:n], rtol=0, atol=1e-8)
        ref_pose = np.stack([racket_pose(qi) for qi in q[:n].numpy()])
        np.testing.assert_allclose(pos.numpy(), ref_pose[:, :3, 3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(rot.numpy(), ref_pose[:, :3, :3], rtol=0, atol=1e-12)


def test_fk_is_differentiable() -> None:
    q = random_q(1, 4).requires_grad_(True)
    pos, _ = ARM.fk(q)
    (grad,) = torch.autograd.grad(pos[0, 0], q)
    np.testing.assert_allclose(grad[0].numpy(), _fd_jacobian(q.detach()[0].numpy())[0], atol=1e-8)


def test_link_points_match_reference_frames(path: str) -> None:
    q = random_q(100, 5)
    pts = ARM.link_points(q)
    assert pts.shape == (100, 7, 3)
    ref = np.stack([[f[:3, 3] for f in frames(qi)] + [racket_pose(qi)[:3, 3]] for qi in q.numpy()])
    np.testing.assert_allclose(pts.numpy(), ref, rtol=0, atol=1e-12)
    torch.testing.assert_close(pts[:, -1], ARM.fk(q)[0], atol=1e-12, rtol=0)
    assert ARM.link_points(q.reshape(4, 25, 6)).shape == (4, 25, 7, 3)


@pytest.mark.parametrize("n", [3, 600])
def test_link_coords_match_reference_frames(n: int, path: str) -> None:
    q = random_q(n, 6)
    coords = ARM.link_coords(q)
    assert coords.shape == (7, 3, n)
    ref = np.stack([[f[:3, 3] for f in frames(qi)] + [racket_pose(qi)[:3, 3]] for qi in q.numpy()])
    np.testing.assert_allclose(coords.permute(2, 0, 1).numpy(), ref, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="q"):
        ARM.link_coords(q.reshape(n, 1, 6))


def _point_jacobian_norms(q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """``[7, 6]``: |d point_p / d q_j| by central differences of the reference."""

    def points(x: np.ndarray) -> np.ndarray:
        return np.stack([f[:3, 3] for f in frames(x)] + [racket_pose(x)[:3, 3]])

    out = np.zeros((7, 6))
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        out[:, j] = np.linalg.norm((points(q + dq) - points(q - dq)) / (2 * h), axis=-1)
    return out


LEVER = ARM.lever_bounds()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-math.pi, math.pi, allow_nan=False), min_size=6, max_size=6))
def test_lever_bounds_hold_for_any_configuration(q: list[float]) -> None:
    norms = _point_jacobian_norms(np.array(q))
    assert (norms <= LEVER.numpy() + 1e-6).all(), (norms - LEVER.numpy()).max()


def test_lever_bounds_structure_and_tight_entries() -> None:
    assert LEVER.shape == (7, 6) and LEVER.dtype == torch.float64
    upstream = torch.arange(6).unsqueeze(0) <= torch.arange(7).clamp(max=5).unsqueeze(1)
    assert (LEVER[~upstream] == 0).all()  # joint j > point's frame: no motion
    norms = np.stack([_point_jacobian_norms(qi) for qi in random_q(40, 6).numpy()])
    assert (norms[:, ~upstream.numpy()] < 1e-9).all()
    # Exact by geometry: the racket centre lies on joint 6's axis and 0.2 m (d6) from
    # joint 5's axis for every q; the shoulder (frame 1) lies on joint 1's axis.
    assert LEVER[6, 5] == 0.0 and LEVER[0, 0] == 0.0
    assert LEVER[6, 4] == pytest.approx(0.2)
    np.testing.assert_allclose(norms[:, 6, 4], 0.2, atol=1e-7)
    # Not uselessly loose: the sampled maxima reach 75 % of every nonzero bound.
    nz = LEVER.numpy() > 0
    assert (norms.max(0)[nz] >= 0.75 * LEVER.numpy()[nz]).all()


def test_home_pose_is_a_ready_position() -> None:
    pos, rot = ARM.fk_world(ARM.home)
    table = Table()
    assert -table.half_length < pos[0] < -table.half_length + 0.5  # over the robot's table end
    assert abs(pos[1]) < 0.2
    assert 0.15 <= pos[2] - table.height <= 0.6
    np.testing.assert_allclose(rot[:, 2].numpy(), [1.0, 0.0, 0.0], atol=1e-9)  # faces +x
    assert ARM.within_limits(ARM.home)
    margin = torch.minimum(ARM.home - LIM[:, 0], LIM[:, 1] - ARM.home)
    assert (margin >= math.radians(15) - 1e-9).all()
    # Well away from singularities.
    assert torch.linalg.svdvals(ARM.jacobian(ARM.home))[-1] > 0.1


@pytest.mark.parametrize(
    ("q", "match"),
    [
        (np.zeros(6), "torch.Tensor"),
        (torch.zeros(5, dtype=torch.float64), r"\[\.\.\., 6\]"),
        (torch.zeros(6, dtype=torch.long), "floating-point"),
        (torch.tensor([0.0, math.nan, 0, 0, 0, 0], dtype=torch.float64), "NaN"),
    ],
)
def test_fk_rejects_bad_input(q: object, match: str) -> None:
    for fn in (ARM.fk, ARM.jacobian, ARM.link_points, ARM.fk_jacobian, ARM.fk_world):
        with pytest.raises(ValueError, match=match):
            fn(q)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="q"):
            fn(q)  # type: ignore[arg-type]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-math.pi, math.pi, allow_nan=False), min_size=6, max_size=6))
def test_racket_levers_and_reach_bound_every_racket_point(q: list[float]) -> None:
    """The travel bound used by the simulators: a racket-disc point moves at most
    ``sum_j |qd_j| racket_levers_j`` and lies within ``reach()`` of the base origin (the
    reference's Jacobian at rim points, numerically)."""
    qa = np.array(q)
    levers, reach = ARM.racket_levers().numpy(), ARM.reach()
    t = racket_pose(qa)
    rim = [t[:3, 3] + ARM.racket_radius * (np.cos(a) * t[:3, 0] + np.sin(a) * t[:3, 1])
           for a in np.linspace(0.0, 2 * np.pi, 8, endpoint=False)]  # fmt: skip
    h = 1e-6
    for k, p in enumerate(rim):
        assert np.linalg.norm(p) <= reach + 1e-9
        local = np.linalg.solve(t[:3, :3], p - t[:3, 3])  # the rim point in the racket frame
        for j in range(6):
            dq = np.zeros(6)
            dq[j] = h
            tp, tm = racket_pose(qa + dq), racket_pose(qa - dq)
            v = (tp[:3, :3] @ local + tp[:3, 3] - tm[:3, :3] @ local - tm[:3, 3]) / (2 * h)
            assert np.linalg.norm(v) <= levers[j] + 1e-6, (k, j)
