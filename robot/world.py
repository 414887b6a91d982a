"""The robot as an episode source: :class:`RobotEnv` plays one real ball per step with the
interface of ``ttrl.envs.TableTennisEnv`` (the simulator's observation, action, reward and
``info``), so the agents, their transforms and the fine-tuning code
(``ttrl.training.finetune``) run on it unchanged; :class:`RobotWorld` is the
``ttrl.training.problem.World`` that builds it.

One episode: wait (holding the rest pose) until vision has ``vision.n_obs`` samples of an
incoming ball, estimate its state (``ttrl.physics.estimate_state``, section II-B-2), let the
agent act, plan the swing (``ttrl.planning.plan_swing``), hold until the plan start (the last
sample + ``vision.latency``), stream it through the supervisor (``robot.control``), judge the
outcome (the hardware's :class:`Referee`) and reward it with the simulator's reward
(``TableTennisEnv._step_output``: ``ttrl.envs.reward``). The stroke is appended to the episode
log before ``step`` returns.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch
from tensordict import TensorDictBase

from robot.control import Controller, StrokeResult
from robot.episode_log import EpisodeLog
from ttrl.envs import TableTennisEnv
from ttrl.envs.env import Episode, StepRecord
from ttrl.envs.launch import Launch
from ttrl.envs.outcome import Outcome, Termination
from ttrl.envs.vision_model import Observation
from ttrl.physics import estimate_state
from ttrl.planning import HitAction, SwingPlan, plan_swing

log = logging.getLogger(__name__)


@dataclass
class Ball:
    """An incoming ball as vision saw it: sample times [s] (robot clock) and positions [m]."""

    times: np.ndarray
    pos: np.ndarray


class Referee(Protocol):
    """The hardware side of an episode: the balls and the outcome of a stroke."""

    def next_ball(self, controller: Controller, n_obs: int) -> Ball | None:
        """Hold the rest pose until ``n_obs`` samples of an incoming ball arrived."""
        ...

    def outcome(self, ball: Ball, stroke: StrokeResult, controller: Controller) -> Outcome:
        """What the stroke did to the ball (hit, landing point, termination)."""
        ...


class RobotEnv(TableTennisEnv):
    """One ball per step on the robot (module docstring).

    Args:
        cfg: the env settings describing this world (vision, reward, target region, planner,
            hit point); its backend only gives the specs.
        controller: the 200 Hz controller (with its supervisor and driver).
        referee: balls and outcomes (vision on the real arm, the simulator on the twin).
        episode_log: every stroke is appended here (None: not logged, e.g. evaluation).
        replay: logged records served instead of new balls, in order (a resumed fine-tune's
            episodes that the log holds beyond its checkpoint).
        evaluation: the target is the centre (V-A-2).
        on_stop: called after a stroke the supervisor stopped (e.g. ask a person to re-arm);
            returns whether to go on.
        seed: the env's generator (targets).
        reset_each_batch: the env is run by the TD3 collector (``ttrl.training.td3.
            make_collector``), which then draws each batch's ball at the batch's start, after
            the previous update round: the ball is awaited after the updates, so none of them
            sits between seeing a ball and striking it. The collector's other resets (at its
            construction, and right after a finished step) get the last episode again
            without waiting for a ball; the next reset replaces it before any action.
    """

    def __init__(
        self,
        cfg: Any,
        controller: Controller,
        referee: Referee,
        episode_log: EpisodeLog | None = None,
        replay: list[dict[str, Any]] | None = None,
        evaluation: bool = False,
        on_stop: Callable[[StrokeResult], bool] | None = None,
        seed: int | None = None,
        reset_each_batch: bool = False,
    ) -> None:
        cfg = dict(cfg)
        if evaluation:
            cfg["target"] = "center"
        super().__init__(cfg, batch_size=1, seed=seed, arm=controller.sup.arm)
        self.controller = controller
        self.referee = referee
        self.episode_log = episode_log
        self.replay = list(replay or [])
        self.on_stop = on_stop
        self._ball: Ball | None = None
        self._replaying: dict[str, Any] | None = None
        self.strokes = 0
        self.stops = 0
        # Wall time [s] from each step's return to the next ball's wait: the learner's work
        # between strokes (TD3 updates, checkpoint), which the rest pose is held through.
        self.between_strokes: list[float] = []
        self._stepped: float | None = None
        self.reset_each_batch = reset_each_batch
        self._last_call: str | None = None

    # ------------------------------------------------------------------ episodes
    def _target(self) -> torch.Tensor:
        cfg = self.config
        if cfg.target == "random":
            u = torch.rand(1, 2, generator=self._gen, dtype=torch.float64)
            (x0, x1), (y0, y1) = cfg.target_region.x, cfg.target_region.y
            return torch.stack([x0 + (x1 - x0) * u[:, 0], y0 + (y1 - y0) * u[:, 1]], -1)
        return torch.tensor([cfg.target_region.center], dtype=torch.float64)

    def sample_episode(self, n: int | None = None) -> Episode:
        last, self._last_call = self._last_call, "reset"
        if self.reset_each_batch and last != "reset":  # a reset the collector overrides
            return self._episode if self._episode is not None else self._placeholder()
        if self._stepped is not None:
            self.between_strokes.append(time.perf_counter() - self._stepped)
            self._stepped = None
        if self.replay:
            rec = self._replaying = self.replay.pop(0)
            o = rec["observation"]
            times = torch.tensor([o["times"]], dtype=torch.float64)
            pos = torch.tensor([o["pos"]], dtype=torch.float64)
            est = torch.tensor([o["ball_state"]], dtype=torch.float64)
            target = torch.tensor([o["target"]], dtype=torch.float64)
            q0 = torch.tensor([o["q_init"]], dtype=torch.float64)
            return _episode(times, pos, est, target, q0)
        self._replaying = None
        cfg = self.config.vision
        while True:
            ball = self.referee.next_ball(self.controller, cfg.n_obs)
            if ball is not None:
                break
        self._ball = ball
        t = torch.tensor(ball.times, dtype=torch.float64).unsqueeze(0)
        pos = torch.tensor(ball.pos, dtype=torch.float64).unsqueeze(0)
        t_rel = t - t[:, :1]
        est_pos, est_vel = estimate_state(t_rel, pos, order=cfg.order)
        state = self.controller.sup.state
        q0 = torch.tensor([state.q], dtype=torch.float64) if state is not None else None
        if q0 is None:
            q0 = self.arm.home.to(torch.float64).unsqueeze(0)
        return _episode(t, pos, torch.cat([est_pos, est_vel], -1), self._target(), q0)

    def _placeholder(self) -> Episode:
        """A finite episode of no real ball (the collector's first reset, never acted on)."""
        n = self.config.vision.n_obs
        t = (torch.arange(n, dtype=torch.float64) / self.config.vision.rate).unsqueeze(0)
        pos = torch.zeros(1, n, 3, dtype=torch.float64)
        target = torch.tensor([self.config.target_region.center], dtype=torch.float64)
        q0 = self.arm.home.to(torch.float64).unsqueeze(0)
        return _episode(t, pos, torch.zeros(1, 6, dtype=torch.float64), target, q0)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._last_call = "step"
        if self._episode is None:
            raise RuntimeError("step() before reset()")
        ep = self._episode
        action, executed, invalid = self._check_action(tensordict.get("action"))
        plan = plan_swing(self.arm, ep.q_init, HitAction.from_tensor(action), self.planner_config)
        if self._replaying is not None:
            return self._replayed(ep, action, plan, invalid)
        stroke: StrokeResult | None = None
        if bool(executed[0]):
            # The plan starts vision.latency after the last sample (what the agent planned for).
            ctl = self.controller
            assert self._ball is not None
            start = float(self._ball.times[-1]) + self.config.vision.latency
            wait = start - ctl.clock.now()
            if wait < -ctl.cfg.period:
                log.warning("decision took %.1f ms beyond the latency", -wait * 1e3)
            ctl.hold(max(wait, 0.0))
            stroke = ctl.run_stroke(plan)
            self.strokes += 1
        assert self._ball is not None
        if stroke is not None and stroke.executed:
            outcome = self.referee.outcome(self._ball, stroke, self.controller)
        else:
            outcome = Outcome.empty(1)
            if stroke is not None and stroke.stopped:
                outcome.termination[0] = int(Termination.CRASH)
        self._exec_stats = tuple(torch.zeros(1, dtype=torch.float64) for _ in range(3))
        self._crashed = torch.zeros(1, dtype=torch.bool)
        self.last_step = StepRecord(ep, action, executed, plan, ep.obs.t_now, None, outcome)  # type: ignore[arg-type]
        out = self._step_output(ep, outcome, plan, invalid)
        if self.episode_log is not None:
            self.episode_log.append(_record(ep, action, plan, stroke, out))
        if stroke is not None and stroke.stopped:
            self.stops += 1
            if self.on_stop is None or not self.on_stop(stroke):
                raise RuntimeError(f"the supervisor stopped the arm: {stroke.stop_reason}")
        self._stepped = time.perf_counter()
        return out

    def _replayed(
        self, ep: Episode, action: torch.Tensor, plan: SwingPlan, invalid: torch.Tensor
    ) -> TensorDictBase:
        """A logged stroke served again (resume): its outcome, not a new stroke."""
        rec = self._replaying
        assert rec is not None
        logged = torch.tensor([rec["action"]], dtype=torch.float64)
        if not torch.allclose(logged, action, rtol=1e-5, atol=1e-6, equal_nan=True):
            raise RuntimeError(
                f"resume: the agent's action for logged episode {rec['index']} differs from the "
                "log's (checkpoint and log do not belong together)"
            )
        o = rec["outcome"]
        outcome = Outcome.empty(1)
        outcome.hit[0] = bool(o["hit"])
        outcome.returned[0] = bool(o["returned"])
        outcome.passed_net[0] = bool(o["passed_net"])
        outcome.net_hit[0] = bool(o["net_hit"])
        outcome.net_height[0] = float(o["net_height"])
        outcome.hit_time[0] = float(o["hit_time"]) + float(ep.obs.t_now[0])
        outcome.landing_pos[0] = torch.tensor(o["landing_pos"], dtype=torch.float64)
        outcome.termination[0] = int(o["termination"])
        self._exec_stats = tuple(torch.zeros(1, dtype=torch.float64) for _ in range(3))
        self._crashed = torch.zeros(1, dtype=torch.bool)
        out = self._step_output(ep, outcome, plan, invalid)
        if not math.isclose(float(out["reward"][0, 0]), float(rec["reward"]), abs_tol=1e-5):
            raise RuntimeError(f"resume: logged episode {rec['index']}'s reward does not match")
        return out


def _episode(
    times: torch.Tensor,
    pos: torch.Tensor,
    state: torch.Tensor,
    target: torch.Tensor,
    q0: torch.Tensor,
) -> Episode:
    """An :class:`Episode` of one observed ball; its "launch" is the estimate at the latest
    sample (the real launch is unknown), times since the first sample."""
    t = times - times[:, :1]
    obs = Observation(times=t, pos=pos, est_pos=state[:, :3], est_vel=state[:, 3:])
    launch = Launch(state[:, :3], state[:, 3:], state[:, :3], torch.zeros(1, dtype=torch.float64))
    return Episode(launch=launch, obs=obs, target=target, q_init=q0)


def _record(
    ep: Episode,
    action: torch.Tensor,
    plan: SwingPlan,
    stroke: StrokeResult | None,
    out: TensorDictBase,
) -> dict[str, Any]:
    info = out["info"]
    scalar = lambda k: info[k][0].reshape(-1).tolist()  # noqa: E731
    return {
        "observation": {
            "times": ep.obs.times[0].tolist(),
            "pos": ep.obs.pos[0].tolist(),
            "ball_state": torch.cat([ep.obs.est_pos, ep.obs.est_vel], -1)[0].tolist(),
            "target": ep.target[0].tolist(),
            "q_init": ep.q_init[0].tolist(),
        },
        "action": action[0].tolist(),
        "plan": {
            "feasible": bool(plan.feasible[0]),
            "reason": plan.reason_names()[0],
            "sigma": float(plan.sigma[0]),
            "duration": float(plan.duration[0]),
        },
        "outcome": {
            "hit": bool(info["hit"][0, 0]),
            "returned": bool(info["returned"][0, 0]),
            "passed_net": bool(info["passed_net"][0, 0]),
            "net_hit": bool(info["net_hit"][0, 0]),
            "net_height": float(info["net_height"][0, 0]),
            "hit_time": float(info["hit_time"][0, 0]),
            "landing_pos": scalar("landing_pos"),
            "distance": float(info["distance"][0, 0]),
            "termination": int(info["termination"][0, 0]),
            "executed": bool(stroke.executed) if stroke is not None else False,
            "stopped": stroke.stop_reason if stroke is not None and stroke.stopped else "",
            "refused": "" if stroke is None or stroke.check.ok else stroke.check.reason.name,
        },
        "reward": float(out["reward"][0, 0]),
    }
