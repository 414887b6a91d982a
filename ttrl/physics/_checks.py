"""Input checks shared by the physics functions (and reusable by later packages).

Every check raises ``ValueError`` whose message starts with the argument's name,
so bad input never turns into silent garbage downstream.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import torch

from ttrl.physics.model import BallModel


def check_tensor(
    name: str,
    x: object,
    shape: Sequence[int | None] | None = None,
    *,
    finite: bool = True,
) -> torch.Tensor:
    """``x`` as a floating tensor of ``shape`` (``None`` matches any size), finite if asked."""
    if not isinstance(x, torch.Tensor):
        try:
            x = torch.as_tensor(x)
        except (TypeError, ValueError, RuntimeError) as err:
            raise ValueError(f"{name}: expected a tensor, got {type(x).__name__}") from err
    if not x.is_floating_point():
        raise ValueError(f"{name}: expected a floating-point tensor, got dtype {x.dtype}")
    if shape is not None:
        ok = x.dim() == len(shape) and all(
            s is None or s == n for s, n in zip(shape, x.shape, strict=False)
        )
        if not ok:
            want = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
            raise ValueError(f"{name}: expected shape {want}, got {list(x.shape)}")
    if finite and not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name}: contains NaN or inf")
    return x


def check_like(names: Sequence[str], tensors: Sequence[torch.Tensor]) -> None:
    """All ``tensors`` share the first one's dtype and device (we never cast silently)."""
    ref = tensors[0]
    for name, x in zip(names[1:], tensors[1:], strict=True):
        if x.dtype != ref.dtype or x.device != ref.device:
            raise ValueError(
                f"{name}: dtype/device {x.dtype}/{x.device} differs from "
                f"{names[0]}'s {ref.dtype}/{ref.device}"
            )


def check_batch(names: Sequence[str], tensors: Sequence[torch.Tensor]) -> int:
    """All ``tensors`` have the same leading (batch) size; returns it."""
    b = tensors[0].shape[0]
    for name, x in zip(names[1:], tensors[1:], strict=True):
        if x.shape[0] != b:
            raise ValueError(f"{name}: batch size {x.shape[0]} differs from {names[0]}'s {b}")
    return b


def check_positive(name: str, value: object, *, allow_zero: bool = False) -> float:
    """A finite real scalar > 0 (>= 0 with ``allow_zero``), as a float.

    Python and numpy numbers and one-element tensors are accepted; ``bool`` is not.
    """
    if isinstance(value, torch.Tensor) and value.numel() == 1 and not value.dtype == torch.bool:
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name}: expected a real number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name}: must be {'>= 0' if allow_zero else '> 0'} and finite, got {v}")
    return v


def check_positive_int(name: str, value: object, minimum: int = 1) -> int:
    """An integer >= ``minimum`` (Python or numpy int, not ``bool``), as an ``int``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name}: expected an int >= {minimum}, got {value!r}")
    return int(value)


def check_increasing(name: str, t: torch.Tensor) -> None:
    """Strictly increasing along the last dimension."""
    if t.shape[-1] > 1 and not bool((t.diff(dim=-1) > 0).all()):
        raise ValueError(f"{name}: times must be strictly increasing")


def check_model(model: object, name: str = "model") -> BallModel:
    """``model`` is a :class:`ttrl.physics.BallModel`."""
    if not isinstance(model, BallModel):
        raise ValueError(f"{name}: expected a BallModel, got {type(model).__name__}")
    return model
