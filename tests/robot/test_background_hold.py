"""The controller's background hold (the real arm): between the main thread's calls (the
decision, TD3 updates, checkpoints) a thread holds the rest pose with a command and a
heartbeat every period, so neither the supervisor's heartbeat check nor the motors' watchdog
stops the arm; a call and the thread never drive the bus at once."""

from __future__ import annotations

import threading
import time

import torch

from robot.config import ControllerConfig, DriverConfig, SupervisorConfig
from robot.control import Controller
from robot.drivers import protocol as wire
from robot.drivers.loopback import LoopbackBus
from robot.drivers.serial_arm import SerialArmDriver
from robot.supervisor import SafetySupervisor
from robot.twin import TwinClock


class _OneWriterBus(LoopbackBus):
    """The loopback bus, recording the thread of every write and any write that overlaps
    another."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.writers: list[tuple[float, int]] = []
        self.overlaps = 0
        self._writing = threading.Lock()

    def write(self, data: bytes) -> int:
        if not self._writing.acquire(blocking=False):
            self.overlaps += 1
            self._writing.acquire()
        try:
            self.writers.append((self.clock(), threading.get_ident()))
            time.sleep(0)  # let another thread in, were it trying to write
            return super().write(data)
        finally:
            self._writing.release()


def _wait_for(cond, seconds: float = 60.0) -> None:
    deadline = time.monotonic() + seconds
    while not cond():
        assert time.monotonic() < deadline, "the holding thread made no progress"
        time.sleep(0.001)


def test_the_rest_pose_is_held_between_calls(arm) -> None:
    # Simulated time advances only in the loop's periods: the main thread's "TD3 updates"
    # below take none of it, so what is checked does not depend on the machine's load.
    clock = TwinClock()
    cfg = DriverConfig(kind="loopback")
    bus = _OneWriterBus(arm, cfg, clock)
    clock.hooks.append(bus.advance)
    sup = SafetySupervisor(arm, SupervisorConfig(), SerialArmDriver(bus, cfg, clock), clock)
    ctl = Controller(ControllerConfig(), sup, clock, background_hold=True)
    assert ctl.start()
    main = threading.get_ident()
    _wait_for(lambda: ctl.background_periods >= 100)  # 0.5 s of simulated updates
    ctl.hold(0.1)  # a call: the thread steps aside
    n_main = sum(1 for _, w in bus.writers if w == main)
    kept = ctl.background_periods
    _wait_for(lambda: ctl.background_periods >= kept + 40)
    ctl.stop()
    ctl.close()
    assert sup.armed and not sup.events, sup.events
    assert bus.overlaps == 0
    writers = {w for _, w in bus.writers}
    assert main in writers and len(writers) == 2 and n_main > 20
    # A heartbeat with a new counter every period, whoever ran it: the motors' watchdog
    # never ran out, and the arm held its rest pose.
    beats = [t for t, k in bus.received if k == wire.FrameType.HEARTBEAT]
    gaps = torch.diff(torch.tensor(beats, dtype=torch.float64))
    assert len(beats) >= 100 + 20 + 40 and float(gaps.max()) <= ctl.cfg.period + 1e-9
    assert bus.watchdog_tripped is None and bus.status == 0
    assert float((bus.q - arm.home.double()).abs().max()) < 1e-4
    assert not ctl._keeper.is_alive()
