"""Observation and action mappings of the learning agents (section III-C), as TorchRL transforms.

A learning agent's policy sees a normalised ``observation [N, d]`` and outputs a normalised
``action [N, 10]`` in [-1, 1]; its *mapping* turns the env's keys into the observation and
the policy output into the env's world-frame HitAction ``[N, 10]``. :class:`ObservationMapping`
and :class:`ActionMapping` wrap a mapping as TorchRL transforms, so a ``TransformedEnv``
exposes the agent's own spaces and the replay buffer stores normalised actions (what the
TD3 critic is trained on).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.transforms import Transform

from ttrl.agents.racket import DEFAULT_FACE_RPY, face_matrix, facing_to_rpy
from ttrl.config import check_keys
from ttrl.config.checks import vector as floats  # n finite floats of a config entry

SIGN_MODES = ("target_y", "-target_y", "positive", "negative")


def affine(u: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """``u`` in [-1, 1] -> ``low + (u + 1) / 2 (high - low)`` (elementwise, broadcasting)."""
    return low + 0.5 * (u + 1.0) * (high - low)


def box(name: str, low: Any, high: Any, n: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """A checked box ``(low [n], high [n])`` with ``low <= high``."""
    lo, hi = floats(f"{name}_low", low, n), floats(f"{name}_high", high, n)
    if any(a > b for a, b in zip(lo, hi, strict=True)):
        raise ValueError(f"{name}: low must be <= high, got {lo} / {hi}")
    return lo, hi


@dataclass(frozen=True)
class LearnedOrientation:
    """The racket orientation of the learning agents: facing angles (elevation, azimuth, spin)
    relative to R_face (:mod:`ttrl.agents.racket`), of which only the magnitudes are learned;
    the signs are forced (section III-C-1).

    Attributes:
        magnitude_low, magnitude_high: ``[3]`` range of each angle's magnitude [rad], >= 0.
        signs: per angle, ``"target_y"`` (sign of ``target_y - p_h,y``: the normal turns
            towards the target's side), ``"-target_y"`` (the opposite sign), ``"positive"``
            or ``"negative"``. The defaults (elevation up, azimuth towards the target, spin
            against it) are the signs the model-based agent's solutions take on the paper arm.
        face_rpy: world rpy of R_face [rad].
    """

    magnitude_low: tuple[float, float, float]
    magnitude_high: tuple[float, float, float]
    signs: tuple[str, str, str] = ("positive", "target_y", "-target_y")
    face_rpy: tuple[float, float, float] = DEFAULT_FACE_RPY

    def __post_init__(self) -> None:
        lo, hi = box("magnitude", self.magnitude_low, self.magnitude_high, 3)
        if min(lo) < 0:
            raise ValueError(f"magnitude_low must be >= 0 (signs are forced), got {lo}")
        if len(self.signs) != 3 or any(s not in SIGN_MODES for s in self.signs):
            raise ValueError(f"signs: expected 3 of {list(SIGN_MODES)}, got {self.signs!r}")
        object.__setattr__(self, "magnitude_low", lo)
        object.__setattr__(self, "magnitude_high", hi)
        object.__setattr__(self, "signs", tuple(self.signs))
        object.__setattr__(self, "face_rpy", floats("face_rpy", self.face_rpy, 3))

    @classmethod
    def from_mapping(
        cls, cfg: Mapping[str, Any], home_rpy: tuple[float, float, float] | None = None
    ) -> LearnedOrientation:
        """From ``{magnitude_low_deg, magnitude_high_deg, signs, face_rpy_deg}``;
        ``face_rpy_deg: home`` takes ``home_rpy`` [rad] (the arm's home racket orientation)."""
        check_keys(
            "orientation", cfg, {"magnitude_low_deg", "magnitude_high_deg", "signs", "face_rpy_deg"}
        )
        rad = lambda k: tuple(math.radians(v) for v in floats(k, cfg[k], 3))  # noqa: E731
        face = cfg.get("face_rpy_deg")
        if face == "home":
            if home_rpy is None:
                raise ValueError(
                    "orientation.face_rpy_deg: 'home' needs the arm's home orientation"
                )
            face_rpy = tuple(home_rpy)
        else:
            face_rpy = rad("face_rpy_deg") if face is not None else DEFAULT_FACE_RPY
        return cls(
            magnitude_low=rad("magnitude_low_deg"),  # type: ignore[arg-type]
            magnitude_high=rad("magnitude_high_deg"),  # type: ignore[arg-type]
            signs=tuple(cfg.get("signs", ("positive", "target_y", "-target_y"))),  # type: ignore[arg-type]
            face_rpy=face_rpy,  # type: ignore[arg-type]
        )

    def angles(self, u: torch.Tensor, hit_y: torch.Tensor, target_y: torch.Tensor) -> torch.Tensor:
        """Facing angles ``[N, 3]`` [rad] from policy outputs ``u [N, 3]`` in [-1, 1], the
        hitting positions' y ``[N]`` and the targets' y ``[N]`` [m]."""
        lo = torch.tensor(self.magnitude_low, dtype=u.dtype, device=u.device)
        hi = torch.tensor(self.magnitude_high, dtype=u.dtype, device=u.device)
        mag = affine(u, lo, hi)
        side = torch.where(target_y >= hit_y, 1.0, -1.0).to(u.dtype)
        cols = []
        for i, mode in enumerate(self.signs):
            if mode in ("target_y", "-target_y"):
                sign = side if mode == "target_y" else -side
            else:
                sign = torch.full_like(side, 1.0 if mode == "positive" else -1.0)
            cols.append(sign * mag[:, i])
        return torch.stack(cols, -1)

    def rpy(self, u: torch.Tensor, hit_y: torch.Tensor, target_y: torch.Tensor) -> torch.Tensor:
        """World roll-pitch-yaw ``[N, 3]`` [rad] (HitAction) of :meth:`angles`."""
        ang = self.angles(u, hit_y, target_y)
        return facing_to_rpy(ang, face_matrix(self.face_rpy, ang))


class AgentMapping(Protocol):
    """What an observation/action mapping provides (pure RL, hybrid RL)."""

    obs_keys: tuple[str, ...]
    obs_dim: int
    act_dim: int

    def observation(self, td: TensorDictBase) -> torch.Tensor: ...

    def action(self, a: torch.Tensor, td: TensorDictBase) -> torch.Tensor: ...


class Normaliser:
    """``(x - center) / scale`` on a feature vector ``[N, d]`` (fixed, from config)."""

    def __init__(self, center: Sequence[float], scale: Sequence[float]) -> None:
        if len(center) != len(scale) or any(s <= 0 for s in scale):
            raise ValueError(
                f"obs_center/obs_scale: same length and scale > 0, got {center} / {scale}"
            )
        self.center = tuple(float(c) for c in center)
        self.scale = tuple(float(s) for s in scale)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        c = torch.tensor(self.center, dtype=x.dtype, device=x.device)
        s = torch.tensor(self.scale, dtype=x.dtype, device=x.device)
        return (x - c) / s


class ObservationMapping(Transform):
    """Writes the agent's normalised ``observation [N, d]`` (float32) on reset and step."""

    def __init__(self, mapping: AgentMapping) -> None:
        super().__init__(in_keys=list(mapping.obs_keys), out_keys=["observation"])
        self.mapping = mapping

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        obs = self.mapping.observation(next_tensordict).to(torch.float32)
        next_tensordict.set("observation", obs)
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch = observation_spec.shape
        observation_spec["observation"] = Unbounded(
            shape=(*batch, self.mapping.obs_dim),
            dtype=torch.float32,
            device=observation_spec.device,
        )
        return observation_spec


class ActionMapping(Transform):
    """Maps the policy's normalised ``action [N, 10]`` in [-1, 1] to the env's world-frame
    HitAction ``[N, 10]`` before each step (the outer TensorDict keeps the normalised one)."""

    def __init__(self, mapping: AgentMapping) -> None:
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=["action"], out_keys_inv=["action"])
        self.mapping = mapping

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = tensordict.get("action")
        world = self.mapping.action(a, tensordict)
        tensordict.set("action", world.to(a.dtype))
        return tensordict

    def transform_action_spec(self, action_spec: Any) -> Any:
        def unit(spec: Any) -> Bounded:
            return Bounded(
                low=-1.0, high=1.0, shape=spec.shape, dtype=torch.float32, device=spec.device
            )

        if isinstance(action_spec, Composite):
            action_spec["action"] = unit(action_spec["action"])
            return action_spec
        return unit(action_spec)
