"""From configs to environments and agents (the agent kinds: :mod:`ttrl.agents.registry`).

``TableTennisProblem(agent_cfg, env_cfg)`` builds the env every agent of section III plays
in (``TableTennisEnv``, wrapped in the agent's transforms: the model-based hitting point for
the agents that read it, the learning agents' observation/action mappings) and the
model-based policy.
``BanditProblem`` stands in for it in tests of the TD3 machinery.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping
from typing import Any, Protocol

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.envs import Compose, EnvBase, TransformedEnv

from ttrl.agents import (
    ActionMapping,
    HybridRLMapping,
    ModelBasedAgent,
    ModelBasedConfig,
    ObservationMapping,
    PureRLMapping,
)
from ttrl.agents.hybrid_rl import ModelBasedPrior
from ttrl.agents.registry import agent_kind
from ttrl.agents.transforms import HitPointTransform
from ttrl.frames import matrix_to_rpy
from ttrl.kinematics import Arm
from ttrl.training.bandit import ContextualBanditEnv
from ttrl.training.td3 import TD3Config

# The info entries of a transition that target relabelling reads (TableTennisProblem.relabel).
RELABEL_INFO = ("returned", "landing_pos", "r_distance")


def plain(cfg: Any) -> Any:
    """A plain (resolved) dict/list from an OmegaConf node, or a deep copy of a plain value
    with every OmegaConf node inside it converted too (a dict of ``DictConfig`` sections,
    as ``experiments/reproduce.py`` passes, must not reach a checkpoint: ``torch.load``'s
    weights-only reader refuses OmegaConf objects)."""
    if isinstance(cfg, DictConfig) or OmegaConf.is_config(cfg):
        return OmegaConf.to_container(cfg, resolve=True)
    if isinstance(cfg, Mapping):
        return {k: plain(v) for k, v in cfg.items()}
    if isinstance(cfg, list):
        return [plain(v) for v in cfg]
    return copy.deepcopy(cfg)


def merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Recursive dict merge, ``over`` wins."""
    out = dict(base)
    for k, v in over.items():
        out[k] = (
            merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
        )
    return out


def _world_model(world: Any) -> Mapping[str, Any]:
    """The composed ``agent.world_model`` (``{ball: BallModel fields, ...}``)."""
    if not isinstance(world, Mapping):
        raise ValueError(
            f"agent.world_model: expected a world model composed by Hydra (the agent config's"
            f" defaults select conf/world_model/<name>.yaml), got {world!r}"
        )
    return world


def _world_ball(agent_cfg: Mapping[str, Any]) -> dict[str, Any]:
    """A model-based agent config with its world model's ball (``world_model.ball``, the
    identified constants) folded into ``ball_model``; its own ``ball_model`` keys win."""
    out = dict(agent_cfg)
    world_model = out.get("world_model")
    if world_model:
        ball = dict(_world_model(world_model).get("ball") or {})
        out["ball_model"] = {**ball, **(out.get("ball_model") or {})}
    return out


class World(Protocol):
    """Where an agent's balls are played: ``world(batch_size, seed, evaluation)`` returns a
    TorchRL env of ``batch_size`` single-step episodes (one ball each) with
    ``TableTennisEnv``'s interface: the observation keys the agent's transforms read
    (``ball_state [N, 6]`` float64 estimate, ``q_init [N, 6]`` float64, ``target [N, 2]``,
    ``ball_pos``/``ball_vel [N, 3]``), the world ``HitAction`` as action ``[N, 10]``,
    ``reward [N, 1]`` and an ``info`` entry (``hit``, ``returned``, ``distance``, ``sigma``,
    ``feasible``); and the attributes ``arm``, ``predictor_model``, ``planner_config``,
    ``config.hit_point``, ``config.vision.latency``. ``evaluation`` fixes the target at the
    centre (V-A-2). The simulated world is ``TableTennisEnv``; the robot package's real
    one implements the same (one ball per step, ``set_seed`` may ignore the seed)."""

    def __call__(self, batch_size: int, seed: int, evaluation: bool) -> EnvBase: ...


class TableTennisProblem:
    """Env and agent factory for one agent config and one env config.

    Args:
        agent_cfg: ``conf/agent/<name>.yaml`` (``kind``: model_based | pure_rl | hybrid_rl);
            its ``env_overrides`` are merged into the env config (e.g. the no-safety planner).
        env_cfg: ``conf/env/default.yaml`` (with overrides).
        robot_cfg: the ``robot`` config (``conf/robot/<name>.yaml`` with overrides, e.g.
            ``velocity_scale``); None: :meth:`Arm.default`, the paper's arm.
        device: env and policy device.
        include_target: hybrid agent only; None decides from the env (random targets: yes).
            A checkpoint passes its training value so the observation size matches.
        world: where the balls are played (:class:`World`); None: the simulated
            ``TableTennisEnv`` of ``env_cfg``. Another world (the real robot) gets the same
            agent transforms (:meth:`wrap`).
    """

    def __init__(
        self,
        agent_cfg: Mapping[str, Any],
        env_cfg: Mapping[str, Any],
        robot_cfg: Mapping[str, Any] | None = None,
        device: str | torch.device = "cpu",
        include_target: bool | None = None,
        world: World | None = None,
    ) -> None:
        from ttrl.envs import EnvConfig

        self.agent_cfg = plain(agent_cfg)
        # The model-based agent's identified world model (conf/world_model/<name>.yaml, written
        # by experiments/identify.py and composed into the agent config by Hydra) becomes its
        # ball_model; its own ball_model keys win. (The hit-point agents': make_env.)
        self.agent = agent_kind(self.agent_cfg.get("kind"))
        if not self.agent.hit_point:
            self.agent_cfg = _world_ball(self.agent_cfg)
        kind = self.agent.name
        self.kind: str = kind
        self.name: str = str(self.agent_cfg.get("name", kind))
        self.device = torch.device(device)
        overrides = self.agent_cfg.get("env_overrides") or {}
        self.env_cfg: dict[str, Any] = merge(plain(env_cfg) or {}, overrides)
        # Configs written before the robot config group named the arm in env.robot.
        if self.env_cfg.pop("robot", "paper_arm") != "paper_arm":
            raise ValueError("env.robot: the arm is the `robot` config group now (robot=<name>)")
        self.env_config = EnvConfig.from_mapping(self.env_cfg)  # validates, names bad keys
        self.robot_cfg = plain(robot_cfg)
        self.arm = Arm.default() if robot_cfg is None else Arm.from_config(self.robot_cfg)
        _, rot = self.arm.fk_world(self.arm.home.unsqueeze(0))
        home_rpy = tuple(float(v) for v in matrix_to_rpy(rot)[0])
        self.home_rpy = home_rpy
        inc = self.env_config.target == "random" if include_target is None else include_target
        built = self.agent.build(self.agent_cfg, home_rpy, inc)
        self.mapping: PureRLMapping | HybridRLMapping | None = None
        self.model_based_config: ModelBasedConfig | None = None
        if self.agent.learning:
            self.mapping = built
        else:
            self.model_based_config = built
        self.td3 = TD3Config.from_mapping(self.agent_cfg.get("td3", {})) if self.learning else None
        if self.td3 is not None and self.td3.model_rollouts and not self.agent.hit_point:
            raise ValueError(
                f"agent.td3.model_rollouts: agent {self.kind!r} is model-free (it has no world "
                "model of its own to imagine balls in); set it to 0"
            )
        if self.td3 is not None and self.td3.relabel_targets:
            why = self._no_relabel()
            if why:
                raise ValueError(f"agent.td3.relabel_targets: {why}; set it to 0")
        self.world = world
        self._internal: dict[int, Any] = {}

    def _no_relabel(self) -> str | None:
        """Why this agent's transitions cannot take another target (None: they can)."""
        m = self.mapping
        if self.env_config.target != "random":
            return "the training target is fixed (env.target), there is no other to relabel with"
        if isinstance(m, HybridRLMapping):
            c = m.config
            if not c.include_target:
                return "the hybrid's state holds no target"
            if c.prior == "model_based" or c.observe_prior:
                return (
                    "the model-based prior aims at the target: its action (the centre of the "
                    "offsets, or part of the state) would differ for another"
                )
        return None

    @property
    def learning(self) -> bool:
        return self.agent.learning

    @property
    def obs_dim(self) -> int:
        return self.mapping.obs_dim if self.mapping is not None else 0

    @property
    def act_dim(self) -> int:
        return 10

    @property
    def value_range(self) -> list[float]:
        """The reward's bounds (:func:`ttrl.envs.reward.reward_bounds`): one-step episodes,
        so every Q lies within them (a histogram critic's default range)."""
        from ttrl.envs.reward import reward_bounds

        return list(reward_bounds(self.env_config.reward))

    @property
    def value_terms(self) -> dict[str, tuple[float, float]]:
        """The reward's terms and their bounds (:func:`ttrl.envs.reward.term_bounds`): the
        heads of a per-term critic (``td3.critic_head: terms``)."""
        from ttrl.envs.reward import term_bounds

        return term_bounds(self.env_config.reward)

    @property
    def include_target(self) -> bool | None:
        m = self.mapping
        return m.config.include_target if isinstance(m, HybridRLMapping) else None

    def env_settings(self, evaluation: bool = False) -> dict[str, Any]:
        """The env config dict; evaluation fixes the target at the centre (V-A-2)."""
        cfg = copy.deepcopy(self.env_cfg)
        if evaluation:
            cfg["target"] = "center"
        return cfg

    def make_env(self, batch_size: int, seed: int, evaluation: bool = False) -> EnvBase:
        """``TableTennisEnv`` (N = batch_size; or the problem's :class:`World`) in the
        agent's transforms (:meth:`wrap`)."""
        if self.world is not None:
            return self.wrap(self.world(batch_size, seed, evaluation))
        from ttrl.envs import TableTennisEnv

        base = TableTennisEnv(
            self.env_settings(evaluation),
            batch_size=batch_size,
            device=self.device,
            seed=seed,
            arm=self.arm,
        )
        return self.wrap(base)

    def internal_env(self, batch_size: int) -> Any:
        """The agent's own simulation of its world (``TableTennisEnv``, ``batch_size`` rows,
        built once per size): this problem's env settings with the true ball replaced by the
        agent's world model (``agent.world_model.ball``, the identified constants; without
        one, the env's predictor ball, which the agent's prediction uses). Episodes are
        played in it with :meth:`TableTennisEnv.replay` of ``Episode.as_estimated``."""
        if self.world is not None:
            raise ValueError(
                "internal_env (agent.td3.model_rollouts): this problem plays in its own world "
                "(e.g. the robot), which keeps no simulated episode to imagine from; set "
                "agent.td3.model_rollouts=0"
            )
        if batch_size not in self._internal:
            from ttrl.envs import TableTennisEnv

            cfg = self.env_settings()
            world = self.agent_cfg.get("world_model")
            if world:
                ball = dict(_world_model(world).get("ball") or {})
            else:
                ball = dict(cfg.get("predictor_ball") or {})
            cfg["ball"] = {**(cfg.get("ball") or {}), **ball}
            cfg["backend"] = "torch"
            self._internal[batch_size] = TableTennisEnv(
                cfg, batch_size=batch_size, device=self.device, seed=0, arm=self.arm
            )
        return self._internal[batch_size]

    def imagine(
        self, env: EnvBase, data: TensorDictBase, k: int, std: float, generator: torch.Generator
    ) -> TensorDictBase:
        """Dyna's imagined transitions (``td3.model_rollouts``): for each ball of the last
        step of ``env`` (``data``: that step's ``[N]`` transitions as collected, policy
        actions in [-1, 1]), ``k`` actions, the played one plus Gaussian noise of std ``std``
        (clipped to the box), mapped to world actions by the agent's mapping and played in
        :meth:`internal_env` on the ball as the agent knows it (``Episode.as_estimated``).
        Returns ``[N k]`` transitions: ``data``'s keys with the imagined action, its
        predicted reward and the predicted info :data:`RELABEL_INFO` (what :meth:`relabel`
        reads) and reward terms (what a per-term critic learns)."""
        from ttrl.envs.reward import TERMS

        assert self.mapping is not None
        base = env.base_env if isinstance(env, TransformedEnv) else env
        rec = getattr(base, "last_step", None)
        n = data.shape[0]
        if rec is None or rec.episode.target.shape[0] != n:
            raise ValueError(f"imagine: data has {n} rows, not the env's last step's balls")
        ep = rec.episode
        state = torch.cat([ep.obs.est_pos, ep.obs.est_vel], -1)
        if "ball_state" in data.keys() and not torch.equal(data.get("ball_state").to(state), state):
            raise ValueError("imagine: data's balls are not the env's last step's balls")
        rows = torch.arange(n, device=state.device).repeat_interleave(k)
        seen = data[rows]
        a = seen.get("action")
        noise = torch.randn(a.shape, generator=generator, dtype=a.dtype).to(a.device)
        a = (a + std * noise).clamp(-1.0, 1.0)
        world = self.mapping.action(a, seen)
        sim = self.internal_env(n * k)
        td = sim.replay(ep.as_estimated().index(rows))
        td.set("action", world.to(torch.float32))
        nxt = sim.step(td).get("next")
        out = seen.exclude(("next", "info")).clone()
        out.set("action", a)
        out.set(("next", "reward"), nxt.get("reward").to(out.get(("next", "reward")).dtype))
        out.set(("next", "info"), nxt.get("info").select(*RELABEL_INFO, *TERMS))
        return out

    def relabel(self, data: TensorDictBase, k: int, generator: torch.Generator) -> TensorDictBase:
        """Hindsight target relabelling (``td3.relabel_targets``): each transition of
        ``data`` (``[N]`` as collected or imagined: the root keys the mapping reads, the
        policy action, ``next`` reward and info :data:`RELABEL_INFO`) ``k`` times with a new
        target drawn from the training region (``env.target_region``). The reward changes by
        the distance term alone (:func:`ttrl.envs.reward.distance_reward` for the new
        target; hit, net, height and landing do not depend on it), the observation is the
        mapping's for the new target. A copy is dropped where the mapping turns its action
        into another world action under the new target (the learned orientation's signs
        follow the target's side of the hit): what it records did not happen for that
        target. Returns the kept ``[M <= N k]`` transitions, ``data``'s keys."""
        from ttrl.envs.reward import distance_reward

        assert self.mapping is not None
        why = self._no_relabel()
        if why:
            raise ValueError(f"relabel: {why}")
        if not (isinstance(k, int) and k >= 1):
            raise ValueError(f"relabel: k must be an int >= 1, got {k!r}")
        info = data.get(("next", "info"), None)
        missing = [k for k in RELABEL_INFO if info is None or k not in info.keys()]
        if missing:
            raise ValueError(
                f"relabel: the transitions lack next/info {missing} (the world's step must "
                "report the outcome the distance term is computed from)"
            )
        n = data.shape[0]
        rows = torch.arange(n, device=data.device).repeat_interleave(k)
        td = data[rows].clone()
        a = td.get("action")
        before = self.mapping.action(a, td)
        old_target = td.get("target")
        td.set("target", self.env_config.target_region.sample(n * k, generator).to(old_target))
        td = td[(self.mapping.action(a, td) == before).all(-1)]
        obs = td.get("observation")
        new_obs = self.mapping.observation(td).to(obs.dtype)
        td.set("observation", new_obs)
        td.set(("next", "observation"), new_obs.clone())
        info = td.get(("next", "info"))
        old = info.get("r_distance")
        new = distance_reward(
            info.get("returned").reshape(-1),
            info.get("landing_pos").reshape(-1, 2),
            td.get("target"),
            self.env_config.reward,
        ).reshape(old.shape)
        reward = td.get(("next", "reward"))
        td.set(("next", "reward"), reward + (new - old).to(reward.dtype).reshape(reward.shape))
        info.set("r_distance", new.to(old.dtype))
        return td

    def wrap(self, base: EnvBase) -> EnvBase:
        """A world env in the agent's transforms: the hitting point for the kinds that read
        it, the hybrid's model-based prior, then the learning agents' observation/action
        mappings. ``base`` is a ``TableTennisEnv`` or anything with its keys and the
        attributes the transforms read (:class:`World`)."""
        transforms: list[Any] = []
        if self.agent.hit_point:
            # The agent's world model, if it has one, predicts its hitting point (pred_*).
            world = self.agent_cfg.get("world_model")
            ball = dict(_world_model(world).get("ball") or {}) if world else {}
            model = dataclasses.replace(base.predictor_model, **ball) if ball else None
            transforms.append(HitPointTransform.from_env(base, model))
        m = self.mapping
        if isinstance(m, HybridRLMapping) and (
            m.config.prior == "model_based" or m.config.observe_prior
        ):
            # The hybrid's model-based prior (the centre of its offsets, or only seen in its
            # state with observation.prior): its agent config (conf/agent/hybrid_rl_mb.yaml
            # composes conf/agent/model_based.yaml as action.prior.agent) in this env, with
            # that config's world model (identified) as the model-based row has it.
            prior = self.agent_cfg["action"]["prior"].get("agent")
            if not isinstance(prior, Mapping):
                raise ValueError(
                    "agent.action.prior.agent: the model-based prior's agent config is missing"
                    " (conf/agent/hybrid_rl_mb.yaml composes it; with agent=hybrid_rl and "
                    "agent.observation.prior=true add +agent@agent.action.prior.agent=model_based)"
                )
            cfg = ModelBasedConfig.from_mapping(_world_ball(prior), self.home_rpy)
            transforms.append(ModelBasedPrior(self._model_based_agent(base, cfg)))
        if self.mapping is not None:
            transforms += [ObservationMapping(self.mapping), ActionMapping(self.mapping)]
        if not transforms:
            return base
        return TransformedEnv(base, Compose(*transforms))

    def make_model_based(self, env: EnvBase) -> ModelBasedAgent:
        """The model-based policy, with the env's predictor ball model, arm, planner settings
        and stroke latency (the time from the latest frame to the swing's start)."""
        assert self.model_based_config is not None
        base = env.base_env if isinstance(env, TransformedEnv) else env
        return self._model_based_agent(base, self.model_based_config)

    @staticmethod
    def _model_based_agent(base: Any, config: ModelBasedConfig) -> ModelBasedAgent:
        return ModelBasedAgent(
            config,
            base.predictor_model,
            base.arm,
            planner=base.planner_config,
            start_delay=float(base.config.vision.latency),
        )


class BanditProblem:
    """:class:`~ttrl.training.bandit.ContextualBanditEnv` behind the problem interface."""

    kind = "bandit"
    name = "bandit"
    learning = True
    include_target = None

    def __init__(self, td3: TD3Config, obs_dim: int = 4, act_dim: int = 3) -> None:
        self.td3 = td3
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.device = torch.device("cpu")

    @property
    def value_range(self) -> list[float]:
        """The bandit's reward bounds: minus a mean squared difference of actions in [-1, 1]."""
        return [-4.0, 0.0]

    def make_env(self, batch_size: int, seed: int, evaluation: bool = False) -> EnvBase:
        return ContextualBanditEnv(self.obs_dim, self.act_dim, batch_size=batch_size, seed=seed)
