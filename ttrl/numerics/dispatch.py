"""The one dispatch rule between reference code and its fast paths, and the one switch.

The reference implementation of every equation is batched torch code (any device, autograd).
A faster path on the CPU (a numba kernel compiled from the same source, or the numpy
namespace of :mod:`ttrl.numerics.xp` for small batches) is taken only when
:func:`use_fast` says so: fast paths on, every tensor on the CPU, none carrying a gradient,
floating dtypes the fast path has, and no kernel source replaced since import (a researcher
who monkeypatches a function of :mod:`ttrl.physics.dynamics` gets the reference path, so the
change reaches every consumer without recompiling).

The switch: the environment variable ``TTRL_REFERENCE=1`` (read at import) or
:func:`reference_path` (a context manager, e.g. in tests) send every call down the
reference path.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import sys
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import torch

F = TypeVar("F", bound=Callable[..., Any])

_FAST = os.environ.get("TTRL_REFERENCE", "").strip() in ("", "0")
# The floating dtypes the compiled kernels are built for.
KERNEL_DTYPES = (torch.float32, torch.float64)
# (module name, attribute, function) of every @kernel_source function, as imported.
_SOURCES: list[tuple[str, str, Callable[..., Any]]] = []


def fast_paths_enabled() -> bool:
    """Whether fast paths may be taken at all (``TTRL_REFERENCE`` unset, not inside
    :func:`reference_path`)."""
    return _FAST


def set_fast_paths(enabled: bool) -> None:
    """Turn fast paths on or off for this process (the reference path is always correct)."""
    global _FAST
    _FAST = bool(enabled)


@contextlib.contextmanager
def reference_path() -> Iterator[None]:
    """Run the enclosed code on the reference (torch) path only."""
    global _FAST
    before = _FAST
    _FAST = False
    try:
        yield
    finally:
        _FAST = before


def kernel_source(fn: F) -> F:
    """Mark ``fn`` as single-source maths that compiled kernels are built from.

    ``fn`` stays a plain Python function (torch tensors, numpy arrays and floats alike:
    operators only) and becomes callable from numba kernels (``register_jitable``).
    :func:`use_fast` refuses fast paths once the module attribute no longer is ``fn``.
    """
    from numba.extending import register_jitable

    _SOURCES.append((fn.__module__, fn.__name__, fn))
    return register_jitable(fn)  # type: ignore[no-any-return]


def sources_intact() -> bool:
    """Whether every :func:`kernel_source` function is still the one the kernels compiled."""
    for module, name, fn in _SOURCES:
        if getattr(sys.modules[module], name, None) is not fn:
            return False
    return True


def use_fast(
    *tensors: torch.Tensor,
    dtypes: tuple[torch.dtype, ...] | None = KERNEL_DTYPES,
) -> bool:
    """The dispatch rule: whether a call on ``tensors`` may take its CPU fast path.

    True when fast paths are on, the kernel sources are intact, and every tensor is on the
    CPU without autograd, floating ones of a dtype in ``dtypes`` (None: any; integer and
    bool tensors always pass).
    """
    if not _FAST or not sources_intact():
        return False
    grad = torch.is_grad_enabled()
    for t in tensors:
        if t.device.type != "cpu" or (grad and t.requires_grad):
            return False
        if dtypes is not None and t.is_floating_point() and t.dtype not in dtypes:
            return False
    return True


def refresh_kernel_caches(namespace: dict[str, Any]) -> None:
    """Drop numba's on-disk cache of the cached kernels in ``namespace`` (a module's
    ``globals()``) when any :func:`kernel_source` module changed since they were cached.

    numba keys a cached kernel on its own bytecode only, not on the functions it calls from
    other files: without this, an edit of :mod:`ttrl.physics.dynamics` would leave the
    kernels running the old maths. Call it at the end of a kernel module.
    """
    from numba.core.dispatcher import Dispatcher

    used = {id(v) for v in namespace.values()}
    digest = hashlib.sha256()
    for module in sorted({m for m, _, fn in _SOURCES if id(fn) in used}):
        path = getattr(sys.modules[module], "__file__", None)
        if path:
            with open(path, "rb") as f:
                digest.update(f.read())
    tag = digest.hexdigest()[:16]
    kernels = [k for k in namespace.values() if isinstance(k, Dispatcher) and k._cache is not None]
    if not kernels:
        return
    try:
        cache_dir = kernels[0]._cache.cache_path
        stamp = os.path.join(cache_dir, f"{namespace['__name__']}.sources")
        with open(stamp) as f:
            if f.read() == tag:
                return
    except OSError:
        pass
    for k in kernels:
        k._cache.flush()
    try:
        os.makedirs(cache_dir, exist_ok=True)
        with open(stamp, "w") as f:
            f.write(tag)
    except OSError:
        pass  # a read-only install: the kernels compile per process
