"""The motor bus's wire format, the serial driver over the loopback bus, the replay camera."""

from __future__ import annotations

import binascii
import struct

import cv2
import numpy as np
import pytest
import torch
from _fakes import Clock

from robot.config import CameraConfig, DriverConfig
from robot.drivers import protocol as wire
from robot.drivers.camera import ReplayCamera, make_camera
from robot.drivers.loopback import LoopbackBus
from robot.drivers.serial_arm import SerialArmDriver
from robot.supervisor import DriverFault


def test_frames_round_trip_and_a_flipped_bit_is_caught() -> None:
    q = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6]
    qd = [1.0, -1.5, 2.0, 0.0, 0.25, -3.0]
    frame = wire.encode(wire.FrameType.WAYPOINT, wire.waypoint_payload(q, qd, 1e5, 1e4), 7)
    # Layout by hand: sync, type, seq, length, payload, CRC-16/CCITT-FALSE.
    assert frame[:2] == b"\xa5\x5a" and frame[2] == 0x03 and frame[3] == 7 and frame[4] == 48
    (first,) = struct.unpack("<i", frame[5:9])
    assert first == 10000  # 0.1 rad at 1e5 per rad
    assert struct.unpack("<H", frame[-2:])[0] == binascii.crc_hqx(frame[2:-2], 0xFFFF)
    parser = wire.FrameParser()
    frames = parser.feed(b"\x00\x13" + frame[:10]) + parser.feed(frame[10:])  # noise, split
    (f,) = frames
    q2, qd2 = wire.parse_waypoint(f.payload, 1e5, 1e4)
    np.testing.assert_allclose(q2, q, atol=1e-5)
    np.testing.assert_allclose(qd2, qd, atol=1e-4)
    # Any flipped bit of type, sequence, payload or checksum is caught (a flipped length
    # byte makes the parser wait for the bytes it announces instead).
    for i in [2, 3, *range(5, len(frame))]:
        for bit in (0x01, 0x80):
            bad = bytearray(frame)
            bad[i] ^= bit
            with pytest.raises(wire.FrameError):
                wire.FrameParser().feed(bytes(bad))


def test_serial_driver_moves_the_loopback_motors(arm) -> None:
    clock = Clock()
    cfg = DriverConfig(kind="loopback")
    bus = LoopbackBus(arm, cfg, clock)
    drv = SerialArmDriver(bus, cfg, clock)
    s = drv.read_state()
    np.testing.assert_allclose(s.q, arm.home.tolist(), atol=1e-5)
    drv.enable()
    target = arm.home.double().clone()
    target[0] += 0.2
    for k in range(100):  # 0.5 s of holding the target, a heartbeat every period
        clock.t = (k + 1) * 0.005
        drv.send_waypoint(target, torch.zeros(6, dtype=torch.float64))
        drv.heartbeat()
        bus.advance(clock.t)
    s = drv.read_state()
    assert abs(s.q[0] - float(target[0])) < 1e-3 and s.status == 0
    # The motors' watchdog brakes when heartbeats stop, though waypoints and state requests
    # still arrive (a loop frozen but for one thread); the status says so.
    t_beat = clock.t
    for k in range(40):
        clock.t = t_beat + (k + 1) * 0.005
        drv.send_waypoint(target, torch.zeros(6, dtype=torch.float64))
        bus.advance(clock.t)
        s = drv.read_state()
        tripped = bool(s.status & wire.Status.WATCHDOG)
        assert tripped == (clock.t - t_beat > cfg.watchdog + 1e-9), (k, clock.t - t_beat)
    # The first motor step past the watchdog time.
    assert t_beat + cfg.watchdog < bus.watchdog_tripped <= t_beat + cfg.watchdog + bus.motor.dt
    # A repeated heartbeat counter does not feed it either; ENABLE clears the status.
    drv.enable()
    t0 = clock.t
    frame = wire.encode(wire.FrameType.HEARTBEAT, wire.heartbeat_payload(7))
    for k in range(20):
        clock.t = t0 + (k + 1) * 0.005
        bus.write(frame)
        bus.advance(clock.t)
    assert drv.read_state().status & wire.Status.WATCHDOG
    # A corrupted reply is a driver fault, not a silent bad state.
    bus.faults.corrupt_next = 1
    with pytest.raises(DriverFault, match="corrupted"):
        drv.read_state()
    bus.faults.mute = True
    assert drv.read_state() is None


def _video(path, n: int, step: int):
    """An MJPG video of ``n`` 64 x 48 uniform frames of grey ``step * k``."""
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 83.0, (64, 48))
    for k in range(n):
        w.write(np.full((48, 64, 3), step * k, np.uint8))
    w.release()
    return path


def test_replay_camera_gives_timestamped_frames(tmp_path) -> None:
    path = _video(tmp_path / "rec.avi", 5, 40)
    (tmp_path / "rec.avi.times.txt").write_text("\n".join(str(0.5 + 0.012 * k) for k in range(5)))
    cam = make_camera(CameraConfig(kind="replay", source=str(path)))
    assert isinstance(cam, ReplayCamera)
    frames = [cam.grab() for _ in range(6)]
    assert frames[-1] is None
    assert [round(f.t, 6) for f in frames[:5]] == [round(0.5 + 0.012 * k, 6) for k in range(5)]
    assert frames[3].image.shape == (48, 64, 3) and abs(int(frames[3].image.mean()) - 120) < 8
    with pytest.raises(RuntimeError, match="genicam"):
        make_camera(CameraConfig(kind="genicam", source="none.cti"))


def test_opencv_camera_reads_a_stream(tmp_path) -> None:
    # cv2.VideoCapture on a file stands in for a device: frames stamped on the host clock
    # at mid-exposure (clock - exposure / 2).
    path = _video(tmp_path / "dev.avi", 3, 60)
    clock = Clock(10.0)
    cam = make_camera(CameraConfig(kind="opencv", source=str(path), exposure_us=6500.0), clock)
    f = cam.grab()
    assert f.t == pytest.approx(10.0 - 0.00325) and f.image.shape == (48, 64, 3)
    assert [cam.grab().index for _ in range(2)] == [2, 3] and cam.grab() is None
    cam.close()
    with pytest.raises(RuntimeError, match="camera.source: cannot open"):
        make_camera(CameraConfig(kind="opencv", source=str(tmp_path / "none.avi")))


class _Node:
    def __init__(self) -> None:
        self.value = None


class _FakeAcquirer:
    """The part of harvesters' ImageAcquirer the GenICam backend uses, with a Bayer frame."""

    def __init__(self, raw: np.ndarray) -> None:
        names = ("Width", "Height", "ExposureTime", "AcquisitionFrameRate", "PixelFormat")
        self.remote_device = type("Dev", (), {"node_map": type("NM", (), {
            n: _Node() for n in names})()})()  # fmt: skip
        self.remote_device.node_map.PixelFormat.value = "BayerRG8"  # an RGGB sensor
        self.raw = raw
        self.started = self.destroyed = False

    def start(self) -> None:
        self.started = True

    def fetch(self, timeout: float):
        comp = type("C", (), {"data": self.raw.ravel(), "height": self.raw.shape[0],
                              "width": self.raw.shape[1]})()  # fmt: skip
        buf = type("B", (), {"payload": type("P", (), {"components": [comp]})()})()
        import contextlib

        return contextlib.nullcontext(buf)

    def stop(self) -> None:
        self.started = False

    def destroy(self) -> None:
        self.destroyed = True


def test_genicam_camera_through_harvesters(monkeypatch) -> None:
    import sys
    import types

    # An RGGB Bayer mosaic of a uniform orange (B 0, G 128, R 255) scene.
    raw = np.zeros((8, 8), np.uint8)
    raw[0::2, 0::2], raw[0::2, 1::2], raw[1::2, 0::2] = 255, 128, 128
    acq = _FakeAcquirer(raw)
    made: dict = {}

    class Harvester:
        def add_file(self, path: str) -> None:
            made["cti"] = path

        def update(self) -> None:
            pass

        def create(self, query=None):
            made["query"] = query
            return acq

        def reset(self) -> None:
            made["reset"] = True

    core = types.ModuleType("harvesters.core")
    core.Harvester = Harvester
    monkeypatch.setitem(sys.modules, "harvesters", types.ModuleType("harvesters"))
    monkeypatch.setitem(sys.modules, "harvesters.core", core)
    cfg = CameraConfig(kind="genicam", source="vendor.cti", serial="A1", width=8, height=8,
                       fps=83.0, exposure_us=6500.0)  # fmt: skip
    cam = make_camera(cfg, Clock(2.0))
    nm = acq.remote_device.node_map
    assert (nm.Width.value, nm.Height.value, nm.ExposureTime.value) == (8, 8, 6500.0)
    assert nm.AcquisitionFrameRate.value == 83.0 and acq.started
    assert made["cti"] == "vendor.cti" and made["query"] == {"serial_number": "A1"}
    f = cam.grab()
    assert f.t == pytest.approx(2.0 - 0.00325) and f.image.shape == (8, 8, 3)
    # Demosaicked to BGR: the interior pixels are the scene's orange.
    np.testing.assert_allclose(f.image[2:6, 2:6].reshape(-1, 3).mean(0), (0, 128, 255), atol=2)
    acq.remote_device.node_map.PixelFormat.value = "YUV422"
    with pytest.raises(RuntimeError, match="pixel format 'YUV422'"):
        make_camera(cfg, Clock(2.0)).grab()
    cam.close()
    assert acq.destroyed and made["reset"]
