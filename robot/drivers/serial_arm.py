"""The joint motors on a serial bus (pyserial), speaking :mod:`robot.drivers.protocol`."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Protocol

import torch

from robot.config import DriverConfig
from robot.drivers import protocol as wire
from robot.supervisor import DriverFault, JointState


class Port(Protocol):
    """What the driver needs of a port: ``serial.Serial``'s ``write``, ``read`` and
    ``in_waiting`` (the loopback bus has them too)."""

    def write(self, data: bytes) -> int | None: ...

    def read(self, size: int = 1) -> bytes: ...

    @property
    def in_waiting(self) -> int: ...


def open_port(cfg: DriverConfig) -> Any:
    """The serial port of ``cfg`` (a device or any pyserial URL)."""
    import serial

    return serial.serial_for_url(cfg.port, baudrate=cfg.baudrate, timeout=cfg.timeout)


class SerialArmDriver:
    """:class:`robot.supervisor.ArmDriver` over a serial port.

    Args:
        port: an open port (:func:`open_port`, or a loopback bus).
        cfg: scales, reply timeout and the motors' watchdog.
        clock: the host time source [s] that stamps replies.
    """

    def __init__(self, port: Port, cfg: DriverConfig, clock: Callable[[], float]) -> None:
        self.port = port
        self.cfg = cfg
        self.clock = clock
        self._parser = wire.FrameParser()
        self._seq = 0
        self._beat = 0
        self.frames_sent = 0
        self.bad_frames = 0

    def _send(self, kind: wire.FrameType, payload: bytes = b"") -> None:
        self._seq = (self._seq + 1) & 0xFF
        self.port.write(wire.encode(kind, payload, self._seq))
        self.frames_sent += 1

    def enable(self) -> None:
        self._send(wire.FrameType.ENABLE, wire.enable_payload(self.cfg.watchdog))

    def disable(self) -> None:
        self._send(wire.FrameType.DISABLE)

    def emergency_stop(self) -> None:
        self._send(wire.FrameType.ESTOP)

    def heartbeat(self) -> None:
        """Feed the motors' watchdog (``protocol``: a new counter each time)."""
        self._beat = (self._beat + 1) & 0xFFFF
        self._send(wire.FrameType.HEARTBEAT, wire.heartbeat_payload(self._beat))

    def send_waypoint(self, q: torch.Tensor, qd: torch.Tensor) -> None:
        try:
            payload = wire.waypoint_payload(
                q.tolist(), qd.tolist(), self.cfg.position_scale, self.cfg.velocity_scale
            )
        except ValueError as err:
            raise DriverFault(f"waypoint not encodable: {err}") from None
        self._send(wire.FrameType.WAYPOINT, payload)

    def read_state(self) -> JointState | None:
        """Ask for the joint state and wait up to ``cfg.timeout`` for it; None if no reply.
        A corrupted reply raises :class:`DriverFault`."""
        self._send(wire.FrameType.READ_STATE)
        deadline = time.monotonic() + self.cfg.timeout
        while True:
            data = self.port.read(max(1, self.port.in_waiting))
            try:
                frames = self._parser.feed(data) if data else []
            except wire.FrameError as err:
                self.bad_frames += 1
                raise DriverFault(f"corrupted reply frame: {err}") from None
            for f in frames:
                if f.type == wire.FrameType.STATE:
                    try:
                        _, q, qd, status = wire.parse_state(
                            f.payload, self.cfg.position_scale, self.cfg.velocity_scale
                        )
                    except wire.FrameError as err:
                        self.bad_frames += 1
                        raise DriverFault(f"corrupted STATE frame: {err}") from None
                    return JointState(self.clock(), tuple(q), tuple(qd), status)
                if f.type == wire.FrameType.NACK:
                    raise DriverFault(f"motors refused a frame (code {f.payload.hex()})")
            if not data and (self.port.in_waiting == 0) and time.monotonic() >= deadline:
                return None
            if not data and getattr(self.port, "immediate", False):
                return None  # a simulated bus answers at once or never
