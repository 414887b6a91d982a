"""``TableTennisEnv``: the single-step, batched TorchRL environment of section V-A.

``reset()`` launches N balls, observes them and returns the observation (the noisy ball
frames, the state estimate b_init, bdot_init, the target b_tgt, the arm's start
configuration); what an agent computes from it (the model-based hitting point of the
model-based and hybrid agents) is an agent-side transform (``ttrl.agents.transforms``). One
``step(action)`` plans the swing (``ttrl.planning.plan_swing``), executes it in the
simulator chosen by ``backend`` and returns reward, ``done`` and the episode's ``info``.
Keys, shapes and units: :class:`TableTennisEnv`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, Protocol

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ttrl.envs.actuator import Motor
from ttrl.envs.config import EnvConfig, TrackingConfig
from ttrl.envs.crash import CrashCheck
from ttrl.envs.launch import Launch, sample_launch
from ttrl.envs.outcome import Outcome, Termination
from ttrl.envs.reward import TERMS, reward_terms
from ttrl.envs.tracking import ArmMotion, track
from ttrl.envs.vision_model import Observation, VisionObserver, frame_times, observe
from ttrl.kinematics import Arm
from ttrl.physics import BallModel
from ttrl.planning import HitAction, PlanStatus, SwingPlan, plan_swing

OBS_KEYS = (
    "ball_obs",
    "ball_obs_t",
    "ball_pos",
    "ball_vel",
    "ball_state",
    "target",
    "q_init",
)
INFO_KEYS = (
    "hit",
    "returned",
    "passed_net",
    "net_hit",
    "landing_pos",
    "distance",
    "net_height",
    "hit_time",
    "sigma",
    "feasible",
    "plan_reason",
    "invalid_action",
    "termination",
    "launch_speed",
    "crashed",
    "exec_error",
    "speed_excess",
    "accel_excess",
    *TERMS,
)


class Simulator(Protocol):
    """What a backend provides (``ttrl.envs.torch_sim``, ``ttrl.envs.pybullet_sim``)."""

    name: str

    def observe(self, launch: Launch, times: torch.Tensor) -> torch.Tensor: ...

    def arm_until(self, launch: Launch) -> float: ...

    def run(self, launch: Launch, motion: ArmMotion, active: torch.Tensor) -> Outcome: ...

    def close(self) -> None: ...


def make_simulator(cfg: EnvConfig, arm: Arm, model: BallModel) -> Simulator:
    """The backend of ``cfg.backend``."""
    if cfg.backend == "torch":
        from ttrl.envs.torch_sim import TorchSimulator

        return TorchSimulator(arm, model, cfg)
    from ttrl.envs.pybullet_sim import PyBulletSimulator

    return PyBulletSimulator(arm, model, cfg)


@dataclass
class Episode:
    """The state of a batch of episodes between ``reset`` and ``step`` (float64, env device).

    Attributes:
        launch: the launched balls (time 0 = launch).
        obs: the observations and the state estimate.
        target: ``[N, 2]`` landing target [m].
        q_init: ``[N, 6]`` arm configuration at stroke start [rad].
    """

    launch: Launch
    obs: Observation
    target: torch.Tensor
    q_init: torch.Tensor

    def index(self, rows: torch.Tensor | slice) -> Episode:
        """The episodes of ``rows`` (a slice, an int64 index ``[M]`` in ``[-N, N)``, which may
        repeat rows: ``arange(N).repeat_interleave(k)`` plays every ball ``k`` times, for
        :meth:`TableTennisEnv.replay`; or a bool mask ``[N]``)."""
        _check_rows(rows, int(self.target.shape[0]))
        obs = self.obs
        return Episode(
            launch=self.launch.index(rows),
            obs=Observation(obs.times[rows], obs.pos[rows], obs.est_pos[rows], obs.est_vel[rows]),
            target=self.target[rows],
            q_init=self.q_init[rows],
        )

    def as_estimated(self) -> Episode:
        """These episodes as the agent knows them, to be played in its own simulation (an
        env whose ball is the agent's world model): each ball launched at its latest frame
        (time 0 there) from the state estimate (``obs.est_pos``, ``obs.est_vel``), the frame
        times shifted so that the latest is 0 (the stroke starts ``vision.latency`` after
        it, as in the true episode); no spin, no own-side bounce before it, the aimed
        bounce unknown (zeros); target and start configuration as here."""
        n = self.target.shape[0]
        f64 = dict(dtype=torch.float64, device=self.target.device)
        obs = self.obs
        launch = Launch(
            pos=obs.est_pos.clone(),
            vel=obs.est_vel.clone(),
            bounce_pos=torch.zeros(n, 3, **f64),
            bounce_time=torch.zeros(n, **f64),
        )
        seen = Observation(obs.times - obs.times[:, -1:], obs.pos.clone(), obs.est_pos, obs.est_vel)
        return Episode(
            launch=launch, obs=seen, target=self.target.clone(), q_init=self.q_init.clone()
        )

    def merge(self, other: Episode, rows: torch.Tensor) -> Episode:
        """This episode batch with ``rows`` (bool ``[N]``) taken from ``other``."""

        def pick(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
            m = rows.view(-1, *([1] * (a.ndim - 1)))
            return torch.where(m, b, a)

        return Episode(
            launch=self.launch.where(rows, other.launch),
            obs=Observation(
                *(
                    pick(getattr(self.obs, f), getattr(other.obs, f))
                    for f in ("times", "pos", "est_pos", "est_vel")
                )
            ),
            target=pick(self.target, other.target),
            q_init=pick(self.q_init, other.q_init),
        )


def _check_rows(rows: object, n: int) -> None:
    """A ValueError naming ``rows`` unless it indexes a batch of ``n`` episodes."""
    want = (
        f"rows: expected a slice, an int64 index [M] in [-{n}, {n}) or a bool mask [{n}] "
        f"(the batch has {n} rows)"
    )
    if isinstance(rows, slice):
        if rows.step is not None and (not isinstance(rows.step, int) or rows.step <= 0):
            raise ValueError(f"{want}, got a slice with step {rows.step!r} (a positive int)")
        return
    if not isinstance(rows, torch.Tensor):
        raise ValueError(f"{want}, got {type(rows).__name__}")
    if rows.dtype not in (torch.int64, torch.bool):
        raise ValueError(f"{want}, got dtype {str(rows.dtype).removeprefix('torch.')}")
    if rows.ndim != 1:
        raise ValueError(f"{want}, got shape {tuple(rows.shape)}")
    if rows.dtype == torch.bool:
        if rows.numel() != n:
            raise ValueError(f"{want}, got a bool mask of length {rows.numel()}")
    elif rows.numel() and (int(rows.min()) < -n or int(rows.max()) >= n):
        raise ValueError(f"{want}, got values in [{int(rows.min())}, {int(rows.max())}]")


@dataclass
class StepRecord:
    """Everything about the last ``step`` (for rendering and debugging).

    Attributes:
        episode: the episodes that were played.
        action: ``[N, 10]`` the action as received (float64).
        executed: ``[N]`` bool, the stroke was executed.
        plan: the planned swings (time 0 = plan start).
        plan_start: ``[N]`` plan start since launch [s] (last frame + vision latency).
        motion: the executed arm motion (times since launch).
        outcome: what happened.
    """

    episode: Episode
    action: torch.Tensor
    executed: torch.Tensor
    plan: SwingPlan
    plan_start: torch.Tensor
    motion: ArmMotion
    outcome: Outcome


class TableTennisEnv(EnvBase):
    """Batched single-step table-tennis environment (section V-A), TorchRL ``EnvBase``.

    Every episode is one ball and one stroke: ``reset`` observes the incoming ball, ``step``
    executes the 10-number action and ends the episode (``done = terminated = True``).

    Observation (reset and step), float32 unless stated, world frame, SI units:
        ``ball_obs [N, 7, 3]`` noisy observed positions; ``ball_obs_t [N, 7]`` their times
        (latest = 0, earlier negative) [s]; ``ball_pos [N, 3]``, ``ball_vel [N, 3]`` the
        state estimated from them at the latest frame (b_init, bdot_init); ``ball_state [N, 6]``
        float64, the same estimate unrounded (position then velocity, for model-based
        consumers such as ``ttrl.agents.transforms.HitPointTransform``); ``target [N, 2]``
        landing target b_tgt; ``q_init [N, 6]`` float64 arm configuration at stroke start
        [rad]; ``info`` (below; zeros after ``reset``).

    Action ``action [N, 10]`` = ``[p_h (3), phi_h rpy (3), v_h (3), T_h (1)]`` (HitAction
    layout, world frame, T_h in s from the plan start = latest frame + vision latency),
    inside the ``Bounded`` box of ``cfg.action``; NaN/inf or out-of-box actions are rejected
    (or clipped, ``action.out_of_spec``) and flagged in ``info/invalid_action``.

    ``info`` [N]: ``hit``, ``returned``, ``passed_net``, ``net_hit``, ``feasible``,
    ``invalid_action`` bool [N, 1]; ``landing_pos`` [N, 2] [m]; ``distance`` [N, 1] landing
    to target [m] (0 unless returned); ``net_height`` [N, 1] ball-centre clearance over the
    net top at x = 0 [m]; ``hit_time`` [N, 1] contact time from the latest frame [s] (0
    without a hit); ``sigma`` [N, 1]; ``plan_reason`` [N, 1] int64 (``PlanStatus``);
    ``termination`` [N, 1] int64 (``Termination``; ``CRASH``: the executed stroke touched
    the table); ``launch_speed`` [N, 1] [m/s]; ``crashed`` bool [N, 1]; ``exec_error`` [N, 1]
    largest joint deviation of the executed motion from the plan at its hit time [rad];
    ``speed_excess``, ``accel_excess`` [N, 1] the plan's largest joint speed / acceleration
    over the motors' limits (> 1: beyond them; accel 0 without ``actuator``); the
    reward terms ``r_hit``, ``r_net``, ``r_height``, ``r_land``, ``r_distance`` [N, 1].

    Args:
        cfg: an :class:`EnvConfig`, a (partial) mapping of its fields, or None for
            ``conf/env/default.yaml``.
        batch_size: N, episodes per step.
        device: device of the TensorDicts (and of the torch backend's computation).
        seed: seed of the env's generator; None draws it from torch's global generator.
        arm: the robot (e.g. ``Arm.from_config(cfg.robot)``); None: :meth:`Arm.default`,
            the paper's arm.
    """

    batch_locked = True

    def __init__(
        self,
        cfg: EnvConfig | Mapping[str, Any] | None = None,
        batch_size: int | Any = 1,
        device: torch.device | str = "cpu",
        seed: int | None = None,
        arm: Arm | None = None,
    ) -> None:
        if isinstance(batch_size, int) and not isinstance(batch_size, bool):
            n = batch_size
        else:
            try:
                size = torch.Size(batch_size)
            except TypeError:
                size = None
            if size is None or len(size) != 1:
                raise ValueError(f"batch_size: expected an int or a 1-d size, got {batch_size!r}")
            n = size[0]
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"batch_size: expected an int >= 1, got {batch_size!r}")
        self.config = EnvConfig.default() if cfg is None else EnvConfig.from_mapping(cfg)
        super().__init__(device=device, batch_size=torch.Size([n]))
        cfg_ = self.config
        if arm is not None and not isinstance(arm, Arm):
            raise ValueError(
                f"arm: expected a ttrl.kinematics.Arm or None, got {type(arm).__name__}"
            )
        self.arm = Arm.default() if arm is None else arm
        self.ball_model = cfg_.ball_model()
        self.predictor_model = cfg_.predictor_model()
        self.planner_config = cfg_.planner_config()
        self._gen = torch.Generator()
        self._gen.manual_seed(int(torch.randint(0, 2**62, (1,))) if seed is None else int(seed))
        self.simulator = make_simulator(cfg_, self.arm, self.ball_model)
        self.vision = (
            VisionObserver(cfg_, self.ball_model) if cfg_.observation == "vision" else None
        )
        self.motor = (
            Motor.from_config(self.arm, cfg_.actuator, cfg_.tracking.time_constant)
            if cfg_.actuator.enabled
            else None
        )
        self.crash_check = (
            CrashCheck(self.arm, cfg_.crash, self.planner_config.table)
            if cfg_.crash.enabled
            else None
        )
        self._episode: Episode | None = None
        self.last_step: StepRecord | None = None
        self._make_specs()

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        b = self.batch_size
        f32 = torch.float32
        low, high = self.config.action.bounds()
        self._low = torch.tensor(low, dtype=torch.float64, device=self.device)
        self._high = torch.tensor(high, dtype=torch.float64, device=self.device)
        self.action_spec = Bounded(
            low=self._low.to(f32).expand(*b, 10).clone(),
            high=self._high.to(f32).expand(*b, 10).clone(),
            shape=(*b, 10),
            dtype=f32,
            device=self.device,
        )
        m = self.config.vision.n_obs
        flag = lambda: Binary(n=1, shape=(*b, 1), dtype=torch.bool, device=self.device)  # noqa: E731
        real = lambda *s: Unbounded(shape=(*b, *s), dtype=f32, device=self.device)  # noqa: E731
        info = Composite(
            hit=flag(),
            returned=flag(),
            passed_net=flag(),
            net_hit=flag(),
            feasible=flag(),
            invalid_action=flag(),
            landing_pos=real(2),
            distance=real(1),
            net_height=real(1),
            hit_time=real(1),
            sigma=real(1),
            launch_speed=real(1),
            crashed=flag(),
            exec_error=real(1),
            speed_excess=real(1),
            accel_excess=real(1),
            plan_reason=Categorical(
                n=len(PlanStatus), shape=(*b, 1), dtype=torch.int64, device=self.device
            ),
            termination=Categorical(
                n=len(Termination), shape=(*b, 1), dtype=torch.int64, device=self.device
            ),
            **{k: real(1) for k in TERMS},
            shape=b,
            device=self.device,
        )
        self.observation_spec = Composite(
            ball_obs=real(m, 3),
            ball_obs_t=real(m),
            ball_pos=real(3),
            ball_vel=real(3),
            ball_state=Unbounded(shape=(*b, 6), dtype=torch.float64, device=self.device),
            target=real(2),
            q_init=Unbounded(shape=(*b, 6), dtype=torch.float64, device=self.device),
            info=info,
            shape=b,
            device=self.device,
        )
        self.reward_spec = Unbounded(shape=(*b, 1), dtype=f32, device=self.device)

    # ------------------------------------------------------------------ seeding
    def _set_seed(self, seed: int | None) -> None:
        self._gen.manual_seed(int(torch.randint(0, 2**62, (1,))) if seed is None else int(seed))

    # ------------------------------------------------------------------ episodes
    @property
    def episode(self) -> Episode | None:
        """The episodes of the last ``reset`` (None before the first)."""
        return self._episode

    def sample_episode(self, n: int | None = None) -> Episode:
        """Launch and observe ``n`` (default N) new balls (consumes the env's generator)."""
        cfg = self.config
        n = self.batch_size[0] if n is None else n
        gen, dev = self._gen, self.device
        launch = sample_launch(n, cfg.launch, self.ball_model, gen)
        times = frame_times(n, cfg.vision, gen)
        if cfg.target == "random":
            target = cfg.target_region.sample(n, gen)
        else:
            target = (
                torch.tensor(cfg.target_region.center, dtype=torch.float64).expand(n, 2).clone()
            )
        launch = launch.to(dev)
        if launch.watch_from is not None:  # a serve: watched after its own-side bounce
            times = times + launch.watch_from.unsqueeze(-1).cpu()
        if self.vision is not None:  # env.observation = vision: rendered frames, ttrl.vision
            obs = self.vision.observe(self.simulator, launch, gen)
        else:
            true_pos = self.simulator.observe(launch, times.to(dev))
            obs = observe(true_pos, times.to(dev), cfg.vision, gen)
        q_init = self.arm.home.to(dev).expand(n, -1).clone()
        return Episode(launch=launch, obs=obs, target=target.to(dev), q_init=q_init)

    def replay(self, episode: Episode) -> TensorDictBase:
        """Play ``episode`` (N rows: balls of an earlier ``reset``, e.g. :meth:`Episode.index`
        of them to try several actions on the same ball) at the next ``step`` instead of new
        balls: the same launches, observations, targets and start configurations. Returns
        the observation as ``reset`` does; draws no random numbers (the env's generator, and
        so its later balls, stay as they were)."""
        if not isinstance(episode, Episode):
            raise ValueError(f"episode: expected an Episode, got {type(episode).__name__}")
        n = self.batch_size[0]
        if episode.target.shape[0] != n:
            raise ValueError(
                f"episode: expected {n} rows (the env's batch size), got {episode.target.shape[0]}"
            )
        ep = Episode(
            launch=episode.launch.to(self.device),
            obs=Observation(
                *(
                    getattr(episode.obs, f).to(self.device)
                    for f in ("times", "pos", "est_pos", "est_vel")
                )
            ),
            target=episode.target.to(self.device),
            q_init=episode.q_init.to(self.device),
        )
        self._episode = ep
        out = self._observation(ep)
        out.set("info", self._zero_info())
        return out

    def _observation(self, ep: Episode) -> TensorDict:
        f32 = torch.float32
        return TensorDict(
            {
                "ball_obs": ep.obs.pos.to(f32),
                "ball_obs_t": ep.obs.relative_times.to(f32),
                "ball_pos": ep.obs.est_pos.to(f32),
                "ball_vel": ep.obs.est_vel.to(f32),
                "ball_state": torch.cat([ep.obs.est_pos, ep.obs.est_vel], -1).double(),
                "target": ep.target.to(f32),
                "q_init": ep.q_init.double(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _zero_info(self) -> TensorDictBase:
        return self.observation_spec["info"].zero()

    # ------------------------------------------------------------------ TorchRL API
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        new = self.sample_episode()
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is not None and self._episode is not None and not bool(mask.all()):
            new = self._episode.merge(new, mask.reshape(-1).to(self.device))
        self._episode = new
        out = self._observation(new)
        out.set("info", self._zero_info())
        return out

    def _check_action(
        self, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(action to plan [N, 10] float64, executed [N] bool, invalid [N] bool)."""
        n = self.batch_size[0]
        if action.shape != (n, 10):
            raise ValueError(f"action: expected shape [{n}, 10], got {list(action.shape)}")
        a = action.to(device=self.device, dtype=torch.float64)
        finite = torch.isfinite(a).all(-1)
        cfg = self.config.action
        tol_lo = cfg.tolerance * self._low.abs().clamp_min(1.0)
        tol_hi = cfg.tolerance * self._high.abs().clamp_min(1.0)
        inside = ((a >= self._low - tol_lo) & (a <= self._high + tol_hi)).all(-1) & finite
        invalid = ~inside
        if cfg.out_of_spec == "clip":
            a = torch.where(finite.unsqueeze(-1), torch.clamp(a, self._low, self._high), a)
            executed = finite
        else:
            # Within-tolerance rows are clamped onto the box; the others are not executed.
            a = torch.where(inside.unsqueeze(-1), torch.clamp(a, self._low, self._high), a)
            executed = inside
        return a, executed, invalid

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._episode is None:
            raise RuntimeError("step() before reset()")
        ep = self._episode
        cfg = self.config
        action, executed, invalid = self._check_action(tensordict.get("action"))
        # Planning never raises inside a batch: NaN rows come back infeasible with a reason.
        plan = plan_swing(self.arm, ep.q_init, HitAction.from_tensor(action), self.planner_config)
        plan_start = ep.obs.t_now + cfg.vision.latency
        # The motion only as far as the simulator reads it (the torch backend: the end of
        # the incoming play, ~1.1 s instead of the 1.6 s horizon). Without the motor model,
        # no-safety plans may trip the speed limiter, whose choice of interpolation per row
        # looks at the whole stream: they keep the full horizon, so the cut never changes a
        # motion (the motor model is causal: a cut never changes what comes before it).
        arm_until = self.simulator.arm_until(ep.launch)
        until = arm_until if (plan.safe or self.motor is not None) else cfg.sim.horizon
        motion = track(
            plan,
            plan_start,
            cfg.tracking,
            until=until,
            velocity_limits=self.arm.velocity_limits,
            motor=self.motor,
        )
        run = executed & (plan.feasible | (not cfg.miss_if_infeasible))
        outcome = self.simulator.run(ep.launch, motion, run)
        outcome.mark_not_executed(~run)
        crashed = torch.zeros_like(run)
        if self.crash_check is not None and bool(run.any()):
            rows = run.nonzero().squeeze(-1)
            t_stop = torch.full((rows.numel(),), arm_until, dtype=torch.float64)
            t_crash = torch.full_like(plan_start, math.inf, dtype=torch.float64)
            t_crash[rows] = self.crash_check.first_crash(motion.index(rows), t_stop)
            crashed = torch.isfinite(t_crash)
            outcome.mark_crashed(crashed, t_crash)
        self._exec_stats = _execution_stats(
            plan, plan_start, motion, run, self.arm, self.motor, cfg.tracking, until
        )
        self._crashed = crashed
        self.last_step = StepRecord(ep, action, run, plan, plan_start, motion, outcome)
        return self._step_output(ep, outcome, plan, invalid)

    def _step_output(
        self, ep: Episode, outcome: Outcome, plan: SwingPlan, invalid: torch.Tensor
    ) -> TensorDictBase:
        f32 = torch.float32
        terms = reward_terms(outcome, ep.target, self.config.reward)
        reward = sum(terms.values())
        col = lambda x: x.to(f32).unsqueeze(-1)  # noqa: E731
        hit_time = torch.where(
            outcome.hit, outcome.hit_time - ep.obs.t_now, torch.zeros_like(outcome.hit_time)
        )
        info = TensorDict(
            {
                "hit": outcome.hit.unsqueeze(-1),
                "returned": outcome.returned.unsqueeze(-1),
                "passed_net": outcome.passed_net.unsqueeze(-1),
                "net_hit": outcome.net_hit.unsqueeze(-1),
                "landing_pos": outcome.landing_pos.to(f32),
                "distance": col(outcome.distance(ep.target)),
                "net_height": col(outcome.net_height),
                "hit_time": col(hit_time),
                "sigma": col(plan.sigma.to(self.device)),
                "feasible": plan.feasible.to(self.device).unsqueeze(-1),
                "plan_reason": plan.reason.to(self.device).unsqueeze(-1),
                "invalid_action": invalid.unsqueeze(-1),
                "termination": outcome.termination.unsqueeze(-1),
                "launch_speed": col(ep.launch.speed),
                "crashed": self._crashed.unsqueeze(-1),
                "exec_error": col(self._exec_stats[0]),
                "speed_excess": col(self._exec_stats[1]),
                "accel_excess": col(self._exec_stats[2]),
                **{k: col(v) for k, v in terms.items()},
            },
            batch_size=self.batch_size,
            device=self.device,
        )
        out = self._observation(ep)
        out.set("info", info)
        out.set("reward", col(reward))
        done = torch.ones(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        out.set("done", done)
        out.set("terminated", done.clone())
        return out

    def close(self, *, raise_if_closed: bool = True) -> None:
        sim = getattr(self, "simulator", None)
        if sim is not None:
            sim.close()
        try:
            super().close(raise_if_closed=raise_if_closed)
        except TypeError:  # pragma: no cover - older signature
            super().close()


def _execution_stats(
    plan: SwingPlan,
    plan_start: torch.Tensor,
    motion: ArmMotion,
    run: torch.Tensor,
    arm: Arm,
    motor: Motor | None,
    tracking: TrackingConfig,
    until: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(exec_error, speed_excess, accel_excess)`` ``[N]`` of executed rows (0 elsewhere):
    the largest joint deviation of the executed motion from the plan at the planned hit
    time [rad], and the commanded 200 Hz stream's largest joint speed (at its waypoints) and
    mean acceleration over a waypoint interval over the motors' limits (> 1: beyond them;
    accel 0 without the motor model)."""
    n = plan.batch_size
    dt = torch.float64
    zero = torch.zeros(n, dtype=dt, device=plan_start.device)
    rows = run.nonzero().squeeze(-1)
    if rows.numel() == 0:
        return zero, zero.clone(), zero.clone()
    sub = plan.select(rows)
    t_hit = sub.t_hit.to(dt)
    q_exec, _ = motion.state_of(rows, plan_start[rows].to(dt) + t_hit, velocity=False)
    err = (q_exec - sub.q_hit.to(q_exec)).abs().amax(-1)
    speed, accel = motion.planned_speed, motion.planned_accel
    if speed is None or accel is None:  # the closed-form model: the stream without it
        ref_cfg = replace(tracking, time_constant=0.0, saturate_speed=False)
        ref = track(plan, plan_start, ref_cfg, until=until)
        v = ref.waypoint_vel
        speed = v.abs().amax(1)
        accel = (v[:, 1:] - v[:, :-1]).abs().amax(1) / ref.h
    speed_x = (speed[rows] / arm.velocity_limits.to(speed)).amax(-1)
    if motor is not None:
        accel_x = (accel[rows] / motor.accel.to(accel)).amax(-1)
    else:
        accel_x = torch.zeros_like(err)
    out = (zero.clone(), zero.clone(), zero.clone())
    for o, v in zip(out, (err, speed_x, accel_x), strict=True):
        o[rows] = v.to(o)
    return out


def make_env(
    cfg: EnvConfig | Mapping[str, Any] | None = None,
    batch_size: int = 1,
    device: torch.device | str = "cpu",
    seed: int | None = None,
    arm: Arm | None = None,
) -> TableTennisEnv:
    """A :class:`TableTennisEnv` from a config dict (e.g. Hydra's ``cfg.env``) and an arm."""
    return TableTennisEnv(cfg, batch_size=batch_size, device=device, seed=seed, arm=arm)
