"""The joint motors' wire format: THE module to adapt to your motors.

The paper's Eyoubot motors (section IV-B) speak a protocol that is not public; this module is
the one place that knows bytes. Everything above it (``serial_arm.SerialArmDriver``, the
supervisor, the controller) deals in radians. To drive other motors, change the frame layout,
the type codes, the scales (``conf/robot/hardware/*.yaml``: ``driver.position_scale``,
``driver.velocity_scale``) or the checksum here, and keep the four functions' signatures:
:func:`encode`, :class:`FrameParser`, :func:`waypoint_payload`, :func:`parse_state`.

Frame (little-endian)::

    0xA5 0x5A | type u8 | seq u8 | length u8 | payload (length bytes) | crc u16

``crc`` is CRC-16/CCITT-FALSE (``binascii.crc_hqx`` from 0xFFFF) over type..payload.

Host -> motors: ``ENABLE`` (watchdog ms u16), ``DISABLE``, ``WAYPOINT`` (6 positions i32,
6 velocities i32: the interpolation mode's target and feed-forward), ``ESTOP`` (brake at full
deceleration and drop the power stage until the next ENABLE), ``HEARTBEAT`` (counter u16),
``READ_STATE``.
Motors -> host: ``STATE`` (time us u32, 6 positions i32, 6 velocities i32, status u16),
``NACK`` (code u8).

The motors' watchdog (what stops the arm when the host hangs or dies). From ENABLE on, the
motor side brakes at full deceleration, drops the power stage and sets ``Status.WATCHDOG``
(until the next ENABLE) when no HEARTBEAT with a new counter (any value but the previous one)
arrived for the ENABLE's watchdog time (``driver.watchdog``, 50 ms). Only HEARTBEAT feeds it,
not WAYPOINT or READ_STATE: the host sends one per control period, after its supervisor's
checks of that period passed (``robot.supervisor.SafetySupervisor.tick``), so a control loop
that freezes, a host process that hangs or is killed, or a thread still talking on the bus
after the loop died, all stop the arm within the watchdog time plus one motor step. The
loopback bus (``robot.drivers.loopback``) implements it as the motors must; motors whose
firmware has no such watchdog need one in front of their power stage (a relay that a
microcontroller holds closed while heartbeats arrive).
"""

from __future__ import annotations

import binascii
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

SYNC = b"\xa5\x5a"
_HEADER = 5  # sync (2) + type + seq + length
_CRC = 2
N_JOINTS = 6


class FrameType(IntEnum):
    ENABLE = 0x01
    DISABLE = 0x02
    WAYPOINT = 0x03
    ESTOP = 0x04
    HEARTBEAT = 0x05
    READ_STATE = 0x06
    STATE = 0x81
    NACK = 0x82


# Frames that make a joint move (the dry-run test counts them on the bus).
MOTION = frozenset({FrameType.ENABLE, FrameType.WAYPOINT})


class Status(IntEnum):
    """Bits of a STATE frame's status word (0: all fine)."""

    ESTOPPED = 0x0001
    WATCHDOG = 0x0002
    OVER_CURRENT = 0x0004
    ENCODER = 0x0008


class FrameError(ValueError):
    """A frame that failed its checksum or its layout."""


@dataclass(frozen=True)
class Frame:
    type: FrameType
    seq: int
    payload: bytes


def _crc(data: bytes) -> int:
    return binascii.crc_hqx(data, 0xFFFF)


def encode(kind: FrameType, payload: bytes = b"", seq: int = 0) -> bytes:
    """One frame's bytes."""
    if len(payload) > 255:
        raise ValueError(f"payload: at most 255 bytes, got {len(payload)}")
    body = struct.pack("<BBB", int(kind), seq & 0xFF, len(payload)) + payload
    return SYNC + body + struct.pack("<H", _crc(body))


class FrameParser:
    """Bytes in, frames out; a frame with a bad checksum or an unknown type raises
    :class:`FrameError` (after dropping its bytes, so the stream resynchronises)."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[Frame]:
        self._buf += data
        out = []
        while True:
            start = self._buf.find(SYNC)
            if start < 0:
                del self._buf[:-1]  # keep a possible first sync byte
                return out
            del self._buf[:start]
            if len(self._buf) < _HEADER:
                return out
            length = self._buf[4]
            end = _HEADER + length + _CRC
            if len(self._buf) < end:
                return out
            body = bytes(self._buf[2 : _HEADER + length])
            (crc,) = struct.unpack("<H", self._buf[_HEADER + length : end])
            del self._buf[:end]
            if crc != _crc(body):
                raise FrameError(f"checksum 0x{crc:04x} != 0x{_crc(body):04x}")
            try:
                kind = FrameType(body[0])
            except ValueError:
                raise FrameError(f"unknown frame type 0x{body[0]:02x}") from None
            out.append(Frame(kind, body[1], body[3:]))


def _ints(values: Sequence[float], scale: float) -> list[int]:
    out = []
    for v in values:
        i = round(float(v) * scale)
        if not -(2**31) <= i < 2**31:
            raise ValueError(f"value {v} does not fit the wire format at scale {scale}")
        out.append(i)
    return out


def waypoint_payload(
    q: Sequence[float], qd: Sequence[float], position_scale: float, velocity_scale: float
) -> bytes:
    """WAYPOINT payload: positions [rad] and velocity feed-forward [rad/s]."""
    return struct.pack(f"<{2 * N_JOINTS}i", *_ints(q, position_scale), *_ints(qd, velocity_scale))


def parse_waypoint(
    payload: bytes, position_scale: float, velocity_scale: float
) -> tuple[list[float], list[float]]:
    """Inverse of :func:`waypoint_payload` (the motor side)."""
    v = struct.unpack(f"<{2 * N_JOINTS}i", payload)
    return [x / position_scale for x in v[:N_JOINTS]], [x / velocity_scale for x in v[N_JOINTS:]]


def state_payload(
    t_us: int,
    q: Sequence[float],
    qd: Sequence[float],
    status: int,
    position_scale: float,
    velocity_scale: float,
) -> bytes:
    """STATE payload (the motor side)."""
    return struct.pack(
        f"<I{2 * N_JOINTS}iH",
        t_us & 0xFFFFFFFF,
        *_ints(q, position_scale),
        *_ints(qd, velocity_scale),
        status,
    )


def parse_state(
    payload: bytes, position_scale: float, velocity_scale: float
) -> tuple[int, list[float], list[float], int]:
    """STATE payload -> (motor time [us], q [rad], qd [rad/s], status bits)."""
    fmt = f"<I{2 * N_JOINTS}iH"
    if len(payload) != struct.calcsize(fmt):
        raise FrameError(f"STATE payload of {len(payload)} bytes, expected {struct.calcsize(fmt)}")
    v = struct.unpack(fmt, payload)
    q = [x / position_scale for x in v[1 : 1 + N_JOINTS]]
    qd = [x / velocity_scale for x in v[1 + N_JOINTS : 1 + 2 * N_JOINTS]]
    return v[0], q, qd, v[-1]


def enable_payload(watchdog_s: float) -> bytes:
    """ENABLE payload: the watchdog time [s] in ms (1 to 65535)."""
    return struct.pack("<H", max(1, min(65535, round(watchdog_s * 1000))))


def heartbeat_payload(counter: int) -> bytes:
    """HEARTBEAT payload: the host's counter (mod 2^16; the motors want a new one each time)."""
    return struct.pack("<H", counter & 0xFFFF)


def parse_heartbeat(payload: bytes) -> int:
    """Inverse of :func:`heartbeat_payload` (the motor side)."""
    if len(payload) != 2:
        raise FrameError(f"HEARTBEAT payload of {len(payload)} bytes, expected 2")
    return struct.unpack("<H", payload)[0]
