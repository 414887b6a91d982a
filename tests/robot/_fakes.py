"""Fakes of the robot tests: a clock and a driver that records what reaches it."""

from __future__ import annotations

import torch

from robot.supervisor import JointState


class Clock:
    """A settable time source [s]."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class RecordingDriver:
    """An arm driver that records every call; its joints sit exactly at the last command."""

    def __init__(self, clock: Clock, q0: torch.Tensor) -> None:
        self.clock = clock
        self.q = q0.double().clone()
        self.sent: list[tuple[torch.Tensor, torch.Tensor]] = []
        self.calls: list[str] = []
        self.answer = True

    def enable(self) -> None:
        self.calls.append("enable")

    def disable(self) -> None:
        self.calls.append("disable")

    def read_state(self) -> JointState | None:
        if not self.answer:
            return None
        return JointState(self.clock(), tuple(self.q.tolist()), (0.0,) * 6)

    def send_waypoint(self, q: torch.Tensor, qd: torch.Tensor) -> None:
        self.sent.append((q.clone(), qd.clone()))
        self.q = q.clone()

    def emergency_stop(self) -> None:
        self.calls.append("estop")

    def heartbeat(self) -> None:
        self.calls.append("heartbeat")
