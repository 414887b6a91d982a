"""The real-clock control loop held through the learner's work between strokes.

The controller (``robot.control.Controller``, 200 Hz, ``background_hold``: the thread that
holds the rest pose between calls) drives the loopback motor bus (``robot.drivers.loopback``,
the motors' watchdog included) on the wall clock for ``--seconds``, in three modes in turn:
the main thread idle (the baseline); the main thread doing what a fine-tune does between
strokes once per 1.5 s stroke cycle; and the same back to back (the worst case). The work:
one TD3 step of the hybrid agent's sizes (256 x 256 actor and twin critics, batch 256) and a
checkpoint of the networks, their optimisers and a 20,000-transition buffer (``torch.save``).
Prints the loop's lateness (jitter) p50 / p99 / max, overruns, the longest gap between two
heartbeats the motors got, and the stops (a motor watchdog trip shows here).

    python benchmarks/bench_robot_loop.py [--seconds 6] [--repeats 2]
"""

from __future__ import annotations

import argparse
import io
import sys
import time

import numpy as np
import torch

from robot.config import ControllerConfig, DriverConfig, SupervisorConfig
from robot.control import Controller, RealClock
from robot.drivers import protocol as wire
from robot.drivers.loopback import LoopbackBus
from robot.drivers.serial_arm import SerialArmDriver
from robot.supervisor import SafetySupervisor
from ttrl.kinematics import Arm


class _BusClock(RealClock):
    """The wall clock; the simulated motors catch up after each sleep."""

    def __init__(self) -> None:
        self.bus: LoopbackBus | None = None

    def sleep_until(self, t: float) -> None:
        super().sleep_until(t)
        if self.bus is not None:
            self.bus.advance(self.now())


def _learner() -> tuple:
    """One TD3 step's networks and a fine-tune checkpoint's content."""

    def mlp(i: int, o: int) -> torch.nn.Module:
        return torch.nn.Sequential(torch.nn.Linear(i, 256), torch.nn.ReLU(),
                                   torch.nn.Linear(256, 256), torch.nn.ReLU(),
                                   torch.nn.Linear(256, o))  # fmt: skip

    actor, critics = mlp(7, 10), [mlp(17, 1), mlp(17, 1)]
    opt_a = torch.optim.Adam(actor.parameters())
    opt_c = torch.optim.Adam([p for c in critics for p in c.parameters()])
    buffer = torch.randn(20_000, 7 + 10 + 1 + 7 + 1)
    return actor, critics, opt_a, opt_c, buffer


def _between_strokes(learner: tuple) -> None:
    actor, critics, opt_a, opt_c, buffer = learner
    b = buffer[torch.randint(0, len(buffer), (256,))]
    obs, act, rew = b[:, :7], b[:, 7:17], b[:, 17:18]
    q = [c(torch.cat([obs, act], -1)) for c in critics]
    loss_c = sum(((x - rew) ** 2).mean() for x in q)
    opt_c.zero_grad()
    loss_c.backward()
    opt_c.step()
    loss_a = -critics[0](torch.cat([obs, actor(obs)], -1)).mean()
    opt_a.zero_grad()
    loss_a.backward()
    opt_a.step()
    state = {"actor": actor.state_dict(), "critics": [c.state_dict() for c in critics],
             "opt": [opt_a.state_dict(), opt_c.state_dict()], "replay": buffer}  # fmt: skip
    torch.save(state, io.BytesIO())


def _run(seconds: float, every: float | None) -> dict[str, float]:
    """``every``: seconds between learner rounds (0: back to back; None: no learner)."""
    arm = Arm.default()
    clock = _BusClock()
    cfg = DriverConfig(kind="loopback")
    bus = LoopbackBus(arm, cfg, clock.now)
    clock.bus = bus
    sup = SafetySupervisor(arm, SupervisorConfig(), SerialArmDriver(bus, cfg, clock.now),
                           clock.now)  # fmt: skip
    ctl = Controller(ControllerConfig(), sup, clock, background_hold=True)
    learner = _learner()
    _between_strokes(learner)  # warm (the first round allocates)
    assert ctl.start()
    t_end = time.perf_counter() + seconds
    rounds = 0
    next_round = time.perf_counter()
    while time.perf_counter() < t_end:
        if every is not None and time.perf_counter() >= next_round:
            _between_strokes(learner)
            rounds += 1
            next_round += every
        else:
            time.sleep(0.001)
    ctl.stop()
    ctl.close()
    late = np.abs(np.asarray(ctl.timing.lateness)) * 1e3
    beats = np.array([t for t, k in bus.received if k == wire.FrameType.HEARTBEAT])
    beats = np.concatenate([[bus.received[0][0]], beats])  # from the ENABLE
    return {
        "periods": len(late), "overruns": ctl.timing.overruns,
        "late_ms_p50": float(np.percentile(late, 50)),
        "late_ms_p99": float(np.percentile(late, 99)), "late_ms_max": float(late.max()),
        "beat_gap_ms_max": float(np.diff(beats).max() * 1e3),
        "stops": sum(e.latched for e in sup.events),
        "watchdog_trips": int(bus.watchdog_tripped is not None),
        "learner_rounds_per_s": rounds / seconds,
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(1)
    sys.setswitchinterval(0.001)  # as robot.session does for the real arm
    modes = {"idle main thread": None, "one learner round per 1.5 s stroke cycle": 1.5,
             "learner rounds back to back": 0.0}  # fmt: skip
    for r in range(args.repeats):
        for name, every in modes.items():
            out = _run(args.seconds, every)
            print(
                f"run {r} {name}: "
                + ", ".join(
                    f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in out.items()
                )
            )


if __name__ == "__main__":
    main()
