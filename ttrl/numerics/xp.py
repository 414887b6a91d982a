"""The array namespaces: the few array operations that differ between torch and numpy.

Why two backends: at one or a few rows those solvers are bound by per-call overhead, about
3 us per torch call on small tensors here against about 1 us per numpy call, not by
arithmetic. So each is written ONCE against an ``xp`` namespace (:data:`TORCH` or
:data:`NUMPY`): arithmetic operators, comparisons, indexing, ``.T``, ``.sum`` and
``.reshape`` are shared by both array types, and only what differs in name or signature is
here. torch runs large batches, accelerators and autograd; numpy runs small CPU batches
(:func:`use_numpy`, the dispatch rule of :mod:`ttrl.numerics` with a batch cut-off).

Every function keeps torch's argument order; ``dim`` is numpy's ``axis``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ttrl.numerics.dispatch import use_fast

# Rows up to which a CPU call without autograd takes the numpy path (a larger CPU IK or eq. 5
# starts on torch and goes on on numpy from this many rows). Measured on plan_swing end to
# end (hitting actions from home, one torch thread, 2 shared cores), torch vs numpy in ms:
# B = 8: 12.8 vs 8.3; 64: 40 vs 24; 256: 59 vs 41; 512: 69 vs 61; 1024: 96 vs 101; with the
# numpy axis-vector FK and torch's solve for large numpy batches (best / median of 5):
# B = 768: 63 / 65 vs 60 / 64; 1024: 77 / 78 vs 73 / 77 (torch then numpy from 512 rows).
NUMPY_MAX_BATCH = 1024


def use_numpy(batch: int, *tensors: torch.Tensor) -> bool:
    """Whether a call on ``tensors`` with ``batch`` rows should run on :data:`NUMPY`: small,
    on the CPU and without autograd (numpy cannot carry gradients); the dispatch rule
    :func:`ttrl.numerics.use_fast` with the cut-off :data:`NUMPY_MAX_BATCH`."""
    return batch <= NUMPY_MAX_BATCH and use_fast(*tensors, dtypes=None)


class _Torch:
    """torch as ``xp``."""

    is_numpy = False
    cos = staticmethod(torch.cos)
    sin = staticmethod(torch.sin)
    atan2 = staticmethod(torch.atan2)
    where = staticmethod(torch.where)
    remainder = staticmethod(torch.remainder)
    isfinite = staticmethod(torch.isfinite)
    stack = staticmethod(torch.stack)
    cat = staticmethod(torch.cat)
    bmm = staticmethod(torch.bmm)
    matmul = staticmethod(torch.matmul)
    addcmul = staticmethod(torch.addcmul)
    clamp = staticmethod(torch.clamp)
    clamp_min = staticmethod(torch.clamp_min)
    clamp_max = staticmethod(torch.clamp_max)
    diag_embed = staticmethod(torch.diag_embed)

    @staticmethod
    def unbind(x: torch.Tensor, dim: int) -> tuple[torch.Tensor, ...]:
        return x.unbind(dim)

    @staticmethod
    def unsqueeze(x: torch.Tensor, dim: int) -> torch.Tensor:
        return x.unsqueeze(dim)

    @staticmethod
    def expand(x: torch.Tensor, *shape: int) -> torch.Tensor:
        return x.expand(*shape)

    @staticmethod
    def permute(x: torch.Tensor, *dims: int) -> torch.Tensor:
        return x.permute(*dims)

    @staticmethod
    def amax(x: torch.Tensor, dim: int) -> torch.Tensor:
        return x.amax(dim)

    @staticmethod
    def argmin(x: torch.Tensor, dim: int) -> torch.Tensor:
        return x.argmin(dim)

    @staticmethod
    def min_arg(x: torch.Tensor, dim: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(min, argmin) along ``dim``."""
        return x.min(dim)

    @staticmethod
    def norm0(x: torch.Tensor) -> torch.Tensor:
        """Euclidean norm over dim 0 (sqrt of the sum of squares: ``vector_norm`` over a
        leading dim of a ``[3, 1024]`` tensor costs ~190 us here, this ~16 us)."""
        return (x * x).sum(0).sqrt_()

    @staticmethod
    def norm_last(x: torch.Tensor) -> torch.Tensor:
        """Euclidean norm over the last dim."""
        return x.norm(dim=-1)

    @staticmethod
    def cross(a: torch.Tensor, b: torch.Tensor, dim: int) -> torch.Tensor:
        return torch.linalg.cross(a, b, dim=dim)

    @staticmethod
    def solve(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """``a^-1 b`` for ``a [..., n, n]``, ``b [..., n, k]``; no error on singular ``a``
        (garbage rows, which callers treat as not converged)."""
        return torch.linalg.solve_ex(a, b)[0]

    @staticmethod
    def take(x: torch.Tensor, idx: torch.Tensor, dim: int) -> torch.Tensor:
        return x.index_select(dim, idx)

    @staticmethod
    def nonzero(mask: torch.Tensor) -> torch.Tensor:
        """Indices ``[K]`` of the True entries of a 1-D mask."""
        return mask.nonzero().squeeze(-1)

    @staticmethod
    def repeat_interleave(x: torch.Tensor, k: int, dim: int) -> torch.Tensor:
        return x.repeat_interleave(k, dim)

    @staticmethod
    def add_diag_(m: torch.Tensor, n: int, v: torch.Tensor) -> None:
        """``m[i, i, :] += v`` for ``i < n`` (``m [n, >= n, B]``, ``v [B]``), in place."""
        m[:, :n].diagonal(0, 0, 1).add_(v.unsqueeze(-1))

    @staticmethod
    def full(shape: tuple[int, ...], value: float, like: torch.Tensor) -> torch.Tensor:
        return torch.full(shape, value, dtype=like.dtype, device=like.device)

    @staticmethod
    def zeros_bool(n: int, like: torch.Tensor) -> torch.Tensor:
        return torch.zeros(n, dtype=torch.bool, device=like.device)

    @staticmethod
    def arange(n: int, like: torch.Tensor) -> torch.Tensor:
        return torch.arange(n, device=like.device)

    @staticmethod
    def clone(x: torch.Tensor) -> torch.Tensor:
        return x.clone()

    @staticmethod
    def eye(n: int, like: torch.Tensor) -> torch.Tensor:
        return torch.eye(n, dtype=like.dtype, device=like.device)

    @staticmethod
    def as_float(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return mask.to(like.dtype)

    @staticmethod
    def matvec_sub(m: torch.Tensor, x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        """``m @ x - g`` for ``m [B, n, n]``, ``x, g [B, n]`` (one fused call)."""
        return torch.baddbmm(g.unsqueeze(-1), m, x.unsqueeze(-1), beta=-1.0).squeeze(-1)

    @staticmethod
    def numel(x: torch.Tensor) -> int:
        return x.numel()

    @staticmethod
    def any(x: torch.Tensor) -> bool:
        return bool(x.any())


def _at(dim: int, i: Any) -> tuple[Any, ...]:
    """The index tuple that picks ``i`` along ``dim`` (``i`` None: a new axis there)."""
    if dim >= 0:
        return (slice(None),) * dim + (i,)
    return (Ellipsis, i) + (slice(None),) * (-dim - 1)


_NEXT, _PREV = np.array([1, 2, 0]), np.array([2, 0, 1])


def _np_cross(a: np.ndarray, b: np.ndarray, dim: int) -> np.ndarray:
    """Cross product along ``dim`` (size 3) by cyclic shifts: ``np.cross`` costs ~50 us a
    call on small arrays, this ~6 us."""
    return a.take(_NEXT, dim) * b.take(_PREV, dim) - a.take(_PREV, dim) * b.take(_NEXT, dim)


def _np_stack(xs: list[np.ndarray], dim: int) -> np.ndarray:
    """``np.stack`` without its Python-level checks (~3x cheaper on small arrays)."""
    new = _at(dim, None)
    return np.concatenate([x[new] for x in xs], dim)


# numpy's batched solve ufunc without np.linalg.solve's Python wrapper (3 us against 13 us
# a call here); the public function where a numpy release no longer has it.
_SOLVE_UFUNC = getattr(getattr(np.linalg, "_umath_linalg", None), "solve", None)


# Batch from which torch's batched solve, on the same memory, beats numpy's (measured on
# [B, 6, 6] float64 systems: 128 rows 93 vs 103 us, 304 rows 140 vs 225 us).
_TORCH_SOLVE_MIN_BATCH = 128


def _np_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 b`` batched; a singular row gives NaN or garbage instead of raising, as torch's
    ``solve_ex`` (callers treat such rows as not converged). Call inside ``np.errstate``."""
    if (
        a.ndim == 3
        and a.shape[0] >= _TORCH_SOLVE_MIN_BATCH
        and a.shape[:1] == b.shape[:1]
        and a.dtype == b.dtype == np.float64
    ):
        return torch.linalg.solve_ex(torch.from_numpy(a), torch.from_numpy(b))[0].numpy()
    if _SOLVE_UFUNC is not None:
        return _SOLVE_UFUNC(a, b, signature="dd->d")
    try:
        return np.linalg.solve(a, b)
    except np.linalg.LinAlgError:
        return np.full(np.broadcast_shapes(a.shape[:-2], b.shape[:-2]) + b.shape[-2:], np.nan)


def _np_add_diag_(m: np.ndarray, n: int, v: np.ndarray) -> None:
    i = np.arange(n)
    m[i, i] += v


class _Numpy:
    """numpy as ``xp`` (float64 arrays; every function mirrors :class:`_Torch`)."""

    is_numpy = True
    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    atan2 = staticmethod(np.arctan2)
    where = staticmethod(np.where)
    remainder = staticmethod(np.remainder)
    isfinite = staticmethod(np.isfinite)
    stack = staticmethod(_np_stack)
    cat = staticmethod(np.concatenate)
    bmm = staticmethod(np.matmul)
    matmul = staticmethod(np.matmul)
    cross = staticmethod(_np_cross)
    solve = staticmethod(_np_solve)
    add_diag_ = staticmethod(_np_add_diag_)
    clamp_min = staticmethod(np.maximum)  # ufuncs: np.clip has a slow Python wrapper
    clamp_max = staticmethod(np.minimum)

    @staticmethod
    def clamp(x: np.ndarray, lo: Any, hi: Any) -> np.ndarray:
        return np.minimum(np.maximum(x, lo), hi)

    @staticmethod
    def addcmul(x: Any, a: Any, b: Any, value: float = 1.0) -> np.ndarray:
        return x + a * b if value == 1.0 else x + value * (a * b)

    @staticmethod
    def diag_embed(v: np.ndarray) -> np.ndarray:
        n = v.shape[-1]
        return v[..., None] * np.eye(n, dtype=v.dtype)

    @staticmethod
    def unbind(x: np.ndarray, dim: int) -> list[np.ndarray]:
        return [x[_at(dim, i)] for i in range(x.shape[dim])]

    @staticmethod
    def unsqueeze(x: np.ndarray, dim: int) -> np.ndarray:
        return x[_at(dim, None)]

    @staticmethod
    def expand(x: np.ndarray, *shape: int) -> np.ndarray:
        """torch's ``expand`` (no -1 entries)."""
        lead = len(shape) - x.ndim
        if all(s == 1 for s in shape[:lead]) and tuple(shape[lead:]) == x.shape:
            return x.reshape(shape)  # only new leading axes of size 1: a cheap view
        return np.broadcast_to(x, shape)

    @staticmethod
    def permute(x: np.ndarray, *dims: int) -> np.ndarray:
        return x.transpose(dims)

    @staticmethod
    def amax(x: np.ndarray, dim: int) -> np.ndarray:
        return x.max(dim)

    @staticmethod
    def argmin(x: np.ndarray, dim: int) -> np.ndarray:
        return x.argmin(dim)

    @staticmethod
    def min_arg(x: np.ndarray, dim: int) -> tuple[np.ndarray, np.ndarray]:
        j = x.argmin(dim)
        return np.take_along_axis(x, np.expand_dims(j, dim), dim).squeeze(dim), j

    @staticmethod
    def norm0(x: np.ndarray) -> np.ndarray:
        return np.sqrt((x * x).sum(0))

    @staticmethod
    def norm_last(x: np.ndarray) -> np.ndarray:
        return np.sqrt(np.einsum("...k,...k->...", x, x))  # einsum: no temporary of squares

    @staticmethod
    def take(x: np.ndarray, idx: np.ndarray, dim: int) -> np.ndarray:
        return x.take(idx, dim)

    @staticmethod
    def nonzero(mask: np.ndarray) -> np.ndarray:
        return np.flatnonzero(mask)

    @staticmethod
    def repeat_interleave(x: np.ndarray, k: int, dim: int) -> np.ndarray:
        return np.repeat(x, k, dim)

    @staticmethod
    def full(shape: tuple[int, ...], value: float, like: np.ndarray) -> np.ndarray:
        return np.full(shape, value, dtype=like.dtype)

    @staticmethod
    def zeros_bool(n: int, like: np.ndarray) -> np.ndarray:
        return np.zeros(n, dtype=bool)

    @staticmethod
    def arange(n: int, like: np.ndarray) -> np.ndarray:
        return np.arange(n)

    @staticmethod
    def clone(x: np.ndarray) -> np.ndarray:
        return x.copy()

    @staticmethod
    def eye(n: int, like: np.ndarray) -> np.ndarray:
        return np.eye(n, dtype=like.dtype)

    @staticmethod
    def as_float(mask: np.ndarray, like: np.ndarray) -> np.ndarray:
        return mask.astype(like.dtype)

    @staticmethod
    def matvec_sub(m: np.ndarray, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        return (m @ x[..., None])[..., 0] - g

    @staticmethod
    def numel(x: np.ndarray) -> int:
        return x.size

    @staticmethod
    def any(x: np.ndarray) -> bool:
        return bool(np.count_nonzero(x))  # a C call: ndarray.any goes through Python


TORCH = _Torch()
NUMPY = _Numpy()
