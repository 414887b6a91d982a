"""Arm.ik: round trips on reachable poses, limits, warm starts, and bad targets.

Tolerances: a converged row has |p - p*| <= pos_tol (1e-4 m default) and rotation
error <= rot_tol (1e-3 rad default), checked here with the independent Table II FK.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _dh_reference import BASE_IN_WORLD, RACKET_IN_6, TABLE_II, racket_pose, rot_log, rpy_matrix
from hypothesis import given, settings
from hypothesis import strategies as st

from ttrl.frames import matrix_to_rpy
from ttrl.kinematics import Arm, _fast

ARM = Arm.default()
LIM = ARM.position_limits
POS_TOL, ROT_TOL = 1e-4, 1e-3


def random_q(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return LIM[:, 0] + torch.rand(n, 6, generator=g, dtype=torch.float64) * (LIM[:, 1] - LIM[:, 0])


def targets(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Reference racket poses of ``q`` as (pos [B, 3], rpy [B, 3])."""
    poses = np.stack([racket_pose(qi) for qi in q.numpy()])
    rot = torch.from_numpy(poses[:, :3, :3])
    return torch.from_numpy(poses[:, :3, 3]), matrix_to_rpy(rot)


def pose_errors(
    q: torch.Tensor, pos: torch.Tensor, rpy: torch.Tensor
) -> tuple[np.ndarray, np.ndarray]:
    """(position error [m], rotation angle error [rad]) per row, with the reference FK."""
    e_p, e_r = [], []
    for qi, pi, ri in zip(
        q.double().numpy(), pos.double().numpy(), rpy.double().numpy(), strict=True
    ):
        t = racket_pose(qi)
        e_p.append(np.linalg.norm(t[:3, 3] - pi))
        e_r.append(np.linalg.norm(rot_log(rpy_matrix(ri) @ t[:3, :3].T)))
    return np.array(e_p), np.array(e_r)


def check_solution(q: torch.Tensor, ok: torch.Tensor, pos: torch.Tensor, rpy: torch.Tensor) -> None:
    assert torch.isfinite(q).all()
    assert ARM.within_limits(q).all()
    e_p, e_r = pose_errors(q[ok], pos[ok], rpy[ok])
    assert (e_p <= POS_TOL * (1 + 1e-9)).all() and (e_r <= ROT_TOL * (1 + 1e-9)).all()


def test_round_trip_from_perturbed_seed(backend: str) -> None:
    q_true = random_q(400, 0)
    pos, rpy = targets(q_true)
    g = torch.Generator().manual_seed(1)
    seed = q_true + 0.3 * torch.randn(q_true.shape, generator=g, dtype=torch.float64)
    q, ok = ARM.ik(pos, rpy, seed, restarts=8)
    assert ok.float().mean() >= 0.99, ok.float().mean()
    check_solution(q, ok, pos, rpy)


def test_round_trip_from_home(backend: str) -> None:
    q_true = random_q(400, 2)
    pos, rpy = targets(q_true)
    q, ok = ARM.ik(pos, rpy, ARM.home.expand(400, 6), restarts=32)
    assert ok.float().mean() >= 0.99, ok.float().mean()
    check_solution(q, ok, pos, rpy)


def test_warm_start_is_used(backend: str) -> None:
    q_true = random_q(50, 3)
    pos, rpy = targets(q_true)
    q, ok = ARM.ik(pos, rpy, q_true, max_iters=0)  # already at the solution: no iteration
    assert ok.all()
    torch.testing.assert_close(q, q_true, atol=0, rtol=0)
    g = torch.Generator().manual_seed(4)
    near = q_true + 0.05 * torch.randn(q_true.shape, generator=g, dtype=torch.float64)
    near = ARM.clamp(near)
    q, ok = ARM.ik(pos, rpy, near, max_iters=8)  # a close seed converges in a few steps...
    assert ok.float().mean() >= 0.95
    # ...to the branch it started in, not to another IK solution.
    assert ((q - q_true)[ok].abs().amax(-1) < 0.1).all()
    _, ok0 = ARM.ik(pos, rpy, near, max_iters=0)
    assert not ok0.any()


def test_float32_inputs_and_batch_shapes(backend: str) -> None:
    q_true = random_q(12, 5)
    pos, rpy = targets(q_true)
    g = torch.Generator().manual_seed(6)
    seed = ARM.clamp(q_true + 0.1 * torch.randn(q_true.shape, generator=g, dtype=torch.float64))
    q, ok = ARM.ik(
        pos.float().reshape(3, 4, 3), rpy.float().reshape(3, 4, 3), seed.float().reshape(3, 4, 6)
    )
    assert q.dtype == torch.float32 and q.shape == (3, 4, 6) and ok.shape == (3, 4)
    assert ok.all()
    # One seed [6] broadcast over the batch.
    q1, ok1 = ARM.ik(pos, rpy, ARM.home, restarts=8)
    assert q1.shape == (12, 6) and ok1.float().mean() >= 0.9


def test_nan_inf_and_unreachable_targets_fail_cleanly(backend: str) -> None:
    q_true = random_q(4, 7)
    pos, rpy = targets(q_true)
    pos = torch.cat(
        [
            pos,
            torch.tensor(
                [
                    [math.nan, 0, 0.3],
                    [math.inf, 0, 0],
                    [3.0, 0, 0.5],
                    [1e200, -1e200, 1e300],
                    [0.4, 0.0, 0.3],
                ],
                dtype=torch.float64,
            ),
        ]
    )
    rpy = torch.cat(
        [
            rpy,
            torch.tensor(
                [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, math.nan, 0]], dtype=torch.float64
            ),
        ]
    )
    seed = torch.cat([q_true, ARM.home.expand(5, 6)])
    q, ok = ARM.ik(pos, rpy, seed, restarts=4, max_iters=30)
    assert ok[:4].all() and not ok[4:].any()
    assert torch.isfinite(q).all() and ARM.within_limits(q).all()
    torch.testing.assert_close(q[4:6], ARM.home.expand(2, 6))  # invalid rows keep their seed


def test_nan_seed_row_starts_from_home(backend: str) -> None:
    pos, rpy = targets(ARM.home.unsqueeze(0) + 0.2)
    seed = torch.full((1, 6), math.nan, dtype=torch.float64)
    q, ok = ARM.ik(pos, rpy, seed)
    assert ok.all() and torch.isfinite(q).all()


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-2, 2)),
        min_size=6,
        max_size=6,
    ),
    st.lists(st.floats(-10, 10), min_size=6, max_size=6),
)
def test_ik_never_raises_and_stays_in_limits(target: list[float], seed: list[float]) -> None:
    pos = torch.tensor([target[:3]], dtype=torch.float64)
    rpy = torch.tensor([target[3:]], dtype=torch.float64)
    q, ok = ARM.ik(pos, rpy, torch.tensor([seed], dtype=torch.float64), max_iters=20, restarts=2)
    assert torch.isfinite(q).all() and ARM.within_limits(q).all()
    if ok.item():
        check_solution(q, ok, pos, rpy)


def test_full_turn_flange_wraps(backend: str) -> None:
    # Joint 6 spans [-180, 180] deg: a target at q6 = 178 deg is reached from q6 = -178 deg
    # by wrapping through +-180 (4 deg), not by turning 356 deg back.
    q_true = ARM.home.clone()
    q_true[5] = math.radians(178.0)
    pos, rpy = targets(q_true.unsqueeze(0))
    seed = q_true.clone()
    seed[5] = math.radians(-178.0)
    q, ok = ARM.ik(pos, rpy, seed.unsqueeze(0), max_iters=10)
    assert ok.all() and ARM.within_limits(q).all()
    assert abs(math.remainder(q[0, 5].item() - q_true[5].item(), 2 * math.pi)) < 1e-3
    torch.testing.assert_close(q[0, :5], q_true[:5], atol=1e-3, rtol=0)


def test_ik_world_matches_fk_world_including_pitch_90() -> None:
    q_true = random_q(30, 8)
    poses = np.stack([racket_pose(qi) for qi in q_true.numpy()])
    pos_w = torch.from_numpy(poses[:, :3, 3] + BASE_IN_WORLD)
    rpy_w = matrix_to_rpy(torch.from_numpy(poses[:, :3, :3]))
    q, ok = ARM.ik_world(pos_w, rpy_w, ARM.home.expand(30, 6), restarts=16)
    assert ok.float().mean() >= 0.95
    p, r = ARM.fk_world(q[ok])
    assert (p - pos_w[ok]).norm(dim=-1).max() <= POS_TOL
    # Racket x axis vertical (rpy pitch = -90 deg: roll and yaw only matter as roll - yaw).
    rpy = torch.tensor([[0.3, -math.pi / 2, 0.3 + math.pi / 2]], dtype=torch.float64)
    pos = ARM.fk_world(ARM.home)[0].unsqueeze(0)
    q, ok = ARM.ik_world(pos, rpy, ARM.home.unsqueeze(0))
    assert ok.all()
    _, r = ARM.fk_world(q)
    np.testing.assert_allclose(r[0].numpy(), rpy_matrix(rpy[0].numpy()), atol=2e-3)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"restarts": -1}, "restarts"),
        ({"max_iters": 2.5}, "max_iters"),
        ({"pos_tol": 0.0}, "pos_tol"),
        ({"rot_tol": math.nan}, "rot_tol"),
        ({"max_step": -1.0}, "max_step"),
        ({"damping": "a"}, "damping"),
        ({"restart_iters": -1}, "restart_iters"),
        ({"stall_after": 0}, "stall_after"),
    ],
)
def test_ik_rejects_bad_options(kwargs: dict, match: str) -> None:
    pos, rpy = targets(ARM.home.unsqueeze(0))
    with pytest.raises(ValueError, match=match):
        ARM.ik(pos, rpy, ARM.home.unsqueeze(0), **kwargs)


def test_restart_iters_caps_only_the_restarts(backend: str) -> None:
    """With no updates from the seed, the answer comes from the restarts alone: none if they
    get no updates either, the home start's if they get enough."""
    pos, rpy = targets(ARM.home.unsqueeze(0) + 0.3)
    seed = ARM.clamp(ARM.home.unsqueeze(0) - 1.0)
    _, ok0 = ARM.ik(pos, rpy, seed, max_iters=0, restarts=1, restart_iters=0)
    _, ok50 = ARM.ik(pos, rpy, seed, max_iters=0, restarts=1, restart_iters=50)
    assert not bool(ok0.any()) and bool(ok50.all())


def test_stall_after_none_keeps_late_convergers(backend: str) -> None:
    """The stall test gives up rows that would converge late; without it they converge,
    and every row that converges with it converges without it (same iterates until then)."""
    q_true = random_q(1000, 21)
    pos, rpy = targets(q_true)
    g = torch.Generator().manual_seed(22)
    seed = ARM.clamp(
        q_true + 3.0 * (2.0 * torch.rand(1000, 6, generator=g, dtype=torch.float64) - 1.0)
    )
    _, ok_stall = ARM.ik(pos, rpy, seed)
    _, ok_full = ARM.ik(pos, rpy, seed, stall_after=None)
    assert bool((ok_full | ~ok_stall).all())
    assert int(ok_full.sum()) > int(ok_stall.sum())


def test_ik_rejects_bad_shapes() -> None:
    pos, rpy = targets(random_q(3, 9))
    with pytest.raises(ValueError, match="rpy"):
        ARM.ik(pos, rpy[:2], ARM.home)
    with pytest.raises(ValueError, match="q_seed"):
        ARM.ik(pos, rpy, ARM.home.expand(2, 6))
    with pytest.raises(ValueError, match="pos"):
        ARM.ik(pos[:, :2], rpy, ARM.home)
    with pytest.raises(ValueError, match="q_seed"):
        ARM.ik(pos, rpy, ARM.home.long())
    with pytest.raises(ValueError, match="ik_world"):
        ARM.ik_world(pos, rpy, ARM.home, retries=3)


def test_coordinate_major_kernel_matches_reference() -> None:
    # The IK's batch-last kernel: pose by the reference DH product, Jacobian by central
    # differences of it (angular rows from the rotation log of the perturbed pose).
    q = random_q(5, 10)
    consts = ARM.chain_constants("base")
    assert len(consts.rows) == len(TABLE_II)
    np.testing.assert_allclose(ARM.racket_offset.numpy(), RACKET_IN_6, atol=1e-15)
    pos, rot, jac, links = _fast.chain(q.T.numpy().copy(), consts, jacobian=True, links=True)
    pos, rot, jac = torch.from_numpy(pos), torch.from_numpy(rot), torch.from_numpy(jac)
    np.testing.assert_array_equal(links[-1], pos.numpy())
    h = 1e-6
    for b, qb in enumerate(q.numpy()):
        t = racket_pose(qb)
        np.testing.assert_allclose(pos[:, b].numpy(), t[:3, 3], atol=1e-12)
        np.testing.assert_allclose(rot[:, :, b].numpy().T, t[:3, :3], atol=1e-12)
        for j in range(6):
            dq = np.zeros(6)
            dq[j] = h
            tp, tm = racket_pose(qb + dq), racket_pose(qb - dq)
            lin = (tp[:3, 3] - tm[:3, 3]) / (2 * h)
            ang = rot_log(tp[:3, :3] @ tm[:3, :3].T) / (2 * h)
            np.testing.assert_allclose(jac[j, :3, b].numpy(), lin, atol=1e-7)
            np.testing.assert_allclose(jac[j, 3:, b].numpy(), ang, atol=1e-7)


def test_target_turned_near_pi_converges(backend: str) -> None:
    # Orientation error ~179 deg at the seed (the flange roll turned away): the rotation
    # error's near-pi branch must still point the step the right way.
    q_true = ARM.home.clone()
    q_true[5] = math.radians(179.0)
    q_true[4] += 0.1
    pos, rpy = targets(q_true.unsqueeze(0))
    q, ok = ARM.ik(pos, rpy, ARM.home.unsqueeze(0))
    assert ok.all()
    check_solution(q, ok, pos, rpy)


def test_unreachable_rows_do_not_hold_back_the_batch(backend: str) -> None:
    # Stalled rows stop early; reachable rows in the same batch still converge and the
    # unreachable one returns its best iterate, in the limits.
    q_true = random_q(6, 11)
    pos, rpy = targets(q_true)
    pos = torch.cat([pos, torch.tensor([[0.0, 0.0, 1.5]], dtype=torch.float64)])  # > reach
    rpy = torch.cat([rpy, torch.zeros(1, 3, dtype=torch.float64)])
    seed = torch.cat([ARM.clamp(q_true + 0.05), ARM.home.unsqueeze(0)])
    q, ok = ARM.ik(pos, rpy, seed, restarts=8)
    assert ok[:6].all() and not ok[6]
    check_solution(q, ok, pos, rpy)
    # The best iterate: the racket points as far up as the arm reaches (~1.26 m).
    p, _ = ARM.fk(q[6:])
    assert p[0, 2] > 1.2
