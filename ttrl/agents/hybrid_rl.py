"""The Hybrid RL agent (section III-C-2): the model-based prediction as state, learned offsets
on its hitting position and time, racket velocity and orientation learned from scratch.

Beyond the paper, ``action.prior: model_based`` (``conf/agent/hybrid_rl_mb.yaml``) learns
offsets on the whole model-based action instead: velocity and orientation too are offsets in
boxes centred on what the model-based agent (``conf/agent/model_based.yaml``, written into
the observation by :class:`ModelBasedPrior`) would play, so the untrained policy plays it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

from ttrl.agents.mapping import LearnedOrientation, Normaliser, affine, box, floats
from ttrl.config import structured

PRED_KEYS = ("pred_hit_pos", "pred_hit_time", "pred_ball_vel")
PRIOR_KEY = "prior_action"  # [N, 10] the model-based HitAction (ModelBasedPrior)
PRIOR_OUTCOME_KEY = "prior_outcome"  # [N, 1] int64 its timing outcome (model_based.OUTCOMES)
# The outcomes one-hot in the state (observation.prior); "unchecked" (-1) rows are all zero.
PRIOR_OUTCOMES = (0, 1, 2, 3)
PRIORS = ("box", "model_based")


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
        prior: ``box`` (the paper: v_h and the orientation magnitudes affine on their boxes)
            or ``model_based`` (every part an offset on the model-based action
            ``prior_action``: p_h +- dpos_limit, T_h + dtime_range, v_h +- prior_vel_offset,
            world rpy +- prior_rpy_offset).
        prior_vel_offset: ``[3]`` half-widths of the v_h offset [m/s] (model_based prior).
        prior_rpy_offset: ``[3]`` half-widths of the roll-pitch-yaw offset [rad] (model_based).
        observe_prior: the state also holds the model-based action and its timing outcome
            (``observation.prior``; ``ModelBasedPrior`` writes them, with either prior kind).
        prior_obs_center, prior_obs_scale: normalisation of the prior's 7 state entries.
    """

    dpos_limit: tuple[float, ...]
    dtime_range: tuple[float, ...]
    orientation: LearnedOrientation
    vel_low: tuple[float, ...]
    vel_high: tuple[float, ...]
    include_target: bool
    obs_center: tuple[float, ...]
    obs_scale: tuple[float, ...]
    prior: str = "box"
    prior_vel_offset: tuple[float, ...] = (0.0, 0.0, 0.0)
    prior_rpy_offset: tuple[float, ...] = (0.0, 0.0, 0.0)
    observe_prior: bool = False
    prior_obs_center: tuple[float, ...] = (0.0,) * 7
    prior_obs_scale: tuple[float, ...] = (1.0,) * 7

    @classmethod
    def from_mapping(
        cls,
        cfg: Mapping[str, Any],
        include_target: bool = True,
        home_rpy: tuple[float, float, float] | None = None,
    ) -> HybridRLConfig:
        """From the agent config; ``include_target`` comes from the training env (random
        targets), ``home_rpy`` resolves ``face_rpy_deg: home`` [rad]. ``cfg``:
        :class:`ttrl.agents.config.HybridRLSettings`, or a partial mapping of its keys on top
        of its defaults."""
        from ttrl.agents.config import HybridRLSettings

        cfg = dataclasses.asdict(structured(HybridRLSettings, cfg, "agent"))
        a = cfg["action"]
        prior_cfg = a.get("prior") or {"kind": "box"}
        # prior_cfg["agent"]: the model-based agent's config (ttrl.training.problem builds
        # the prior from it)
        prior = prior_cfg.get("kind", "box")
        if prior not in PRIORS:
            raise ValueError(f"agent.action.prior.kind: expected one of {PRIORS}, got {prior!r}")
        vel_off = floats("prior.vel_offset", prior_cfg.get("vel_offset", (0.0, 0.0, 0.0)), 3)
        rpy_off = floats("prior.rpy_offset_deg", prior_cfg.get("rpy_offset_deg", (0, 0, 0)), 3)
        if min(vel_off) < 0 or min(rpy_off) < 0:
            raise ValueError(f"agent.action.prior: offsets must be >= 0, got {prior_cfg}")
        dpos = floats("dpos_limit", a["dpos_limit"], 3)
        if min(dpos) < 0:
            raise ValueError(f"dpos_limit: expected >= 0, got {dpos}")
        dt = floats("dtime_range", a["dtime_range"], 2)
        if dt[0] > dt[1]:
            raise ValueError(f"dtime_range: expected low <= high, got {dt}")
        vel = box("vel", a["vel_low"], a["vel_high"], 3)
        o = cfg["observation"]
        observe_prior = bool(o.get("prior", False))
        return cls(
            dpos_limit=dpos,
            dtime_range=dt,
            orientation=LearnedOrientation.from_mapping(a["orientation"], home_rpy),
            vel_low=vel[0],
            vel_high=vel[1],
            include_target=bool(include_target),
            obs_center=floats("observation.center", o["center"], 9),
            obs_scale=floats("observation.scale", o["scale"], 9),
            prior=prior,
            prior_vel_offset=vel_off,
            prior_rpy_offset=tuple(math.radians(v) for v in rpy_off),
            observe_prior=observe_prior,
            prior_obs_center=floats("observation.prior_center", o["prior_center"], 7),
            prior_obs_scale=floats("observation.prior_scale", o["prior_scale"], 7),
        )


class HybridRLMapping:
    """Observation ``[N, 7 or 9]`` and action mapping of the Hybrid RL agent.

    Action layout of the policy (all in [-1, 1]): ``[Delta p_h (3), |phi_h| (3), v_h (3),
    Delta T_h (1)]``; world action ``[p_hat + Delta p_h, phi_h, v_h, T_hat + Delta T_h]``.
    With the model-based prior: ``[Delta p_h (3), Delta rpy (3), Delta v_h (3), Delta T_h (1)]``
    on the prior action ``[p, rpy, v, T]``: ``[p + Delta p_h, rpy + Delta rpy, v + Delta v_h,
    T + Delta T_h]``.
    """

    act_dim = 10

    def __init__(self, config: HybridRLConfig) -> None:
        self.config = config
        n = 9 if config.include_target else 7
        keys = PRED_KEYS + (("target",) if config.include_target else ())
        self.state_keys = keys
        if config.observe_prior:
            keys += (PRIOR_KEY, PRIOR_OUTCOME_KEY)
        self.obs_keys = keys
        self.obs_dim = n + (7 + len(PRIOR_OUTCOMES) if config.observe_prior else 0)
        self.normalise = Normaliser(config.obs_center[:n], config.obs_scale[:n])
        self.normalise_prior = Normaliser(config.prior_obs_center, config.prior_obs_scale)

    def observation(self, td: TensorDictBase) -> torch.Tensor:
        """``[N, 7|9]`` = normalised (p_hat [m], T_hat [s], bdot_h [m/s][, b_tgt [m]]); with
        ``observe_prior`` then the prior's normalised (rpy [rad], v_h [m/s], T_h - T_hat [s])
        and its outcome one-hot: ``[N, 18|20]``."""
        state = self.normalise(torch.cat([td.get(k) for k in self.state_keys], -1))
        if not self.config.observe_prior:
            return state
        prior = td.get(PRIOR_KEY).to(state.dtype)
        dtime = prior[:, 9:10] - td.get("pred_hit_time").to(state.dtype)
        seen = self.normalise_prior(torch.cat([prior[:, 3:9], dtime], -1))
        outcome = td.get(PRIOR_OUTCOME_KEY)
        codes = torch.tensor(PRIOR_OUTCOMES, device=outcome.device)
        onehot = (outcome == codes).to(state.dtype)  # [N, 1] against [4] -> [N, 4]
        return torch.cat([state, seen, onehot], -1)

    def action(self, a: torch.Tensor, td: TensorDictBase) -> torch.Tensor:
        """Policy output ``a [N, 10]`` in [-1, 1] -> HitAction tensor ``[N, 10]`` (world, SI)."""
        c = self.config
        t = lambda v: torch.tensor(v, dtype=a.dtype, device=a.device)  # noqa: E731
        a = a.clamp(-1.0, 1.0)
        dtime = affine(a[:, 9:10], t(c.dtime_range[0]), t(c.dtime_range[1]))
        if c.prior == "model_based":
            prior = td.get(PRIOR_KEY).to(a.dtype)
            return torch.cat(
                [
                    prior[:, 0:3] + t(c.dpos_limit) * a[:, 0:3],
                    prior[:, 3:6] + t(c.prior_rpy_offset) * a[:, 3:6],
                    prior[:, 6:9] + t(c.prior_vel_offset) * a[:, 6:9],
                    prior[:, 9:10] + dtime,
                ],
                -1,
            )
        pos = td.get("pred_hit_pos").to(a.dtype) + t(c.dpos_limit) * a[:, 0:3]
        rpy = c.orientation.rpy(a[:, 3:6], pos[:, 1], td.get("target")[:, 1].to(a.dtype))
        vel = affine(a[:, 6:9], t(c.vel_low), t(c.vel_high))
        time = td.get("pred_hit_time").to(a.dtype) + dtime
        return torch.cat([pos, rpy, vel, time], -1)


class ModelBasedPrior(Transform):
    """Writes the model-based agent's action ``prior_action [N, 10]`` (float32 HitAction
    ``[p_h, rpy, v_h, T_h]``) and its swing's timing outcome ``prior_outcome [N, 1]`` (int64,
    ``ttrl.agents.model_based.OUTCOMES``) on reset, the centre of the hybrid agent's offsets with
    ``action.prior: model_based``. A single-step env returns the reset observation with the
    step; the prior is kept from the reset.

    Args:
        agent: the model-based policy (``TableTennisProblem.make_model_based``'s settings:
            the env's predictor model, arm, planner and stroke latency).
    """

    def __init__(self, agent: Any) -> None:
        super().__init__(in_keys=list(agent.in_keys), out_keys=[PRIOR_KEY, PRIOR_OUTCOME_KEY])
        self.agent = agent
        self._last: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None

    def _add_prior(self, td: TensorDictBase) -> TensorDictBase:
        keys = [k for k in (*self.agent.in_keys, "ball_state") if k in td.keys()]
        inputs = td.select(*keys)
        state = torch.cat([inputs.get(k).reshape(td.batch_size[0], -1).double() for k in keys], -1)
        last = self._last
        if last is None or last[0].shape != state.shape or not torch.equal(last[0], state):
            out = self.agent(inputs.clone())
            action = out.get("action").to(torch.float32)
            self._last = last = (state, action, out.get("mb_outcome"))
        td.set(PRIOR_KEY, last[1].clone())
        td.set(PRIOR_OUTCOME_KEY, last[2].clone())
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._add_prior(next_tensordict)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._add_prior(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._add_prior(tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = observation_spec.shape
        observation_spec[PRIOR_KEY] = Unbounded(
            shape=(*shape, 10), dtype=torch.float32, device=observation_spec.device
        )
        observation_spec[PRIOR_OUTCOME_KEY] = Unbounded(
            shape=(*shape, 1), dtype=torch.int64, device=observation_spec.device
        )
        return observation_spec
