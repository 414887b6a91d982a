"""The digital twin: the exact ``robot/`` code path (supervisor, 200 Hz controller, serial
driver and wire format, episode env, log, fine-tuning) on a simulated world, faster than real
time, with injectable faults.

- Motors: :class:`robot.drivers.loopback.LoopbackBus` (the simulator's motor model) behind the
  real :class:`robot.drivers.serial_arm.SerialArmDriver`.
- Ball and cameras: launches of the simulator (``ttrl.envs.launch``) and their flight in the
  PyBullet world (``ttrl.envs.pybullet_sim``). ``twin.vision: render`` (``twin.yaml``): the
  two cameras of ``env.stereo`` render each frame of the ball over its exposure
  (``ttrl.vision.FrameRenderer``, as ``env.observation: vision`` does) at ``vision.rate``,
  camera b at a phase drawn per ball, and the frames go through
  :class:`robot.vision.StereoSampler`, the real cameras' path (detect, pair, triangulate);
  ``noise``: the true positions seen with the vision noise model
  (``ttrl.envs.vision_model.observe``). Either way a sample is delivered the camera
  pipeline's delay after its frame. During a stroke the frames show the ball's flight
  without the racket (the outcome comes from the simulator; the samples feed the
  stale-vision check).
- Outcome: the executed joint motion (the bus's motor states at every motor step) replayed in
  the PyBullet world (``PyBulletSimulator.run``: eq. 2 at the racket), so the reward is the
  simulator's for what the arm really did.
- Time: :class:`TwinClock` advances the simulated world instead of sleeping.
- Faults (:meth:`Twin.inject`): camera dropout, latency spike, motor not answering, joint that
  lags or sticks, corrupted serial frame, e-stop, a control loop that freezes (the host hangs
  for ``delay`` seconds: nothing is sent, the motors' watchdog must stop the arm), each at a
  time after a stroke's start.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from robot.config import HardwareConfig
from robot.control import Controller, StrokeResult
from robot.drivers.loopback import LoopbackBus
from robot.drivers.serial_arm import SerialArmDriver
from robot.episode_log import EpisodeLog
from robot.supervisor import SafetySupervisor
from robot.vision import StereoSampler
from robot.world import Ball, RobotEnv
from ttrl.envs.config import EnvConfig
from ttrl.envs.env import make_simulator
from ttrl.envs.launch import Launch, sample_launch
from ttrl.envs.outcome import Outcome
from ttrl.envs.tracking import ArmMotion
from ttrl.envs.vision_model import observe
from ttrl.kinematics import Arm
from ttrl.vision import StereoPipeline

# Camera pipeline from mid-exposure to a 3D sample (IV-A): half the 6.5 ms exposure + 12 ms
# grab + 3.5 ms detection.
PIPELINE_DELAY = 0.5 * 0.0065 + 0.012 + 0.0035
# Simulated time between one ball's end and the next launch [s].
BALL_GAP = 0.3

FAULTS = (
    "camera_dropout",
    "latency_spike",
    "motor_mute",
    "joint_stick",
    "joint_lag",
    "corrupt_frame",
    "estop",
    "loop_freeze",
)


class TwinClock:
    """Simulated time [s]: ``sleep_until`` advances the world (hooks) instead of sleeping."""

    def __init__(self) -> None:
        self.t = 0.0
        self.hooks: list[Callable[[float], None]] = []

    def now(self) -> float:
        return self.t

    def __call__(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        if t > self.t:
            for hook in self.hooks:
                hook(t)  # may move the clock further (a frozen host wakes late)
            self.t = max(t, self.t)


@dataclass
class Fault:
    """A fault ``kind`` (:data:`FAULTS`) at ``at`` seconds after the next stroke's start."""

    kind: str
    at: float
    joint: int = 0
    factor: float = 0.2
    delay: float = 0.08
    fired_at: float | None = None


@dataclass
class _CurrentBall:
    launch: Launch
    t0: float  # twin time of the launch
    times: np.ndarray  # [K] twin times of the frames (rendered: of both cameras, in order)
    pos: np.ndarray  # [K, 3] observed positions (rendered: [K, S, 3] over the exposure)
    camera: np.ndarray | None = None  # [K] rendered: which camera took frame k
    served: int = 0  # frames handed out by poll()
    extra_delay: list[tuple[float, float, float]] = field(default_factory=list)


class RenderedCameras:
    """The twin's two cameras (``twin.vision: render``): the rig of ``env.stereo``
    (``ttrl.vision.StereoPipeline``'s true cameras and renderers, triangulated with its
    calibrated ones) feeding a :class:`robot.vision.StereoSampler`."""

    def __init__(self, cfg: EnvConfig) -> None:
        self.rig = StereoPipeline(cfg.stereo, cfg.ball_model())
        st = cfg.stereo
        self.sampler = StereoSampler(self.rig.cameras, st.detector, st.max_gap,
                                     st.max_reprojection)  # fmt: skip
        for i, r in enumerate(self.rig.renderers):
            self.sampler.set_background(i, r.render(None))
        self.render_wall: list[float] = []
        self.sample_age: list[float] = []  # twin time from a frame to its sample's arrival

    def timing(self) -> dict[str, float]:
        """Wall time per frame [ms] of rendering and of detection, per poll of the pairing
        and triangulation, and the samples' age at arrival (twin time: the camera pipeline's
        delay plus the wait for the other camera's frame) (p50, p99, max); the frame count."""
        out: dict[str, float] = {"frames": len(self.render_wall)}
        series = {"render": self.render_wall, "detect": self.sampler.detect_wall,
                  "pair": self.sampler.pair_wall, "sample_age": self.sample_age}  # fmt: skip
        for name, xs in series.items():
            if xs:
                a = np.asarray(xs) * 1e3
                out |= {f"{name}_ms_p50": float(np.percentile(a, 50)),
                        f"{name}_ms_p99": float(np.percentile(a, 99)),
                        f"{name}_ms_max": float(a.max())}  # fmt: skip
        return out

    def frame(self, i: int, t: float, path: np.ndarray) -> None:
        """Render camera ``i``'s frame of time ``t`` [s] with the ball along ``path [S, 3]``
        and hand it to the sampler."""
        import time

        start = time.perf_counter()
        image = self.rig.renderers[i].render(path)
        self.render_wall.append(time.perf_counter() - start)
        self.sampler.add_frame(i, t, image)


class Twin:
    """The twin: its clock, bus, driver, supervisor, controller, referee and env.

    Args:
        env_cfg: the simulated world (``conf/env/*.yaml``; the PyBullet backend is used).
        hardware: supervisor and controller settings (``conf/robot/hardware/twin.yaml``).
        arm: the robot.
        seed: launches, noise.
        stop_log: the supervisor's stop log file.
    """

    def __init__(
        self,
        env_cfg: Mapping[str, Any] | None = None,
        hardware: HardwareConfig | None = None,
        arm: Arm | None = None,
        seed: int = 0,
        stop_log: str | Path | None = None,
        ball_index: int = 0,
    ) -> None:
        self.arm = Arm.default() if arm is None else arm
        self.hw = hardware if hardware is not None else HardwareConfig(name="twin")
        env = copy.deepcopy(dict(env_cfg or {}))
        env["backend"] = "pybullet"
        self.env_cfg = env
        self.cfg = EnvConfig.from_mapping(env)
        self.model = self.cfg.ball_model()
        self.sim = make_simulator(self.cfg, self.arm, self.model)
        self.seed = int(seed)
        self.gen = torch.Generator().manual_seed(self.seed)
        # Ball k's launch and noise come from (seed, k): a resumed run (ball_index = the
        # strokes already logged) continues the same sequence of balls.
        self.ball_index = int(ball_index)
        self.clock = TwinClock()
        # The motor model at the 200 Hz command rate (1.4e-5 rad from its 400 Hz default,
        # ttrl/envs/config.py), half the twin's cost per period.
        actuator = dataclasses.replace(self.cfg.actuator, rate=self.hw.controller.rate)
        self.bus = LoopbackBus(
            self.arm,
            self.hw.driver,
            self.clock,
            actuator=actuator,
            time_constant=self.cfg.tracking.time_constant,
        )
        self.driver = SerialArmDriver(self.bus, self.hw.driver, self.clock)
        self.supervisor = SafetySupervisor(
            self.arm,
            self.hw.supervisor,
            self.driver,
            self.clock,
            stop_log=stop_log,
            dry_run=self.hw.controller.dry_run,
        )
        self.controller = Controller(self.hw.controller, self.supervisor, self.clock, balls=self)
        self.cameras = RenderedCameras(self.cfg) if self.hw.twin.vision == "render" else None
        self.faults: list[Fault] = []
        self.ball: _CurrentBall | None = None
        self.trace: list[tuple[float, np.ndarray, np.ndarray]] = []
        self._stroke_t0: float | None = None
        self._camera_dead = False
        self._frozen_until: float | None = None
        self._pending: list[tuple[float, np.ndarray]] = []  # samples since next_ball looked
        self.clock.hooks.append(self._advance)

    # ------------------------------------------------------------------ world
    def _advance(self, t: float) -> None:
        sup = self.supervisor
        if sup.in_stroke and self._stroke_t0 is None:
            self._stroke_t0 = self.clock.t
        for f in self.faults:
            if f.fired_at is None and self._stroke_t0 is not None and t >= self._stroke_t0 + f.at:
                self._fire(f, t)
        if self._frozen_until is not None:  # the host hangs: the world goes on without it
            t, self._frozen_until = max(t, self._frozen_until), None
            self.clock.t = t
        dt = self.bus.motor.dt
        while self.bus._t + dt <= t + 1e-12:
            self.bus.advance(self.bus._t + dt)
            self.trace.append((self.bus._t, self.bus.q.numpy().copy(), self.bus.v.numpy().copy()))
        self._render(t)

    def _fire(self, f: Fault, t: float) -> None:
        f.fired_at = t
        faults = self.bus.faults
        if f.kind == "camera_dropout":
            self._camera_dead = True
        elif f.kind == "latency_spike" and self.ball is not None:
            self.ball.extra_delay.append((t, t + f.delay, f.delay))
        elif f.kind == "motor_mute":
            faults.mute = True
        elif f.kind == "joint_stick":
            faults.stuck.add(f.joint)
        elif f.kind == "joint_lag":
            faults.slow[f.joint] = f.factor
        elif f.kind == "corrupt_frame":
            faults.corrupt_next += 1
        elif f.kind == "estop":
            self.supervisor.request_estop("e-stop button")
        elif f.kind == "loop_freeze":
            self._frozen_until = t + f.delay
        else:
            raise ValueError(f"fault: expected one of {FAULTS}, got {f.kind!r}")

    def inject(self, kind: str, at: float, **kw: Any) -> Fault:
        """Schedule a fault ``at`` seconds after the next stroke starts."""
        if kind not in FAULTS:
            raise ValueError(f"fault: expected one of {FAULTS}, got {kind!r}")
        fault = Fault(kind, at, **kw)
        self.faults.append(fault)
        self._stroke_t0 = None
        return fault

    def clear_faults(self) -> None:
        """Repair everything (the bus, the camera); the supervisor stays latched."""
        self.faults.clear()
        self.bus.faults = type(self.bus.faults)()
        self._camera_dead = False
        self._stroke_t0 = None

    # ------------------------------------------------------------------ vision
    def _ready(self, now: float) -> list[int]:
        """Indices of the current ball's frames not served yet whose camera pipeline
        finished by ``now`` (marked served)."""
        b = self.ball
        assert b is not None
        out = []
        while b.served < len(b.times):
            ready = float(b.times[b.served]) + PIPELINE_DELAY
            for start, end, delay in b.extra_delay:
                if start <= ready < end:
                    ready = max(ready, end) if delay > 0 else ready
            if ready > now:
                break
            out.append(b.served)
            b.served += 1
        return out

    def _render(self, now: float) -> None:
        """The rendered cameras' work up to ``now``, as their threads do it beside the control
        loop: each frame whose pipeline finished is rendered and detected (a dead camera's
        frames are lost)."""
        b = self.ball
        if self.cameras is None or b is None:
            return
        for k in self._ready(now):
            if not self._camera_dead:
                assert b.camera is not None
                self.cameras.frame(int(b.camera[k]), float(b.times[k]), b.pos[k])

    def poll(self, now: float) -> list[tuple[float, np.ndarray]]:
        """Samples of the current ball whose pipeline finished by ``now``."""
        b = self.ball
        if b is None or self._camera_dead:
            return []
        if self.cameras is not None:
            out = self.cameras.sampler.poll()
            self.cameras.sample_age += [now - t for t, _ in out]
        else:
            out = [(float(b.times[k]), b.pos[k]) for k in self._ready(now)]
        self._pending += out
        return out

    def _launch(self) -> None:
        cfg = self.cfg
        self.gen.manual_seed(self.seed * 1_000_003 + self.ball_index)
        self.ball_index += 1
        launch = sample_launch(1, cfg.launch, self.model, self.gen)
        t0 = self.clock.t + BALL_GAP
        lo, hi = cfg.vision.first_frame
        first = lo + (hi - lo) * float(torch.rand(1, generator=self.gen, dtype=torch.float64))
        period = 1.0 / cfg.vision.rate
        rel = first + period * torch.arange(int(cfg.sim.horizon / period), dtype=torch.float64)
        u = torch.rand(rel.shape[0], generator=self.gen, dtype=torch.float64)
        keep = u >= cfg.vision.dropout
        rel = rel[keep]
        if self.cameras is not None:
            self.ball = self._rendered_ball(launch, t0, first, period)
        else:
            true = self.sim.observe(launch, rel.unsqueeze(0))
            seen = observe(true, rel.unsqueeze(0), cfg.vision, self.gen)
            self.ball = _CurrentBall(launch, t0, (t0 + rel).numpy(), seen.pos[0].numpy())
        self.trace.clear()

    def _rendered_ball(self, launch: Launch, t0: float, first: float, period: float):
        """Both cameras' frames of one ball (camera b at a phase from ``stereo.phase``, as
        ``env.observation: vision`` draws it) with the true ball over each exposure."""
        assert self.cameras is not None
        rig, st = self.cameras.rig, self.cfg.stereo
        u = float(torch.rand(1, generator=self.gen, dtype=torch.float64))
        phase = st.phase[0] + (st.phase[1] - st.phase[0]) * u
        rig.reseed(int(torch.randint(0, 2**31 - 1, (1,), generator=self.gen)))
        k = int(self.cfg.sim.horizon / period)
        t_a = first + period * np.arange(k)
        t_b = np.maximum(first + phase - period + period * np.arange(k + 1), 1e-4)
        t = np.concatenate([t_a, t_b])
        cam = np.concatenate([np.zeros(k, dtype=int), np.ones(k + 1, dtype=int)])
        order = np.argsort(t + PIPELINE_DELAY, kind="stable")
        t, cam = t[order], cam[order]
        e = rig.exposure_times(t)  # [F, S]
        flat = e.reshape(-1)
        idx = np.argsort(flat, kind="stable")
        true_sorted = self.sim.observe(launch, torch.as_tensor(flat[idx]).unsqueeze(0))[0]
        true = np.empty((flat.size, 3))
        true[idx] = true_sorted.numpy()
        return _CurrentBall(launch, t0, t0 + t, true.reshape(e.shape + (3,)), cam)

    # ------------------------------------------------------------------ referee
    def next_ball(self, controller: Controller, n_obs: int) -> Ball | None:
        self._launch()
        b = self.ball
        assert b is not None
        got: list[tuple[float, np.ndarray]] = []
        self._pending = []
        deadline = b.t0 + self.cfg.sim.horizon
        while len(got) < n_obs and self.clock.t < deadline:
            controller.hold(controller.cfg.period)
            got += [s for s in self._pending]
            self._pending = []
        if len(got) < n_obs:
            return None
        got = got[:n_obs]
        return Ball(np.array([t for t, _ in got]), np.stack([p for _, p in got]))

    def outcome(self, ball: Ball, stroke: StrokeResult, controller: Controller) -> Outcome:
        b = self.ball
        assert b is not None
        t0 = b.t0
        tr = [(t, q, v) for t, q, v in self.trace if t >= stroke.t_start - 1e-9]
        if len(tr) < 2:
            return Outcome.empty(1)
        t = np.array([x[0] for x in tr])
        q = torch.tensor(np.stack([x[1] for x in tr]), dtype=torch.float64)
        v = torch.tensor(np.stack([x[2] for x in tr]), dtype=torch.float64)
        rest = q[-1]
        rest_rec = torch.cat([rest, torch.zeros(6, dtype=torch.float64)]).expand(2, 12)
        table = torch.cat([torch.cat([q, v], -1), rest_rec])
        moving = ((q - rest).abs() > 1e-9).any(-1) | (v.abs() > 1e-9).any(-1)
        last = int(moving.nonzero().max()) if bool(moving.any()) else 0
        h = float(t[1] - t[0])
        motion = ArmMotion(
            start=torch.tensor([t[0] - t0], dtype=torch.float64),
            h=h,
            table=table.unsqueeze(0).contiguous(),
            lag=table.new_empty(1, 0, 6),
            linear=torch.zeros(1, dtype=torch.bool),
            tau=0.0,
            q_rest=rest.unsqueeze(0),
            end=torch.tensor([t[last] - t0 + h], dtype=torch.float64),
            max_speed=v.abs().amax(0).unsqueeze(0),
            max_accel=((v[1:] - v[:-1]).abs().amax(0) / h).unsqueeze(0),
        )
        out = self.sim.run(b.launch, motion, torch.ones(1, dtype=torch.bool))
        # Times since the first sample, as the episode's observation counts them.
        out.hit_time[0] = torch.where(out.hit[0], out.hit_time[0] - (ball.times[0] - t0), 0.0)
        return out

    # ------------------------------------------------------------------ envs
    def env(
        self,
        episode_log: EpisodeLog | None = None,
        evaluation: bool = False,
        replay: list[dict[str, Any]] | None = None,
        auto_rearm: bool = True,
        seed: int = 0,
    ) -> RobotEnv:
        """A :class:`RobotEnv` on the twin (``auto_rearm``: a simulated person re-arms after a
        stop once the faults are cleared)."""

        def rearm(stroke: StrokeResult) -> bool:
            if not auto_rearm:
                return False
            self.clear_faults()
            self.controller.hold(0.05)
            return self.controller.rearm("twin operator")

        cfg = dict(self.env_cfg)
        cfg["backend"] = "torch"  # RobotEnv's own simulator only gives the specs
        return RobotEnv(cfg, self.controller, self, episode_log, replay, evaluation, rearm, seed)

    def close(self) -> None:
        self.sim.close()
