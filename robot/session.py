"""From configs to a running robot (or its twin): what ``robot.play`` and ``robot.finetune``
build, and :class:`RobotWorld`, the ``ttrl.training.problem.World`` of the fine-tuning code."""

from __future__ import annotations

import logging
import queue
import signal
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robot.config import HardwareConfig
from robot.control import Controller, RealClock, StrokeResult
from robot.episode_log import EpisodeLog
from robot.supervisor import SafetySupervisor
from robot.world import RobotEnv
from ttrl.kinematics import Arm

log = logging.getLogger(__name__)


@dataclass
class Hardware:
    """A controller with its supervisor, the referee (balls, outcomes) and a closer."""

    controller: Controller
    supervisor: SafetySupervisor
    referee: Any
    twin: Any = None
    started: float = field(default_factory=time.monotonic)  # wall time it was built [s]

    def close(self) -> None:
        self.controller.stop()
        self.controller.close()
        if self.twin is not None:
            self.twin.close()


def make_hardware(
    hw: HardwareConfig,
    env_cfg: Mapping[str, Any],
    arm: Arm,
    seed: int,
    stop_log: Path,
    ball_index: int = 0,
) -> Hardware:
    """The twin (``driver.kind = twin``) or the real arm (``serial``: the motors on
    pyserial, the cameras through ``robot.vision``)."""
    if hw.driver.kind == "twin":
        from robot.twin import Twin

        twin = Twin(env_cfg, hw, arm, seed=seed, stop_log=stop_log, ball_index=ball_index)
        return Hardware(twin.controller, twin.supervisor, twin, twin)
    if hw.driver.kind == "loopback":
        raise ValueError("driver.kind=loopback is the tests' bus; use twin or serial")
    from robot.drivers.serial_arm import SerialArmDriver, open_port
    from robot.vision import VisionReferee

    clock = RealClock()
    driver = SerialArmDriver(open_port(hw.driver), hw.driver, clock.now)
    sup = SafetySupervisor(
        arm, hw.supervisor, driver, clock.now, stop_log=stop_log, dry_run=hw.controller.dry_run
    )
    referee = VisionReferee(hw.cameras, env_cfg, clock)
    # The rest pose is held from a thread between the controller's calls (decisions, TD3
    # updates, checkpoints); a 1 ms GIL switch interval lets it in on time.
    sys.setswitchinterval(0.001)
    ctl = Controller(hw.controller, sup, clock, balls=referee, background_hold=True)
    return Hardware(ctl, sup, referee)


# Terminal lines while a re-arm prompt waits go to it; any other line is the e-stop.
_PROMPT = threading.Event()
_ANSWERS: queue.Queue[str] = queue.Queue()
_KEYS: list[threading.Thread] = []


def install_estop(sup: SafetySupervisor) -> None:
    """The software e-stop: SIGUSR1 (``kill -USR1 <pid>``) or Enter on the terminal."""
    if hasattr(signal, "SIGUSR1"):
        signal.signal(signal.SIGUSR1, lambda *_: sup.request_estop("SIGUSR1"))
    if sys.stdin is not None and sys.stdin.isatty():

        def keys() -> None:
            for line in sys.stdin:
                if _PROMPT.is_set():
                    _ANSWERS.put(line.strip())
                else:
                    sup.request_estop("keyboard")

        _KEYS.append(threading.Thread(target=keys, daemon=True, name="estop-keys"))
        _KEYS[-1].start()


def _ask(prompt: str) -> str:
    print(prompt, flush=True)
    if not _KEYS:
        return input().strip()
    _PROMPT.set()
    try:
        return _ANSWERS.get()
    finally:
        _PROMPT.clear()


def ask_rearm(hw: Hardware, auto: bool) -> Any:
    """What to do after a stop: the twin's simulated person re-arms (``auto``), a real one
    is asked (the stop's reason shown) and must type ``rearm``."""

    def on_stop(stroke: StrokeResult) -> bool:
        if hw.twin is not None and auto:
            hw.twin.clear_faults()
            hw.controller.hold(0.05)
            return hw.controller.rearm("twin operator")
        answer = _ask(
            f"\nSTOPPED: {stroke.stop_reason}. Check the arm, then type 'rearm' (else quit):"
        )
        if answer != "rearm":
            return False
        return hw.controller.rearm("operator at the terminal")

    return on_stop


class RobotWorld:
    """``world(batch_size, seed, evaluation)`` -> a :class:`RobotEnv` on ``hardware``
    (``ttrl.training.problem.World``): training strokes go to ``episode_log`` (the first ones
    served from ``replay`` on a resume), evaluation strokes to ``eval_log``."""

    def __init__(
        self,
        hardware: Hardware,
        env_cfg: Mapping[str, Any],
        episode_log: EpisodeLog,
        eval_log: EpisodeLog | None = None,
        replay: list[dict[str, Any]] | None = None,
        auto_rearm: bool = False,
    ) -> None:
        self.hw = hardware
        self.env_cfg = dict(env_cfg)
        self.episode_log = episode_log
        self.eval_log = eval_log
        self.replay = replay
        self.on_stop = ask_rearm(hardware, auto_rearm)
        self.envs: list[RobotEnv] = []

    def __call__(self, batch_size: int, seed: int, evaluation: bool = False) -> RobotEnv:
        if batch_size != 1:
            raise ValueError(f"the robot plays one ball at a time: batch_size 1, got {batch_size}")
        cfg = dict(self.env_cfg)
        cfg["backend"] = "torch"  # the env's own simulator only gives the specs
        env = RobotEnv(
            cfg,
            self.hw.controller,
            self.hw.referee,
            self.eval_log if evaluation else self.episode_log,
            None if evaluation else self.replay,
            evaluation,
            self.on_stop,
            seed,
            reset_each_batch=not evaluation,  # the fine-tune's collector drives it
        )
        if not evaluation:
            self.replay = None  # served once
        self.envs.append(env)
        return env
