"""The ball model: parameters of the free-flight (eq. 1) and bouncing (eq. 2) models."""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch

from ttrl.frames import Table

# Tebbe et al.'s Magnus coefficient K_M = 9.726e-6 kg/m (cogsys-tuebingen/tt3d constants.py)
# over the ITTF 2.7 g: the lift of a literature spin-aware model [1/rad].
LIFT_TEBBE = 9.726e-6 / 0.0027


def _real(name: str, v: object) -> float:
    """A finite real number (not ``bool``) as a float."""
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(float(v)):
        raise ValueError(f"{name}: must be a finite real number, got {v!r}")
    return float(v)


def _check_k(name: str, k: object) -> tuple[float, float, float]:
    """Restitution diagonal (tangential x, tangential y, normal z): tangentials >= 0, normal < 0."""
    if isinstance(k, str | bytes):
        raise ValueError(f"{name}: expected 3 numbers, got {k!r}")
    try:
        vals = tuple(float(v) for v in k)  # type: ignore[union-attr]
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"{name}: expected 3 numbers, got {k!r}") from err
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name}: expected 3 finite numbers, got {k!r}")
    if vals[0] < 0 or vals[1] < 0 or vals[2] >= 0:
        raise ValueError(
            f"{name}: tangential entries must be >= 0 and the normal (z) entry < 0, got {vals}"
        )
    return vals  # type: ignore[return-value]


@dataclass(frozen=True)
class BallModel:
    """Ball flight and bounce parameters (section II-B-1), SI units, world frame z up.

    Free flight (eq. 1): ``acc = g - drag * |v| * v`` with ``g = (0, 0, -gravity)``.
    Bounce (eq. 2): ``b_o = (I - R K R^T) v + R K R^T b_i`` with ``K = diag(k)``; for the
    table ``R = I``, ``v = 0`` so ``b_o = diag(k_table) b_i``. ``k`` is (tangential x,
    tangential y, normal z) in the object's frame, the normal entry negative (it flips
    the normal velocity). The racket's normal is the z axis of the racket frame.

    Attributes:
        gravity: magnitude of gravity [m/s^2], > 0.
        drag: C_d of eq. 1 [1/m], >= 0.
        k_table: diag(K_table) of eq. 2, world axes (x, y, z).
        k_racket: diag(K_r) of eq. 2/3, racket axes (x, y, normal z).
        radius: ball radius [m]; a bounce happens when the ball's bottom meets the table.
        mass: ball mass [kg] (not used by eq. 1/2; kept for simulators).
        table: table geometry (:class:`ttrl.frames.Table`).
        lift: Magnus coefficient ``K_M / m`` [1/rad] of ``acc += lift * (w x v)``
            (:func:`ttrl.physics.dynamics.magnus_acceleration`); 0, the paper's model, makes
            spin irrelevant to the flight.
        spin_decay: ``dw/dt = -spin_decay * w`` [1/s] in flight.
        table_friction, racket_friction: Coulomb friction coefficient ``mu`` of the spin
            contact (:func:`ttrl.physics.dynamics.contact_bounce`); ``inf`` (default) never
            caps the tangential impulse, so a spinless ball bounces by eq. (2) exactly.
        inertia: the ball's moment of inertia over ``m r^2`` (2/3: a thin hollow shell).
    """

    # Koc et al., RobotLearning/optimpoly include/tabletennis.h (shared/reference/constants.md).
    gravity: float = 9.802
    # optimpoly C_d = 0.1414 1/m; agrees with Tebbe/tt3d 3.8e-4 kg/m / 2.7 g = 0.141.
    drag: float = 0.1414
    # optimpoly table model: tangential x 0.68, y 0.72, normal restitution 0.88.
    k_table: tuple[float, float, float] = (0.68, 0.72, -0.88)
    # Normal 0.78 from optimpoly and MPI pam_mujoco; optimpoly's racket model keeps the
    # tangential relative velocity (no friction), hence 1.0.
    k_racket: tuple[float, float, float] = (1.0, 1.0, -0.78)
    # ITTF 40 mm, 2.7 g ball.
    radius: float = 0.02
    mass: float = 0.0027
    table: Table = field(default_factory=Table)
    # Spinless by default (the paper ignores spin, II-B). A spin-aware model sets lift, e.g.
    # Tebbe et al.'s K_M = 9.726e-6 kg/m over 2.7 g (LIFT_TEBBE), or fits it.
    lift: float = 0.0
    spin_decay: float = 0.0
    table_friction: float = math.inf
    racket_friction: float = math.inf
    # constants.md: hollow shell, I = 2/3 m r^2.
    inertia: float = 2.0 / 3.0

    def __post_init__(self) -> None:
        for name in ("gravity", "radius", "mass", "inertia"):
            if _real(name, getattr(self, name)) <= 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("drag", "lift", "spin_decay"):
            if _real(name, getattr(self, name)) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)!r}")
        for name in ("table_friction", "racket_friction"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not float(v) > 0:
                raise ValueError(f"{name}: must be a real number > 0 (inf: no cap), got {v!r}")
        if not isinstance(self.table, Table):
            raise ValueError(
                f"table: expected a ttrl.frames.Table, got {type(self.table).__name__}"
            )
        # Frozen dataclass: normalise the tuples in place once, here.
        object.__setattr__(self, "k_table", _check_k("k_table", self.k_table))
        object.__setattr__(self, "k_racket", _check_k("k_racket", self.k_racket))
        for name in (
            "gravity", "drag", "radius", "mass", "lift", "spin_decay", "table_friction",
            "racket_friction", "inertia",
        ):  # fmt: skip
            object.__setattr__(self, name, float(getattr(self, name)))

    def gravity_vector(self, like: torch.Tensor) -> torch.Tensor:
        """``g = (0, 0, -gravity)`` [3] with ``like``'s dtype and device."""
        return torch.tensor((0.0, 0.0, -self.gravity), dtype=like.dtype, device=like.device)

    def k_table_tensor(self, like: torch.Tensor) -> torch.Tensor:
        """``k_table`` [3] with ``like``'s dtype and device."""
        return torch.tensor(self.k_table, dtype=like.dtype, device=like.device)

    def k_racket_tensor(self, like: torch.Tensor) -> torch.Tensor:
        """``k_racket`` [3] with ``like``'s dtype and device."""
        return torch.tensor(self.k_racket, dtype=like.dtype, device=like.device)

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any]) -> BallModel:
        """A model from a mapping (e.g. a Hydra/YAML config group) of field names to values.

        ``table`` may be a :class:`Table` or a mapping of its fields; missing keys keep the
        defaults; unknown keys raise ``ValueError`` (a typo must not be ignored).
        """
        if not isinstance(cfg, Mapping):
            raise ValueError(f"cfg: expected a mapping, got {type(cfg).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ValueError(f"cfg: unknown BallModel fields {unknown}; known: {sorted(known)}")
        kw = dict(cfg)
        if isinstance(kw.get("table"), Mapping):
            try:
                kw["table"] = Table(**kw["table"])
            except TypeError as err:
                raise ValueError(f"table: {err}") from err
        for key in ("k_table", "k_racket"):
            if key in kw and not isinstance(kw[key], str | bytes):
                kw[key] = tuple(kw[key])
        return cls(**kw)

    @property
    def spinning(self) -> bool:
        """True when spin changes the flight (``lift > 0``)."""
        return self.lift > 0.0

    def friction_inv(self, surface: str = "table") -> float:
        """``1 / mu`` of ``surface`` ("table" or "racket") for the contact kernel (0: no cap)."""
        return 1.0 / (self.table_friction if surface == "table" else self.racket_friction)

    @property
    def contact_height(self) -> float:
        """z of the ball centre when its bottom touches the table top [m]."""
        return self.table.height + self.radius
