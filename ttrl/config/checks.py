"""Value checks of the config dataclasses' ``__post_init__``: each returns the checked value
or raises ``ValueError`` naming the key (``section.key``)."""

from __future__ import annotations

import math
from typing import Any


def number(name: str, value: Any, *, lo: float = -math.inf, strict: bool = False) -> float:
    """``value`` as a finite float ``>= lo`` (``> lo`` if ``strict``)."""
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected a number, got {value!r}") from err
    if not math.isfinite(v) or v < lo or (strict and v == lo):
        raise ValueError(
            f"{name}: expected a finite number {'>' if strict else '>='} {lo}, got {value!r}"
        )
    return v


def numbers(
    obj: Any, section: str, names: tuple[str, ...], *, lo: float = -math.inf, strict: bool = False
) -> None:
    """:func:`number` of each attribute ``names`` of ``obj``, stored back (as floats)."""
    for n in names:
        setattr(obj, n, number(f"{section}.{n}", getattr(obj, n), lo=lo, strict=strict))


def vector(name: str, value: Any, n: int) -> tuple[float, ...]:
    """``value`` as ``n`` finite floats."""
    try:
        v = tuple(float(x) for x in value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected {n} numbers, got {value!r}") from err
    if len(v) != n or not all(math.isfinite(x) for x in v):
        raise ValueError(f"{name}: expected {n} finite numbers, got {value!r}")
    return v


def integer(name: str, value: Any, lo: int) -> int:
    """``value`` as an int ``>= lo`` (a bool is not an int here)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise ValueError(f"{name}: expected an int >= {lo}, got {value!r}")
    return value


def choice(name: str, value: Any, options: tuple[str, ...]) -> str:
    """``value`` if it is one of ``options``."""
    if value not in options:
        raise ValueError(f"{name}: expected one of {' | '.join(options)}, got {value!r}")
    return value
