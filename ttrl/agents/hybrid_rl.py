"""The Hybrid RL agent (section III-C-2): the model-based prediction as state, learned offsets
on its hitting position and time, racket velocity and orientation learned from scratch."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase

from ttrl.agents.mapping import LearnedOrientation, Normaliser, affine, box, floats
from ttrl.config import check_keys

PRED_KEYS = ("pred_hit_pos", "pred_hit_time", "pred_ball_vel")


@dataclass(frozen=True)
class HybridRLConfig:
    """Observation and action bounds of the Hybrid RL agent (``conf/agent/hybrid_rl.yaml``).

    Attributes:
        dpos_limit: ``[3]`` offset Delta p_h bound per axis, +- [m] (the paper's 10 cm).
        dtime_range: ``(low, high)`` of the offset Delta T_h [s] on the predicted T_h.
        orientation: the learned racket orientation (magnitudes and forced signs).
        vel_low, vel_high: ``[3]`` box of the racket velocity v_h, world frame [m/s].
        include_target: the target b_tgt is part of the state (training with random
            targets); without it the state is (p_h, T_h, bdot_h) in R^7.
        obs_center, obs_scale: normalisation of (p_h, T_h, bdot_h[, b_tgt]), 9 entries (the
            last two used only with the target).
    """

    dpos_limit: tuple[float, ...]
    dtime_range: tuple[float, ...]
    orientation: LearnedOrientation
    vel_low: tuple[float, ...]
    vel_high: tuple[float, ...]
    include_target: bool
    obs_center: tuple[float, ...]
    obs_scale: tuple[float, ...]

    @classmethod
    def from_mapping(
        cls,
        cfg: Mapping[str, Any],
        include_target: bool = True,
        home_rpy: tuple[float, float, float] | None = None,
    ) -> HybridRLConfig:
        """From the agent config; ``include_target`` comes from the training env (random
        targets), ``home_rpy`` resolves ``face_rpy_deg: home`` [rad]."""
        a = cfg["action"]
        check_keys(
            "agent.action", a, {"dpos_limit", "dtime_range", "orientation", "vel_low", "vel_high"}
        )
        dpos = floats("dpos_limit", a["dpos_limit"], 3)
        if min(dpos) < 0:
            raise ValueError(f"dpos_limit: expected >= 0, got {dpos}")
        dt = floats("dtime_range", a["dtime_range"], 2)
        if dt[0] > dt[1]:
            raise ValueError(f"dtime_range: expected low <= high, got {dt}")
        vel = box("vel", a["vel_low"], a["vel_high"], 3)
        o = cfg["observation"]
        check_keys("agent.observation", o, {"center", "scale"})
        return cls(
            dpos_limit=dpos,
            dtime_range=dt,
            orientation=LearnedOrientation.from_mapping(a["orientation"], home_rpy),
            vel_low=vel[0],
            vel_high=vel[1],
            include_target=bool(include_target),
            obs_center=floats("observation.center", o["center"], 9),
            obs_scale=floats("observation.scale", o["scale"], 9),
        )


class HybridRLMapping:
    """Observation ``[N, 7 or 9]`` and action mapping of the Hybrid RL agent.

    Action layout of the policy (all in [-1, 1]): ``[Delta p_h (3), |phi_h| (3), v_h (3),
    Delta T_h (1)]``; world action ``[p_hat + Delta p_h, phi_h, v_h, T_hat + Delta T_h]``.
    """

    act_dim = 10

    def __init__(self, config: HybridRLConfig) -> None:
        self.config = config
        n = 9 if config.include_target else 7
        self.obs_keys = PRED_KEYS + (("target",) if config.include_target else ())
        self.obs_dim = n
        self.normalise = Normaliser(config.obs_center[:n], config.obs_scale[:n])

    def observation(self, td: TensorDictBase) -> torch.Tensor:
        """``[N, 7|9]`` = normalised (p_hat [m], T_hat [s], bdot_h [m/s][, b_tgt [m]])."""
        parts = [td.get(k) for k in self.obs_keys]
        return self.normalise(torch.cat(parts, -1))

    def action(self, a: torch.Tensor, td: TensorDictBase) -> torch.Tensor:
        """Policy output ``a [N, 10]`` in [-1, 1] -> HitAction tensor ``[N, 10]`` (world, SI)."""
        c = self.config
        t = lambda v: torch.tensor(v, dtype=a.dtype, device=a.device)  # noqa: E731
        a = a.clamp(-1.0, 1.0)
        pos = td.get("pred_hit_pos").to(a.dtype) + t(c.dpos_limit) * a[:, 0:3]
        rpy = c.orientation.rpy(a[:, 3:6], pos[:, 1], td.get("target")[:, 1].to(a.dtype))
        vel = affine(a[:, 6:9], t(c.vel_low), t(c.vel_high))
        dtime = affine(a[:, 9:10], t(c.dtime_range[0]), t(c.dtime_range[1]))
        time = td.get("pred_hit_time").to(a.dtype) + dtime
        return torch.cat([pos, rpy, vel, time], -1)
