"""The torch/numpy array-ops shim and the two backends of IK and fk_jacobian.

Each backend is checked against independent references (numpy's own cross and solve,
pytorch-kinematics FK and Jacobian, the hand-written Table II product of
``_dh_reference``), and the two backends against each other on the same inputs.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _dh_reference import racket_pose
from test_arm_ik import check_solution, random_q, targets

import ttrl.kinematics.ik as ik_module
from ttrl.kinematics import Arm
from ttrl.numerics import xp as array_ops
from ttrl.numerics.xp import NUMPY, TORCH, use_numpy

ARM = Arm.default()


def test_numpy_ops_match_numpy_and_torch() -> None:
    g = np.random.default_rng(0)
    a, b = g.normal(size=(6, 3, 4)), g.normal(size=(6, 3, 4))
    for dim in (1, -2):
        np.testing.assert_allclose(NUMPY.cross(a, b, dim), np.cross(a, b, axis=dim), atol=1e-15)
    m = g.normal(size=(5, 6, 6)) + 6 * np.eye(6)
    rhs = g.normal(size=(5, 6, 1))
    ref = np.stack([np.linalg.solve(m[i], rhs[i]) for i in range(5)])
    np.testing.assert_allclose(NUMPY.solve(m, rhs), ref, rtol=1e-12, atol=1e-14)
    ta, tb = torch.from_numpy(a), torch.from_numpy(b)
    np.testing.assert_allclose(TORCH.cross(ta, tb, 1).numpy(), np.cross(a, b, axis=1), atol=1e-15)
    for dim in (0, 1, 2, -1):
        for x, y in zip(NUMPY.unbind(a, dim), TORCH.unbind(ta, dim), strict=True):
            np.testing.assert_array_equal(x, y.numpy())
        np.testing.assert_array_equal(NUMPY.stack([a, b], dim), TORCH.stack([ta, tb], dim))
        assert NUMPY.unsqueeze(a, dim).shape == tuple(TORCH.unsqueeze(ta, dim).shape)
    assert NUMPY.expand(a[:1], 6, 3, 4).shape == (6, 3, 4)
    assert NUMPY.expand(a[0], 1, 3, 4).shape == (1, 3, 4)
    vals, idx = NUMPY.min_arg(a, -1)
    np.testing.assert_array_equal(vals, a.min(-1))
    np.testing.assert_array_equal(idx, a.argmin(-1))
    m2 = np.zeros((3, 4, 2))
    NUMPY.add_diag_(m2, 3, np.array([1.0, 2.0]))
    t2 = torch.zeros(3, 4, 2, dtype=torch.float64)
    TORCH.add_diag_(t2, 3, torch.tensor([1.0, 2.0], dtype=torch.float64))
    np.testing.assert_array_equal(m2, t2.numpy())
    assert NUMPY.any(np.array([False, True])) and not NUMPY.any(np.zeros(3, dtype=bool))
    ref = np.linalg.norm(a, axis=0)
    np.testing.assert_allclose(NUMPY.norm0(a), ref, rtol=1e-15)
    np.testing.assert_allclose(TORCH.norm0(ta).numpy(), ref, rtol=1e-15)


@pytest.mark.parametrize("B", [3, 200])  # numpy's solve, and torch's on the same memory
def test_singular_solve_does_not_raise(B: int) -> None:
    # Like torch's solve_ex: a singular row gives non-finite values, no exception mid-batch.
    assert (B >= array_ops._TORCH_SOLVE_MIN_BATCH) == (B == 200)
    g = np.random.default_rng(B)
    m = g.normal(size=(B, 6, 6)) + 6 * np.eye(6)
    m[1] = 0.0
    rhs = g.normal(size=(B, 6, 1))
    with np.errstate(all="ignore"):
        x = NUMPY.solve(m.transpose(0, 2, 1), rhs)  # a strided view, as the IK passes
    ok = np.arange(B) != 1
    ref = np.stack([np.linalg.solve(m[i].T, rhs[i]) for i in np.flatnonzero(ok)])
    np.testing.assert_allclose(x[ok], ref, rtol=1e-12, atol=1e-14)
    assert x.dtype == np.float64 and not np.isfinite(x[1]).all()


def test_use_numpy_only_for_small_cpu_batches_without_autograd() -> None:
    q = torch.zeros(2, 6, dtype=torch.float64)
    assert use_numpy(1, q) and use_numpy(array_ops.NUMPY_MAX_BATCH, q)
    assert not use_numpy(array_ops.NUMPY_MAX_BATCH + 1, q)
    g = q.clone().requires_grad_()
    assert not use_numpy(1, g)
    with torch.no_grad():
        assert use_numpy(1, g)


@pytest.mark.parametrize("n", [1, 3, 40, 150])
def test_fk_jacobian_matches_pytorch_kinematics(n: int) -> None:
    q = random_q(n, 20 + n)
    pos, rot, jac = ARM.fk_jacobian(q)
    assert pos.dtype == rot.dtype == jac.dtype == torch.float64
    np.testing.assert_allclose(jac.numpy(), ARM.jacobian(q).numpy(), rtol=0, atol=1e-12)
    ref = np.stack([racket_pose(qi) for qi in q.numpy()])
    np.testing.assert_allclose(pos.numpy(), ref[:, :3, 3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(rot.numpy(), ref[:, :3, :3], rtol=0, atol=1e-12)
    p32, _, j32 = ARM.fk_jacobian(q.float().reshape(n, 1, 6))
    assert p32.dtype == torch.float32 and j32.shape == (n, 1, 6, 6)
    with pytest.raises(ValueError, match="NaN"):
        ARM.fk_jacobian(torch.full((1, 6), float("nan"), dtype=torch.float64))


def test_fk_jacobian_keeps_autograd_on_small_batches() -> None:
    q = ARM.home.unsqueeze(0).clone().requires_grad_()
    pos, _, _ = ARM.fk_jacobian(q)  # torch path: numpy cannot carry the gradient
    pos.sum().backward()
    jac = ARM.jacobian(q.detach())
    torch.testing.assert_close(q.grad[0], jac[0, :3].sum(0), atol=1e-12, rtol=0)


def _hard_ik_batch(n: int, seed: int) -> tuple[torch.Tensor, ...]:
    """``(q_true, pos, rpy, q_seed)`` for ``n`` IK rows: targets of random joint angles, row 7
    NaN, row 8 out of reach, and seeds perturbed enough that some rows need restarts."""
    q_true = random_q(n, seed)
    pos, rpy = targets(q_true)
    pos[7] = float("nan")
    pos[8] = torch.tensor([0.0, 0.0, 1.6], dtype=torch.float64)
    g = torch.Generator().manual_seed(seed + 1)
    q_seed = ARM.clamp(q_true + 0.6 * torch.randn(q_true.shape, generator=g, dtype=torch.float64))
    return q_true, pos, rpy, q_seed


def test_ik_backends_agree_on_the_same_inputs(monkeypatch: pytest.MonkeyPatch) -> None:
    # Perturbed seeds (some rows need restarts), a NaN target and an unreachable one.
    q_true, pos, rpy, seed = _hard_ik_batch(60, 21)
    out = {}
    for name, limit in (("torch", -1), ("numpy", 10**9)):
        monkeypatch.setattr(array_ops, "NUMPY_MAX_BATCH", limit)
        out[name] = ARM.ik(pos, rpy, seed, restarts=8, restart_iters=15)
        check_solution(*out[name], pos, rpy)  # each one: reference FK reaches the target
    (q_t, ok_t), (q_n, ok_n) = out["torch"], out["numpy"]
    assert torch.equal(ok_t, ok_n) and 50 <= int(ok_t.sum()) <= 58
    # Same iterates up to round-off (the two FK kernels differ in the last bits).
    torch.testing.assert_close(q_n, q_t, atol=1e-9, rtol=0)


def test_caches_built_in_inference_mode_serve_autograd(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(array_ops, "NUMPY_MAX_BATCH", -1)  # the torch IK loop and its caches
    arm = Arm.default()
    with torch.inference_mode():
        arm.ik(*targets(arm.home.unsqueeze(0) + 0.2), arm.home.unsqueeze(0))
        arm.within_limits(arm.home.unsqueeze(0))  # the limit tensors, cached
        arm.chain(torch.float64, "cpu")  # the pytorch-kinematics chain, cached
    q = arm.home.expand(20, 6).clone().requires_grad_()
    pos, _, _ = arm.fk_jacobian(q)  # autograd: the reference path
    p2, _ = arm.fk(q)
    (pos.sum() + p2.sum()).backward()
    assert q.grad is not None and bool(q.grad.isfinite().all())
    cached = [t for c in arm._limits.values() for t in c if torch.is_tensor(t)]
    assert cached and not any(t.is_inference() for t in cached)


def test_ik_numpy_tail_agrees_with_each_backend(monkeypatch: pytest.MonkeyPatch) -> None:
    # A CPU batch above NUMPY_MAX_BATCH starts on torch and goes on on numpy once few rows are
    # left: 150 rows with the limit at 130. Perturbed seeds (restarts), a NaN target and an
    # unreachable one.
    q_true, pos, rpy, seed = _hard_ik_batch(150, 41)
    calls: list[tuple[bool, int]] = []
    make = ik_module._pose_and_jacobian

    def spy(arm, device):  # noqa: ANN001, ANN202 (a test double)
        chain = make(arm, device)

        def recorded(q, xp):  # noqa: ANN001, ANN202
            calls.append((xp.is_numpy, q.shape[1]))
            return chain(q, xp)

        return recorded

    monkeypatch.setattr(ik_module, "_pose_and_jacobian", spy)
    out = {}
    for name, limit in (("torch", -1), ("numpy", 10**9), ("mixed", 130)):
        monkeypatch.setattr(array_ops, "NUMPY_MAX_BATCH", limit)
        calls.clear()
        out[name] = ARM.ik(pos, rpy, seed, restarts=8, restart_iters=15)
        if name == "mixed":  # both backends ran, numpy only on at most 130 rows
            assert any(n > 130 and not is_np for is_np, n in calls)
            assert any(is_np and n >= 100 for is_np, n in calls)
            assert all(n <= 130 for is_np, n in calls if is_np)
    (q_t, ok_t), (q_n, ok_n), (q_m, ok_m) = out["torch"], out["numpy"], out["mixed"]
    check_solution(q_m, ok_m, pos, rpy)
    assert not ok_m[7] and not ok_m[8] and int(ok_m.sum()) >= 140
    assert torch.equal(ok_m, ok_t) and torch.equal(ok_m, ok_n)
    torch.testing.assert_close(q_m, q_t, atol=1e-9, rtol=0)
    torch.testing.assert_close(q_m, q_n, atol=1e-9, rtol=0)
