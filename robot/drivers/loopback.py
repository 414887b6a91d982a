"""A simulated motor bus: the motors' side of :mod:`robot.drivers.protocol`, behind the same
``write`` / ``read`` / ``in_waiting`` as a pyserial port.

The joints follow the interpolation mode's target (the last waypoint, extrapolated with its
velocity feed-forward) through the simulator's motor model (``ttrl.envs.actuator.Motor``:
first-order lag, speed and acceleration limits, braking onto the position limits), so the
tests and the twin exercise the real driver, frames and checksums included; the motors'
watchdog is the one the protocol describes (only HEARTBEAT frames with a new counter feed it).
Faults are
injected on the bus itself (:class:`BusFaults`). Every frame received is recorded
(:attr:`LoopbackBus.received`), which is how the dry-run test proves no motion command left
the host.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from robot.config import DriverConfig
from robot.drivers import protocol as wire
from ttrl.envs.actuator import Motor
from ttrl.envs.config import ActuatorConfig
from ttrl.kinematics import Arm


@dataclass
class BusFaults:
    """Faults of the simulated motors (set them at any time).

    Attributes:
        mute: the motors stop answering (no STATE replies).
        corrupt_next: corrupt this many of the next replies (one flipped payload byte).
        stuck: joints (0-based) that no longer move (a seized joint).
        slow: per joint speed factor in (0, 1] (a joint that lags: a weak motor).
    """

    mute: bool = False
    corrupt_next: int = 0
    stuck: set[int] = field(default_factory=set)
    slow: dict[int, float] = field(default_factory=dict)


class LoopbackBus:
    """The motors of ``arm`` on a simulated bus.

    Args:
        arm: the robot (limits, home pose).
        cfg: the wire scales (as the host's driver uses).
        clock: the time source [s]; the joints move in :meth:`advance`.
        q0: ``[6]`` starting joint angles (default ``arm.home``) [rad].
        actuator: the motor model's settings (the simulator's defaults).
        time_constant: the joints' first-order lag [s] (the simulator's 5 ms).
    """

    immediate = True  # replies are ready as soon as the request is written

    def __init__(
        self,
        arm: Arm,
        cfg: DriverConfig,
        clock: Callable[[], float],
        q0: torch.Tensor | None = None,
        actuator: ActuatorConfig | None = None,
        time_constant: float = 0.005,
    ) -> None:
        self.arm = arm
        self.cfg = cfg
        self.clock = clock
        self.motor = Motor.from_config(arm, actuator or ActuatorConfig(), time_constant)
        self.q = (arm.home if q0 is None else q0).to(torch.float64).clone()
        self.v = torch.zeros(6, dtype=torch.float64)
        self.enabled = False
        self.estopped = False
        self.watchdog = 0.0
        self.status = 0
        self._target: tuple[float, torch.Tensor, torch.Tensor] | None = None
        self._last_beat = clock()  # the last HEARTBEAT with a new counter (the watchdog)
        self._beat: int | None = None
        self.watchdog_tripped: float | None = None  # motor time the watchdog braked at
        self._t = clock()
        self._parser = wire.FrameParser()
        self._out = bytearray()
        self.faults = BusFaults()
        self.received: list[tuple[float, wire.FrameType]] = []
        self.waypoints: list[tuple[float, list[float], list[float]]] = []  # as decoded
        self.bad_frames = 0

    # ------------------------------------------------------------------ port API
    @property
    def in_waiting(self) -> int:
        return len(self._out)

    def write(self, data: bytes) -> int:
        try:
            frames = self._parser.feed(bytes(data))
        except wire.FrameError:
            self.bad_frames += 1
            self._reply(wire.FrameType.NACK, b"\x01")
            return len(data)
        for f in frames:
            self._handle(f)
        return len(data)

    def read(self, size: int = 1) -> bytes:
        out = bytes(self._out[:size])
        del self._out[:size]
        return out

    def reset_input_buffer(self) -> None:
        self._out.clear()

    def close(self) -> None:
        pass

    # ------------------------------------------------------------------ motors
    def motion_commands(self) -> list[tuple[float, wire.FrameType]]:
        """The received frames that make a joint move (ENABLE, WAYPOINT)."""
        return [r for r in self.received if r[1] in wire.MOTION]

    def _reply(self, kind: wire.FrameType, payload: bytes) -> None:
        if self.faults.mute:
            return
        frame = bytearray(wire.encode(kind, payload))
        if self.faults.corrupt_next > 0:
            self.faults.corrupt_next -= 1
            frame[6] ^= 0x5A  # a payload byte: the checksum no longer matches
        self._out += frame

    def _handle(self, f: wire.Frame) -> None:
        now = self.clock()
        self.received.append((now, f.type))
        T = wire.FrameType
        if f.type == T.HEARTBEAT:
            try:
                beat = wire.parse_heartbeat(f.payload)
            except wire.FrameError:
                self._reply(T.NACK, b"\x02")
                return
            if beat != self._beat:  # a repeated counter does not feed the watchdog
                self._beat, self._last_beat = beat, now
        elif f.type == T.ENABLE:
            (ms,) = struct.unpack("<H", f.payload)
            self.watchdog = ms / 1000.0
            self.enabled, self.estopped, self.status = True, False, 0
            self._last_beat, self.watchdog_tripped = now, None
            self._target = (now, self.q.clone(), torch.zeros(6, dtype=torch.float64))
        elif f.type == T.DISABLE:
            self.enabled = False
        elif f.type == T.ESTOP:
            self.enabled, self.estopped = False, True
            self.status |= wire.Status.ESTOPPED
        elif f.type == T.WAYPOINT and self.enabled:
            q, qd = wire.parse_waypoint(f.payload, self.cfg.position_scale, self.cfg.velocity_scale)
            self._target = (
                now,
                torch.tensor(q, dtype=torch.float64),
                torch.tensor(qd, dtype=torch.float64),
            )
            self.waypoints.append((now, q, qd))
        elif f.type == T.READ_STATE:
            payload = wire.state_payload(
                int(now * 1e6),
                self.q.tolist(),
                self.v.tolist(),
                self.status,
                self.cfg.position_scale,
                self.cfg.velocity_scale,
            )
            self._reply(T.STATE, payload)

    def advance(self, until: float) -> None:
        """Move the joints to time ``until`` [s] (steps of the motor model)."""
        dt = self.motor.dt
        while self._t + dt <= until + 1e-12:
            self._t += dt
            late = self._t - self._last_beat > self.watchdog + 1e-9  # (float time)
            if self.enabled and self.watchdog > 0 and late:
                self.enabled = False  # the power stage off, braking below
                self.status |= wire.Status.WATCHDOG
                self.watchdog_tripped = self._t
            if self.enabled and self._target is not None:
                t0, q_t, qd_t = self._target
                ref = q_t + qd_t * (self._t - t0)
                q1, v1 = self.motor.step(self.q, self.v, ref)
            else:  # braking to rest at the acceleration limit
                a = self.motor.accel * dt
                v1 = torch.where(self.v.abs() <= a, 0.0, self.v - a * self.v.sign())
                q1 = self.q + 0.5 * (self.v + v1) * dt
            for j, f in self.faults.slow.items():  # a weak motor: a fraction of its speed
                vmax = f * float(self.motor.velocity[j])
                v1[j] = v1[j].clamp(-vmax, vmax)
                q1[j] = self.q[j] + 0.5 * (self.v[j] + v1[j]) * dt
            for j in self.faults.stuck:
                q1[j], v1[j] = self.q[j], 0.0
            self.q, self.v = q1, v1
