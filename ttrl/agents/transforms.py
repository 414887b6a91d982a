"""Agent-side observation transforms: what an agent computes from the env's observation.

The environment observes the ball (``ball_obs``, the estimate ``ball_state``) and the arm
(``q_init``); the model-based hitting point that the model-based and hybrid agents read
(section III-B, the ``pred_*`` keys) is computed here, by :func:`select_hit_point`, so that
``ttrl.envs`` imports no agent and an agent can run on the robot without the env.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Composite, Unbounded
from torchrl.envs import Transform

from ttrl.agents.hit_point import HitPoint, select_hit_point, spin_aware_state
from ttrl.kinematics import Arm
from ttrl.physics import BallModel
from ttrl.planning import PlannerConfig

# What the transform reads: the env's float64 state estimate [N, 6] (position then velocity
# at the latest frame, world frame, m and m/s) and the stroke's start configuration [N, 6].
STATE_KEY = "ball_state"
Q_INIT_KEY = "q_init"
# A spin-aware model estimates the spin from the frames themselves ([N, M, 3] m, [N, M] s).
OBS_KEY, OBS_T_KEY = "ball_obs", "ball_obs_t"
PRED_KEYS = ("pred_hit_pos", "pred_hit_time", "pred_ball_vel", "pred_valid")


class HitPointTransform(Transform):
    """Writes the model-based hitting point of each ball on reset and step (section III-B).

    Output keys (float32 unless stated, world frame, SI): ``pred_hit_pos [N, 3]`` (p_h),
    ``pred_hit_time [N, 1]`` (T_h from the stroke start: the latest frame + ``latency``, the
    action's clock) [s], ``pred_ball_vel [N, 3]``
    (bdot_h), ``pred_valid [N, 1]`` bool (False: no candidate; see :class:`HitPoint`).
    A single-step env returns the reset observation again with the step: the last result
    is kept and reused while ``ball_state`` and ``q_init`` are unchanged. A spin-aware
    ``model`` (``lift > 0``) predicts from the state and spin that
    :func:`ttrl.agents.hit_point.spin_aware_state` estimates from ``ball_obs`` and
    ``ball_obs_t`` instead of ``ball_state``.

    Args:
        arm: the robot (racket position at ``q_init``, the reach check).
        model: the agent's ball model of the prediction.
        planner_cfg: the planner whose hitting-position checks a candidate must pass.
        horizon: prediction horizon T_pred [s].
        dt: prediction sample period [s].
        latency: time from the latest frame to the stroke start [s] (the env's
            ``vision.latency``: the system knows its own pipeline delay).
    """

    def __init__(
        self,
        arm: Arm,
        model: BallModel,
        planner_cfg: PlannerConfig | None = None,
        horizon: float = 1.5,
        dt: float = 0.005,
        latency: float = 0.0,
    ) -> None:
        keys = [STATE_KEY, Q_INIT_KEY] + ([OBS_KEY, OBS_T_KEY] if model.spinning else [])
        super().__init__(in_keys=keys, out_keys=list(PRED_KEYS))
        self.arm = arm
        self.model = model
        self.planner_cfg = planner_cfg
        self.horizon = float(horizon)
        self.dt = float(dt)
        self.latency = float(latency)
        self._last: tuple[torch.Tensor, torch.Tensor, HitPoint] | None = None

    @classmethod
    def from_env(cls, env: Any, model: BallModel | None = None) -> HitPointTransform:
        """The transform with the settings of a ``TableTennisEnv`` (duck-typed: its ``arm``,
        ``predictor_model``, ``planner_config``, ``config.hit_point`` and
        ``config.vision.latency``), the prediction the env computed itself before this
        transform existed; ``model``: the agent's own ball model instead of the env's
        predictor (an agent's identified world model)."""
        hp = env.config.hit_point
        return cls(
            env.arm,
            env.predictor_model if model is None else model,
            env.planner_config,
            horizon=hp["horizon"],
            dt=hp["dt"],
            latency=env.config.vision.latency,
        )

    def hit_point(
        self,
        state: torch.Tensor,
        q_init: torch.Tensor,
        frames: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> HitPoint:
        """:func:`select_hit_point` of ``state [N, 6]`` from ``q_init [N, 6]`` (cached for the
        last inputs), in the dtype of ``state``; ``frames = (ball_obs_t, ball_obs)``: a
        spin-aware model's prediction from the state and spin estimated from them."""
        last = self._last
        if (
            last is not None
            and last[0].shape == state.shape
            and torch.equal(last[0], state)
            and torch.equal(last[1], q_init)
        ):
            return last[2]
        pos, vel, spin = state[:, :3], state[:, 3:], None
        if self.model.spinning and frames is not None:
            p, v, w, _ = spin_aware_state(*frames, self.model)
            pos, vel, spin = p.to(state), v.to(state), w.to(state)
        hp = select_hit_point(
            pos,
            vel,
            self.arm,
            q_init.to(state),
            self.model,
            self.planner_cfg,
            horizon=self.horizon,
            dt=self.dt,
            spin=spin,
        )
        self._last = (state.clone(), q_init.clone(), hp)
        return hp

    def _add_prediction(self, td: TensorDictBase) -> TensorDictBase:
        frames = None
        if self.model.spinning:
            frames = (td.get(OBS_T_KEY), td.get(OBS_KEY))
        hp = self.hit_point(td.get(STATE_KEY), td.get(Q_INIT_KEY), frames)
        f32 = torch.float32
        td.set("pred_hit_pos", hp.pos.to(f32))
        td.set("pred_hit_time", (hp.time - self.latency).to(f32).unsqueeze(-1))
        td.set("pred_ball_vel", hp.ball_vel.to(f32))
        td.set("pred_valid", hp.valid.unsqueeze(-1))
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._add_prediction(next_tensordict)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._add_prediction(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._add_prediction(tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        state = observation_spec[STATE_KEY]
        shape, dev = state.shape[:-1], state.device
        real = lambda k: Unbounded(shape=(*shape, k), dtype=torch.float32, device=dev)  # noqa: E731
        observation_spec["pred_hit_pos"] = real(3)
        observation_spec["pred_hit_time"] = real(1)
        observation_spec["pred_ball_vel"] = real(3)
        observation_spec["pred_valid"] = Binary(
            n=1, shape=(*shape, 1), dtype=torch.bool, device=dev
        )
        return observation_spec
