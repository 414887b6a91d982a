"""Numerics of the ground floor: array namespaces, the dispatch rule, the fast-path switch.

- :mod:`ttrl.numerics.dispatch`: :func:`use_fast` (the one rule deciding whether a call
  takes its CPU fast path), :func:`reference_path` / ``TTRL_REFERENCE=1`` (the one switch
  forcing the reference torch path), :func:`kernel_source` (marks single-source maths that
  numba kernels are compiled from).
- :mod:`ttrl.numerics.xp`: :data:`TORCH` and :data:`NUMPY`, the array namespaces that
  small-batch CPU code is written against once (:func:`use_numpy`).
- :mod:`ttrl.numerics.hermite`: cubic Hermite interpolation.
"""

from __future__ import annotations

from ttrl.numerics.dispatch import (
    KERNEL_DTYPES,
    fast_paths_enabled,
    kernel_source,
    reference_path,
    set_fast_paths,
    sources_intact,
    use_fast,
)
from ttrl.numerics.hermite import (
    hermite,
    hermite_coefficients,
    hermite_rate,
    hermite_rate_weights,
    hermite_weights,
)
from ttrl.numerics.xp import NUMPY, TORCH, use_numpy

__all__ = [
    "KERNEL_DTYPES",
    "NUMPY",
    "TORCH",
    "fast_paths_enabled",
    "hermite",
    "hermite_coefficients",
    "hermite_rate",
    "hermite_rate_weights",
    "hermite_weights",
    "kernel_source",
    "reference_path",
    "set_fast_paths",
    "sources_intact",
    "use_fast",
    "use_numpy",
]
