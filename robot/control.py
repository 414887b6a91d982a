"""The 200 Hz controller (section IV-B): streams a ``SwingPlan``'s waypoints (positions with
velocity feed-forward, the motors' interpolation mode) through the safety supervisor, holds
the rest pose between strokes, and measures its loop timing.

Time comes from a :class:`Clock`: :class:`RealClock` sleeps until each period's deadline on the
real arm; the twin's clock (``robot.twin``) steps the simulated world instead, so the same loop
runs faster than real time.

Between the controller's calls (the agent's decision, TD3 updates and checkpoints between
strokes) the real arm must still get a command and a heartbeat every period, or the
supervisor's heartbeat check and the motors' watchdog stop it. With ``background_hold`` a
thread holds the rest pose whenever no call is running; a call waits for the period in
progress and the thread waits for the call, so one thread at a time drives the bus, on one
schedule of deadlines. The twin's clock does without (simulated time stands still between
calls).
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import torch

from robot.config import ControllerConfig
from robot.supervisor import PlanCheck, SafetySupervisor
from ttrl.planning import SwingPlan

log = logging.getLogger(__name__)


class Clock(Protocol):
    """The controller's time [s]: ``now()`` and ``sleep_until(t)``."""

    def now(self) -> float: ...

    def sleep_until(self, t: float) -> None: ...


class RealClock:
    """Wall time (``time.perf_counter``); sleeps to within ~0.5 ms, then spins."""

    def now(self) -> float:
        return time.perf_counter()

    def sleep_until(self, t: float) -> None:
        left = t - time.perf_counter()
        if left > 0.0015:
            time.sleep(left - 0.001)
        while time.perf_counter() < t:
            pass


class BallSink(Protocol):
    """Where the controller reads ball samples during a stroke (vision or the twin)."""

    def poll(self, now: float) -> list[tuple[float, np.ndarray]]: ...


@dataclass
class LoopTiming:
    """The loop's timing over its periods.

    Attributes:
        period: nominal period [s].
        lateness: per period, wake-up time minus its deadline [s] (the jitter).
        busy: per period, wall time spent computing [s].
        overruns: periods whose work ran past ``overrun_factor`` periods.
    """

    period: float
    overrun_factor: float
    lateness: list[float] = field(default_factory=list)
    busy: list[float] = field(default_factory=list)
    overruns: int = 0

    def add(self, lateness: float, busy: float) -> None:
        self.lateness.append(lateness)
        self.busy.append(busy)
        if busy + max(lateness, 0.0) > self.overrun_factor * self.period:
            self.overruns += 1

    def summary(self) -> dict[str, float]:
        """Counts and percentiles [ms] of lateness (jitter) and busy time."""
        if not self.busy:
            return {"periods": 0, "overruns": 0}
        late, busy = np.asarray(self.lateness) * 1e3, np.asarray(self.busy) * 1e3
        return {
            "periods": len(busy),
            "overruns": self.overruns,
            "jitter_ms_p50": float(np.percentile(np.abs(late), 50)),
            "jitter_ms_p99": float(np.percentile(np.abs(late), 99)),
            "jitter_ms_max": float(np.abs(late).max()),
            "busy_ms_mean": float(busy.mean()),
            "busy_ms_p99": float(np.percentile(busy, 99)),
            "busy_ms_max": float(busy.max()),
        }


@dataclass
class StrokeResult:
    """What one stroke did.

    Attributes:
        check: the supervisor's verdict on the plan (refused: nothing was sent).
        executed: the stroke ran to its end (not refused, not stopped).
        stopped: the supervisor stopped the arm during it (its reason in ``stop_reason``).
        t_start: clock time of the first waypoint [s].
        waypoints: waypoints sent (or checked, in dry run).
        q_measured: ``[K, 6]`` measured joint angles at each period [rad].
        t_measured: ``[K]`` their clock times [s].
    """

    check: PlanCheck
    executed: bool
    stopped: bool
    stop_reason: str
    t_start: float
    waypoints: int
    q_measured: np.ndarray
    t_measured: np.ndarray


class Controller:
    """The waypoint streamer.

    Args:
        cfg: rate, dry run, start tolerance.
        supervisor: the only way to the motors.
        clock: its time source.
        balls: ball samples to forward to the supervisor (stale-vision check); None: none.
        background_hold: hold the rest pose from a thread between calls (module docstring;
            the real arm); :meth:`close` ends it.
    """

    def __init__(
        self,
        cfg: ControllerConfig,
        supervisor: SafetySupervisor,
        clock: Clock,
        balls: BallSink | None = None,
        background_hold: bool = False,
    ) -> None:
        if not math.isclose(cfg.rate, supervisor.cfg.rate):
            raise ValueError(
                f"controller.rate {cfg.rate} differs from supervisor.rate {supervisor.cfg.rate}"
            )
        self.cfg = cfg
        self.sup = supervisor
        self.clock = clock
        self.balls = balls
        self.timing = LoopTiming(cfg.period, cfg.overrun_factor)
        self.rest: torch.Tensor | None = None
        self._deadline: float | None = None
        self._bus = threading.RLock()  # held by whoever runs periods
        self._cv = threading.Condition()
        self._callers = 0
        self._quit = False
        self.background_periods = 0  # periods the holding thread ran
        self._keeper: threading.Thread | None = None
        if background_hold:
            self._keeper = threading.Thread(target=self._keep, daemon=True, name="hold")
            self._keeper.start()

    @property
    def dry_run(self) -> bool:
        return self.cfg.dry_run

    @contextlib.contextmanager
    def _call(self) -> Iterator[None]:
        """The bus for a call of the main thread (the holding thread steps aside)."""
        with self._cv:
            self._callers += 1
        self._bus.acquire()
        try:
            yield
        finally:
            self._bus.release()
            with self._cv:
                self._callers -= 1
                self._cv.notify_all()

    def _keep(self) -> None:
        """The holding thread: one rest-pose period at a time while no call runs."""
        while True:
            with self._cv:
                while (self._callers or self._deadline is None) and not self._quit:
                    self._cv.wait(timeout=self.cfg.period)
                if self._quit:
                    return
            with self._bus:
                if self._callers or self._deadline is None:
                    continue
                self._hold_period()
                self.background_periods += 1

    def close(self) -> None:
        """End the holding thread (after :meth:`stop`)."""
        with self._cv:
            self._quit = True
            self._cv.notify_all()
        if self._keeper is not None:
            self._keeper.join(timeout=1.0)

    def start(self) -> bool:
        """Read the arm and enable the motors (never in dry run); the measured pose is the
        rest pose held between strokes."""
        with self._call():
            ok = self.sup.enable()
            if ok and self.sup.last_command is not None:
                self.rest = self.sup.last_command.clone()
            self._deadline = self.clock.now()
            return ok

    def stop(self) -> None:
        with self._call():
            self.sup.disable()

    def rearm(self, operator: str) -> bool:
        """A person clears the supervisor's latch (:meth:`SafetySupervisor.rearm`), then the
        motors are enabled again (:meth:`start`)."""
        with self._call():
            return self.sup.rearm(operator) and self.start()

    def _period(self) -> float:
        """Wait for the next deadline, then read the arm and the ball, tick the supervisor.
        Returns the wake-up time."""
        assert self._deadline is not None
        self._deadline += self.cfg.period
        self.clock.sleep_until(self._deadline)
        woke = self.clock.now()
        self._woke_wall = time.perf_counter()
        self._lateness = woke - self._deadline
        self.sup.read_feedback()
        if self.balls is not None:
            # The stale-vision timer runs from a sample's arrival: stereo pairing waits up to
            # a frame for the other camera, so a capture time is up to the pipeline delay plus
            # a frame older than its arrival even when no frame is lost.
            if self.balls.poll(woke):
                self.sup.ball_sample(woke)
        self.sup.tick()
        return woke

    def _done_period(self) -> None:
        self.timing.add(self._lateness, time.perf_counter() - self._woke_wall)

    def hold(self, duration: float) -> None:
        """Hold the rest pose for ``duration`` [s] (one command per period keeps the motors'
        watchdog fed)."""
        n = max(1, int(round(duration / self.cfg.period)))
        with self._call():
            for _ in range(n):
                self._hold_period()

    def _hold_period(self) -> None:
        self._period()
        if self.rest is not None and self.sup.armed and (self.sup.enabled or self.dry_run):
            self.sup.send(self.rest, torch.zeros(6, dtype=torch.float64))
        self._done_period()

    def run_stroke(self, plan: SwingPlan, row: int = 0) -> StrokeResult:
        """Check plan row ``row`` as a whole, then stream it, one waypoint per period from
        the next period on; hold the rest pose ``settle_time`` after it."""
        with self._call():
            return self._run_stroke(plan, row)

    def _run_stroke(self, plan: SwingPlan, row: int) -> StrokeResult:
        _, q, qd = plan.select(slice(row, row + 1)).waypoints(rate=self.cfg.rate)
        q, qd = q[0], qd[0]
        state = self.sup.state
        q_meas = torch.tensor(state.q, dtype=torch.float64) if state is not None else None
        if q_meas is None:
            q_meas = torch.full((6,), math.nan, dtype=torch.float64)
        check = self.sup.check_plan(
            plan, row, (q, qd), q_meas, math.radians(self.cfg.start_tolerance_deg)
        )
        t_meas, q_hist = [], []
        if not check.ok:
            return StrokeResult(check, False, False, "", math.nan, 0, np.zeros((0, 6)), np.zeros(0))
        # Vision is needed while the swing aims at the ball: until the hit (the return phase
        # goes back to rest whatever the ball does; a missed ball may leave the view).
        k_hit = int(math.ceil(float(plan.t_hit[row]) * self.cfg.rate))
        self.sup.begin_stroke()
        t_start, sent, stopped, reason = math.nan, 0, False, ""
        try:
            for k in range(q.shape[0]):
                if k == k_hit + 1:
                    self.sup.end_stroke()
                woke = self._period()
                if k == 0:
                    t_start = woke
                if self.sup.state is not None:
                    t_meas.append(woke)
                    q_hist.append(self.sup.state.q)
                if not self.sup.armed:
                    stopped, reason = True, self.sup.latched.reason if self.sup.latched else ""
                    self._done_period()
                    break
                sent += self.sup.send(q[k], qd[k])
                self._done_period()
                if not self.sup.armed:
                    stopped = True
                    reason = self.sup.latched.reason if self.sup.latched else ""
                    break
        finally:
            self.sup.end_stroke()
        if not stopped:
            self.hold(self.cfg.settle_time)
        return StrokeResult(
            check,
            not stopped,
            stopped,
            reason,
            t_start,
            sent,
            np.asarray(q_hist, dtype=np.float64).reshape(-1, 6),
            np.asarray(t_meas),
        )
