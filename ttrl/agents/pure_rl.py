"""The model-free Pure RL agent (section III-C-1): state (b_init, bdot_init, b_tgt) in R^8,
action [p_h, phi_h, v_h, T_h] in R^10 inside config bounds, Euler-angle signs forced."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase

from ttrl.agents.mapping import LearnedOrientation, Normaliser, affine, box, floats
from ttrl.config import structured

OBS_KEYS = ("ball_pos", "ball_vel", "target")


@dataclass(frozen=True)
class PureRLConfig:
    """Observation normalisation and action bounds of the Pure RL agent
    (``conf/agent/pure_rl.yaml``).

    Attributes:
        pos_low, pos_high: ``[3]`` box of the hitting position p_h, world frame [m].
        orientation: the learned racket orientation (magnitudes and forced signs).
        vel_low, vel_high: ``[3]`` box of the racket velocity v_h, world frame [m/s].
        time_range: ``(low, high)`` of the hitting time T_h [s].
        obs_center, obs_scale: ``[8]`` normalisation of (b_init, bdot_init, b_tgt).
    """

    pos_low: tuple[float, ...]
    pos_high: tuple[float, ...]
    orientation: LearnedOrientation
    vel_low: tuple[float, ...]
    vel_high: tuple[float, ...]
    time_range: tuple[float, ...]
    obs_center: tuple[float, ...]
    obs_scale: tuple[float, ...]

    @classmethod
    def from_mapping(
        cls, cfg: Mapping[str, Any], home_rpy: tuple[float, float, float] | None = None
    ) -> PureRLConfig:
        """From the agent config (:class:`ttrl.agents.config.PureRLSettings`, or a partial
        mapping of its keys on top of its defaults); ``home_rpy`` resolves ``face_rpy_deg:
        home`` [rad]."""
        from ttrl.agents.config import PureRLSettings

        cfg = dataclasses.asdict(structured(PureRLSettings, cfg, "agent"))
        a = cfg["action"]
        pos = box("pos", a["pos_low"], a["pos_high"], 3)
        vel = box("vel", a["vel_low"], a["vel_high"], 3)
        t = floats("time_range", a["time_range"], 2)
        if not 0 < t[0] <= t[1]:
            raise ValueError(f"time_range: expected 0 < low <= high, got {t}")
        o = cfg["observation"]
        return cls(
            pos_low=pos[0],
            pos_high=pos[1],
            orientation=LearnedOrientation.from_mapping(a["orientation"], home_rpy),
            vel_low=vel[0],
            vel_high=vel[1],
            time_range=t,
            obs_center=floats("observation.center", o["center"], 8),
            obs_scale=floats("observation.scale", o["scale"], 8),
        )


class PureRLMapping:
    """Observation ``[N, 8]`` and action mapping of the Pure RL agent.

    Action layout of the policy (all in [-1, 1]): ``[p_h (3), |phi_h| (3), v_h (3), T_h (1)]``;
    each affine onto its box, the angles as forced-sign magnitudes.
    """

    obs_keys = OBS_KEYS
    obs_dim = 8
    act_dim = 10

    def __init__(self, config: PureRLConfig) -> None:
        self.config = config
        self.normalise = Normaliser(config.obs_center, config.obs_scale)

    def observation(self, td: TensorDictBase) -> torch.Tensor:
        """``[N, 8]`` = normalised (b_init [m], bdot_init [m/s], b_tgt [m])."""
        x = torch.cat([td.get("ball_pos"), td.get("ball_vel"), td.get("target")], -1)
        return self.normalise(x)

    def action(self, a: torch.Tensor, td: TensorDictBase) -> torch.Tensor:
        """Policy output ``a [N, 10]`` in [-1, 1] -> HitAction tensor ``[N, 10]`` (world, SI)."""
        c = self.config
        t = lambda v: torch.tensor(v, dtype=a.dtype, device=a.device)  # noqa: E731
        a = a.clamp(-1.0, 1.0)
        pos = affine(a[:, 0:3], t(c.pos_low), t(c.pos_high))
        rpy = c.orientation.rpy(a[:, 3:6], pos[:, 1], td.get("target")[:, 1].to(a.dtype))
        vel = affine(a[:, 6:9], t(c.vel_low), t(c.vel_high))
        time = affine(a[:, 9:10], t(c.time_range[0]), t(c.time_range[1]))
        return torch.cat([pos, rpy, vel, time], -1)
