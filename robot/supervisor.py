"""The safety supervisor: the only way from a command to the motors.

The paper's arm has no hardware safety of its own (section IV-B). Every joint command passes
:class:`SafetySupervisor`, which re-checks it without trusting the planner that made it:

- joint positions inside the arm's limits minus a margin, velocity feed-forward within the
  motors' speeds, the step from the previous command within one period's travel;
- forward kinematics (``ttrl.kinematics.Arm.link_coords``, the arm's one FK) of points along
  the links and the racket centre: clear of the table, the floor and the base column, the
  racket within its workspace radius, for the whole straight joint-space segment from the
  previous command (a point moves at most ``Arm.lever_bounds() @ |dq|`` along it, so both
  ends clear by half that keep every point in between clear);
- the measured joint state: fresh (``feedback_timeout``), close to the command (a joint that
  lags or sticks), within limits and speeds;
- fresh vision during a stroke until its hit (``vision_timeout``), the control loop's heartbeat, the
  software e-stop (:meth:`request_estop`: a key, a signal).

Each period that passes all of these sends the motors a heartbeat (:meth:`tick`); their own
watchdog brakes the arm when heartbeats stop (``robot.drivers.protocol``), which is what stops
it when this process hangs or dies. A motor status reporting that watchdog stops and latches
here as ``HEARTBEAT``.

On any violation it commands the driver's emergency stop at once (the same call, so within
the control period that saw it), latches, refuses everything until :meth:`rearm`, and logs
the stop with its reason (:class:`StopEvent`, also appended to ``stop_log`` as JSON lines).
A plan is checked as a whole before it starts (:meth:`check_plan`): an infeasible row, a
non-finite input, a no-safety plan or one waypoint that fails is refused and never run, not
even as a hold; a refusal is logged but does not latch (nothing moved).
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass
from enum import IntEnum
from pathlib import Path
from typing import Protocol

import torch

from robot.config import SupervisorConfig
from robot.drivers.protocol import Status
from ttrl.frames import Table
from ttrl.kinematics import Arm
from ttrl.planning import PlanStatus, SwingPlan

log = logging.getLogger(__name__)

_DTYPE = torch.float64
# Spacing of the checked points along each link [m]: every point of a link's centre line is
# within half of it of a checked point, so the link points' clearances are widened by that.
_LINK_SPACING = 0.025
# Commands per chunk of the batched clearance checks.
_CHUNK = 4096


class Reason(IntEnum):
    """Why a command was refused or the arm stopped (0: it passed)."""

    OK = 0
    NON_FINITE = 1
    POSITION_LIMIT = 2
    VELOCITY_LIMIT = 3
    COMMAND_STEP = 4
    TABLE_CLEARANCE = 5
    BASE_CLEARANCE = 6
    FLOOR_CLEARANCE = 7
    WORKSPACE = 8
    TRACKING_ERROR = 9
    MEASURED_LIMIT = 10
    STALE_FEEDBACK = 11
    STALE_VISION = 12
    HEARTBEAT = 13
    ESTOP = 14
    DRIVER_FAULT = 15
    PLAN_INFEASIBLE = 16
    PLAN_UNSAFE = 17
    PLAN_START = 18
    NOT_ARMED = 19


# The checks of a command, in the order in which the first failure names the reason.
_COMMAND_REASONS = (
    Reason.NON_FINITE,
    Reason.POSITION_LIMIT,
    Reason.VELOCITY_LIMIT,
    Reason.COMMAND_STEP,
    Reason.TABLE_CLEARANCE,
    Reason.BASE_CLEARANCE,
    Reason.FLOOR_CLEARANCE,
    Reason.WORKSPACE,
)


@dataclass(frozen=True)
class JointState:
    """A joint-state reply of the motors.

    Attributes:
        t: host time it was received [s] (the supervisor's clock).
        q: ``[6]`` joint angles [rad].
        qd: ``[6]`` joint speeds [rad/s].
        status: the motors' status bits (``robot.drivers.protocol``); 0 = fine.
    """

    t: float
    q: tuple[float, ...]
    qd: tuple[float, ...]
    status: int = 0


class ArmDriver(Protocol):
    """The joint motors (``robot.drivers``): what the supervisor drives."""

    def enable(self) -> None: ...

    def disable(self) -> None: ...

    def read_state(self) -> JointState | None: ...

    def send_waypoint(self, q: torch.Tensor, qd: torch.Tensor) -> None: ...

    def emergency_stop(self) -> None: ...

    def heartbeat(self) -> None: ...


class DriverFault(RuntimeError):
    """The motor bus misbehaved (a corrupted frame, a refused command): the arm must stop."""


@dataclass(frozen=True)
class StopEvent:
    """One stop or refusal, as logged."""

    t: float
    reason: str
    detail: str
    latched: bool
    q_command: list[float] | None = None
    q_measured: list[float] | None = None


@dataclass(frozen=True)
class PlanCheck:
    """:meth:`SafetySupervisor.check_plan`'s verdict on one plan row.

    Attributes:
        ok: the row may be streamed.
        reason: :class:`Reason` (``PLAN_INFEASIBLE`` carries ``plan_reason``).
        plan_reason: the planner's :class:`ttrl.planning.PlanStatus` name.
        detail: the first failing waypoint's index and check, when one failed.
    """

    ok: bool
    reason: Reason
    plan_reason: str
    detail: str = ""


class CommandGeometry:
    """Points of the arm the supervisor watches, from the arm's one FK.

    ``Arm.link_coords(q)`` gives the origins of DH frames 1..n and the racket centre; every
    link segment is sampled every ``_LINK_SPACING`` m as fixed convex combinations (a
    combination moves with the same combination of the ends' motions, so its lever bound is
    the same combination of theirs).
    """

    def __init__(self, arm: Arm, cfg: SupervisorConfig, table: Table) -> None:
        self.arm = arm
        self.cfg = cfg
        self.table = table
        home = arm.home.to(_DTYPE).unsqueeze(0)
        lp = arm.link_points(home)[0]  # [n + 1, 3]
        n_pts = lp.shape[0]
        rows = [torch.eye(n_pts, dtype=_DTYPE)]
        racket, on_base = [False] * n_pts, [False] * n_pts
        racket[-1] = True
        on_base[0] = True  # the shoulder sits on the base column
        for k in range(n_pts - 1):
            m = int(float((lp[k + 1] - lp[k]).norm()) // _LINK_SPACING)
            for j in range(1, m + 1):
                w = torch.zeros(1, n_pts, dtype=_DTYPE)
                lam = j / (m + 1)
                w[0, k], w[0, k + 1] = 1.0 - lam, lam
                rows.append(w)
                racket.append(False)
                on_base.append(k == 0)  # the upper arm hangs on the column by construction
        self.weights = torch.cat(rows, 0)  # [P, n + 1]
        # A link's centre line between two checked points is within this of one of them.
        self.spacing_slack = torch.where(torch.tensor(racket), 0.0, 0.5 * _LINK_SPACING)
        self.levers = self.weights @ arm.lever_bounds().to(_DTYPE)  # [P, n]
        self.is_racket = torch.tensor(racket)
        self.base_checked = ~torch.tensor(on_base)
        grow = torch.where(self.is_racket, arm.racket_radius, cfg.link_table_clearance)
        self.half_x = table.half_length + grow.to(_DTYPE)
        self.half_y = table.half_width + grow.to(_DTYPE)
        clear = torch.where(self.is_racket, cfg.racket_table_clearance, cfg.link_table_clearance)
        self.table_top = table.height + clear.to(_DTYPE)
        self.base_r = torch.where(
            self.is_racket, cfg.base_radius + arm.racket_radius, cfg.base_radius
        ).to(_DTYPE)
        lo, hi = arm.position_limits.to(_DTYPE).unbind(-1)
        margin = math.radians(cfg.position_margin_deg)
        self.q_lo, self.q_hi = lo + margin, hi - margin
        vlim = arm.velocity_limits.to(_DTYPE)
        self.v_max = vlim * cfg.velocity_factor
        self.step_max = vlim * cfg.step_factor * cfg.period
        self.home = arm.home.to(_DTYPE)
        # Per-point constants as [P, 1] columns against [P, M] coordinates.
        for name in ("half_x", "half_y", "table_top", "base_r", "spacing_slack"):
            setattr(self, name, getattr(self, name).to(_DTYPE).unsqueeze(-1))
        self.base_checked = self.base_checked.unsqueeze(-1)
        self.is_racket = self.is_racket.unsqueeze(-1)
        self._base = tuple(x.to(_DTYPE) for x in arm.base_pose)
        self._rotated = not bool((self._base[1] == torch.eye(3, dtype=_DTYPE)).all())

    def clearances(self, q: torch.Tensor) -> torch.Tensor:
        """Distance of every checked point to each keep-out region, ``[4, M, P]`` [m]:
        table, base column, floor, workspace (racket centre only; inf for the others), less
        the link points' spacing slack; 0 or negative inside. ``q [M, 6]`` finite [rad]."""
        if q.shape[0] > _CHUNK:  # in chunks whose [P, chunk] temporaries stay in cache
            return torch.cat([self.clearances(c) for c in q.split(_CHUNK)], 1)
        lc = self.arm.link_coords(q)  # [n + 1, 3, M], base frame, coordinate-major
        M = q.shape[0]
        pb = (self.weights @ lc.reshape(lc.shape[0], 3 * M)).view(-1, 3, M)  # [P, 3, M]
        xb, yb, zb = pb.unbind(1)  # [P, M] each
        pos, rot = self._base
        if self._rotated:
            pw = rot @ pb.transpose(0, 1).reshape(3, -1)
            x, y, z = (pw + pos.unsqueeze(-1)).view(3, -1, M).unbind(0)
        else:
            x, y, z = xb + pos[0], yb + pos[1], zb + pos[2]
        ex = (x.abs() - self.half_x).clamp_min(0.0)
        ey = (y.abs() - self.half_y).clamp_min(0.0)
        ez = z - self.table_top
        outside = torch.sqrt(ex * ex + ey * ey + ez.clamp_min(0.0) ** 2)
        # Inside the box (open below): the negative depth below its top.
        d_table = torch.where((ex == 0) & (ey == 0) & (ez <= 0), ez, outside)
        er = torch.hypot(xb, yb) - self.base_r
        eh = zb - self.cfg.base_height
        d_base = torch.where(
            (er <= 0) & (eh <= 0),
            torch.maximum(er, eh),
            torch.sqrt(er.clamp_min(0.0) ** 2 + eh.clamp_min(0.0) ** 2),
        )
        d_base = torch.where(self.base_checked, d_base, math.inf)
        d_floor = z - self.cfg.floor_clearance
        reach = self.cfg.max_reach - torch.sqrt(xb * xb + yb * yb + zb * zb)
        d_ws = torch.where(self.is_racket, reach, math.inf)
        d = torch.stack([d_table, d_base, d_floor, d_ws], 0) - self.spacing_slack
        return d.transpose(1, 2)  # [4, M, P]

    def check(
        self,
        q: torch.Tensor,
        qd: torch.Tensor,
        q_prev: torch.Tensor,
        d_prev: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Check a stream of commands, each against the one before it.

        Args:
            q, qd: ``[M, 6]`` commanded joint angles [rad] and velocity feed-forward [rad/s].
            q_prev: ``[6]`` the command (or measured state) before the first one [rad].
            d_prev: ``[4, P]`` its :meth:`clearances`.

        Returns:
            ``reason [M]`` int64 (:class:`Reason`, 0 = passes, assuming every earlier
            command of the stream passed) and the commands' clearances ``[4, M, P]``.
        """
        q = q.to(_DTYPE)
        qd = qd.to(_DTYPE)
        M = q.shape[0]
        reason = torch.zeros(M, dtype=torch.long)
        finite = q.isfinite().all(-1) & qd.isfinite().all(-1)
        q_safe = torch.where(finite.unsqueeze(-1), q, self.home)
        prev = torch.cat([q_prev.to(_DTYPE).unsqueeze(0), q_safe[:-1]], 0)
        dq = (q_safe - prev).abs()
        d = self.clearances(q_safe)  # [4, M, P]
        d_before = torch.cat([d_prev.unsqueeze(1), d[:, :-1]], 1)
        # Half the farthest any point moves along the segment from the previous command.
        half = 0.5 * (dq @ self.levers.T)  # [M, P]
        clear = torch.minimum(d, d_before) > half.unsqueeze(0)  # [4, M, P]
        fails = [
            ~finite,
            ((q_safe < self.q_lo) | (q_safe > self.q_hi)).any(-1),
            (qd.abs() > self.v_max).any(-1) & finite,
            (dq > self.step_max).any(-1),
            *[~clear[i].all(-1) for i in range(4)],
        ]
        for code, bad in zip(reversed(_COMMAND_REASONS), reversed(fails), strict=True):
            reason = torch.where(bad, int(code), reason)
        return reason, d


class SafetySupervisor:
    """Between every command and the driver (module docstring).

    Args:
        arm: the robot (limits, FK).
        cfg: the supervisor's limits.
        driver: the motors; only this object calls them.
        clock: the time source [s] (the controller's; the twin's simulated time).
        table: the table the clearances refer to.
        stop_log: JSON-lines file every stop and refusal is appended to (fsync), or None.
        dry_run: commands are checked but never sent, and the motors are never enabled.
    """

    def __init__(
        self,
        arm: Arm,
        cfg: SupervisorConfig,
        driver: ArmDriver,
        clock: Callable[[], float],
        table: Table | None = None,
        stop_log: str | os.PathLike[str] | None = None,
        dry_run: bool = False,
    ) -> None:
        self.arm = arm
        self.cfg = cfg
        self.driver = driver
        self.clock = clock
        self.geometry = CommandGeometry(arm, cfg, table if table is not None else Table())
        self._limits_list = arm.position_limits.to(_DTYPE).tolist()
        self._speed_list = (self.geometry.v_max * cfg.max_measured_speed_factor).tolist()
        self.stop_log = Path(stop_log) if stop_log is not None else None
        self.dry_run = bool(dry_run)
        self.events: list[StopEvent] = []
        self.latched: StopEvent | None = None
        self.enabled = False
        self.in_stroke = False
        self.state: JointState | None = None
        self._estop_request: str | None = None
        self._lock = threading.Lock()
        self._q_prev: torch.Tensor | None = None
        self._d_prev: torch.Tensor | None = None
        self._last_tick: float | None = None
        self._last_ball: float = -math.inf
        self._last_feedback: float = -math.inf
        self.sent = 0  # commands that reached the driver
        self._memo: dict[bytes, tuple[torch.Tensor, torch.Tensor]] = {}

    # ------------------------------------------------------------------ state
    @property
    def armed(self) -> bool:
        """Not latched: commands may pass (when also enabled)."""
        return self.latched is None

    @property
    def last_command(self) -> torch.Tensor | None:
        """``[6]`` the last command sent (or the measured pose after arming) [rad]."""
        return self._q_prev

    def _record(self, event: StopEvent) -> None:
        self.events.append(event)
        if event.reason == Reason.OK.name:  # a re-arm
            log.warning("%s", event.detail)
        else:
            (log.error if event.latched else log.warning)(
                "%s %s: %s", "STOP" if event.latched else "refused", event.reason, event.detail
            )
        if self.stop_log is not None:
            self.stop_log.parent.mkdir(parents=True, exist_ok=True)
            with open(self.stop_log, "a") as f:
                f.write(json.dumps(asdict(event)) + "\n")
                f.flush()
                os.fsync(f.fileno())

    def stop(self, reason: Reason, detail: str = "", q_command: torch.Tensor | None = None) -> None:
        """Emergency-stop the motors now and latch (the first reason is kept)."""
        with self._lock:
            first = self.latched is None
            if not self.dry_run:
                try:
                    self.driver.emergency_stop()
                except Exception as err:  # the stop must not be lost to a bus error
                    detail = f"{detail}; emergency_stop raised {err!r}"
            self.enabled = False
            event = StopEvent(
                t=self.clock(),
                reason=reason.name,
                detail=detail,
                latched=True,
                q_command=None if q_command is None else q_command.tolist(),
                q_measured=None if self.state is None else list(self.state.q),
            )
            if first:
                self.latched = event
            self._record(event)

    def request_estop(self, source: str = "software") -> None:
        """The software e-stop (a key, a signal handler): safe from any thread or handler.
        It only raises a flag; the control loop's next period (<= one period later) stops
        the arm and logs it. The bus is written by the loop's thread alone (a frame written
        from a handler could interleave with one being written); a hung loop is stopped by
        the motors' own watchdog (``driver.watchdog``)."""
        self._estop_request = source

    def rearm(self, operator: str) -> bool:
        """A person clears the latch. Refused (False, logged) unless fresh joint feedback
        shows the arm inside its limits and clear of everything."""
        state = self.read_feedback()
        now = self.clock()
        if state is None or now - self._last_feedback > self.cfg.feedback_timeout:
            self._record(StopEvent(now, Reason.STALE_FEEDBACK.name, "re-arm refused", False))
            return False
        q = torch.tensor(state.q, dtype=_DTYPE)
        g = self.geometry
        reason, d = g.check(q.unsqueeze(0), torch.zeros(1, 6, dtype=_DTYPE), q, _inf_clear(g))
        if int(reason[0]) != Reason.OK:
            detail = f"re-arm refused: measured pose fails {Reason(int(reason[0])).name}"
            self._record(StopEvent(now, Reason(int(reason[0])).name, detail, False))
            return False
        self._estop_request = None
        self._q_prev, self._d_prev = q, d[:, 0]
        self.latched = None
        self._last_tick = now
        self._record(StopEvent(now, Reason.OK.name, f"re-armed by {operator}", False))
        return True

    def enable(self) -> bool:
        """Enable the motors (not while latched; in dry run the motors stay off and only the
        checks run); the measured pose becomes the previous command."""
        if self.latched is not None:
            return False
        state = self.read_feedback()
        if state is None:
            self.stop(Reason.STALE_FEEDBACK, "no joint state before enabling")
            return False
        self._q_prev = torch.tensor(state.q, dtype=_DTYPE)
        self._d_prev = self.geometry.clearances(self._q_prev.unsqueeze(0))[:, 0]
        self._last_tick = self.clock()
        if self.dry_run:
            return True
        self.driver.enable()
        self.enabled = True
        self._last_tick = self.clock()
        return True

    def disable(self) -> None:
        if not self.dry_run:
            self.driver.disable()
        self.enabled = False

    # ------------------------------------------------------------------ inputs
    def read_feedback(self) -> JointState | None:
        """Read the joint state from the driver and check it (a bad one stops the arm)."""
        try:
            state = self.driver.read_state()
        except DriverFault as err:
            self.stop(Reason.DRIVER_FAULT, str(err))
            return None
        if state is None:
            return None
        self.state = state
        self._last_feedback = state.t
        if self._estop_request is not None and self.latched is None:
            # The e-stop's own brake shows in the motors' status: name the e-stop, not that.
            self.stop(Reason.ESTOP, f"e-stop from {self._estop_request}")
        elif self.enabled and self.latched is None:
            self._check_measured(state)
        return state

    def _check_measured(self, state: JointState) -> None:
        # Plain floats: six joints, every period.
        q, qd = state.q, state.qd
        lim, vmax = self._limits_list, self._speed_list
        if state.status & Status.WATCHDOG:
            self.stop(
                Reason.HEARTBEAT,
                f"the motors' watchdog braked the arm (status 0x{state.status:04x}): no "
                "heartbeat reached them for their watchdog time (a frozen control loop)",
            )
        elif state.status != 0:
            self.stop(Reason.DRIVER_FAULT, f"motor status 0x{state.status:04x}")
        elif not all(math.isfinite(x) for x in (*q, *qd)):
            self.stop(Reason.MEASURED_LIMIT, "non-finite joint state")
        elif any(x < lo or x > hi for x, (lo, hi) in zip(q, lim, strict=True)) or any(
            abs(v) > m for v, m in zip(qd, vmax, strict=True)
        ):
            self.stop(Reason.MEASURED_LIMIT, f"measured q {list(q)} qd {list(qd)}")
        elif self._q_prev is not None:
            errs = [abs(a - b) for a, b in zip(q, self._q_prev.tolist(), strict=True)]
            err = max(errs)
            if err > math.radians(self.cfg.max_tracking_error_deg):
                joint = errs.index(err) + 1
                self.stop(
                    Reason.TRACKING_ERROR,
                    f"joint {joint} is {math.degrees(err):.1f} deg from its command",
                )

    def ball_sample(self, t: float) -> None:
        """A ball sample arrived from vision at time ``t`` [s] (this clock's)."""
        self._last_ball = max(self._last_ball, t)

    def begin_stroke(self) -> None:
        """The swing starts: from now vision must be fresh (``vision_timeout``)."""
        self.in_stroke = True

    def end_stroke(self) -> None:
        """The swing has passed its hit (or ended): vision is no longer required."""
        self.in_stroke = False

    # ------------------------------------------------------------------ every period
    def tick(self) -> bool:
        """Once per control period: the timers, the e-stop request, the heartbeat to the
        motors. Returns whether the arm may move."""
        now = self.clock()
        if self._estop_request is not None and self.latched is None:
            self.stop(Reason.ESTOP, f"e-stop from {self._estop_request}")
        if self.latched is not None:
            self._last_tick = now
            return False
        cfg = self.cfg
        if self.enabled:
            if self._last_tick is not None and now - self._last_tick > cfg.heartbeat_timeout:
                gap = now - self._last_tick
                self.stop(Reason.HEARTBEAT, f"control loop silent for {gap:.4f} s")
            elif now - self._last_feedback > cfg.feedback_timeout:
                self.stop(
                    Reason.STALE_FEEDBACK, f"no joint state for {now - self._last_feedback:.4f} s"
                )
            elif self.in_stroke and now - self._last_ball > cfg.vision_timeout:
                self.stop(Reason.STALE_VISION, f"no ball sample for {now - self._last_ball:.4f} s")
            else:
                try:
                    if not self.dry_run:
                        self.driver.heartbeat()
                except DriverFault as err:
                    self.stop(Reason.DRIVER_FAULT, str(err))
        self._last_tick = now
        return self.latched is None

    # ------------------------------------------------------------------ commands
    def check_stream(self, q: torch.Tensor, qd: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`CommandGeometry.check` of ``q, qd [M, 6]`` following the last command
        (nothing is sent; the supervisor's state is unchanged)."""
        if self._q_prev is None or self._d_prev is None:
            raise RuntimeError("no previous command: enable() or rearm() first")
        if q.shape[0] != 1:
            return self.geometry.check(q, qd, self._q_prev, self._d_prev)
        # One command: the check is a pure function of (previous, command, feed-forward), so
        # a pair already checked (the hold at rest, a plan's waypoints checked by
        # check_plan) gives its stored verdict; anything else is computed.
        key = _key(self._q_prev, q[0], qd[0])
        hit = self._memo.get(key)
        if hit is None:
            hit = self.geometry.check(q, qd, self._q_prev, self._d_prev)
            self._remember(key, hit)
        return hit

    def _remember(self, key: bytes, verdict: tuple[torch.Tensor, torch.Tensor]) -> None:
        if len(self._memo) > 8192:
            self._memo.clear()
        self._memo[key] = verdict

    def send(self, q: torch.Tensor, qd: torch.Tensor) -> int:
        """Check and send the commands ``q, qd [M, 6]`` (or ``[6]``) in order; the first one
        that fails stops the arm and latches, and none after it is sent.

        Returns the number of commands that reached the driver (``M`` if all did; in dry run
        the number that passed, none being sent).
        """
        q = q.to(_DTYPE).reshape(-1, 6)
        qd = qd.to(_DTYPE).reshape(-1, 6)
        if self.latched is not None or not (self.enabled or self.dry_run):
            return 0
        if self._q_prev is None:
            raise RuntimeError("no previous command: enable() first")
        reason, d = self.check_stream(q, qd)
        bad = (reason != 0).nonzero()
        n_ok = int(bad[0, 0]) if bad.numel() else q.shape[0]
        if not self.dry_run:
            for i in range(n_ok):
                try:
                    self.driver.send_waypoint(q[i], qd[i])
                except DriverFault as err:
                    self.stop(Reason.DRIVER_FAULT, str(err), q[i])
                    return i
                self.sent += 1
        if n_ok:
            self._q_prev, self._d_prev = q[n_ok - 1].clone(), d[:, n_ok - 1].clone()
        if n_ok < q.shape[0]:
            r = Reason(int(reason[n_ok]))
            self.stop(r, f"command {n_ok} of {q.shape[0]}: {r.name}", q[n_ok])
        return n_ok

    def check_plan(
        self,
        plan: SwingPlan,
        row: int,
        waypoints: tuple[torch.Tensor, torch.Tensor],
        q_measured: torch.Tensor,
        start_tolerance: float,
    ) -> PlanCheck:
        """Whether plan row ``row`` may be streamed as ``waypoints = (q, qd) [K, 6]`` from the
        measured pose ``q_measured [6]``: feasible, planned with the safe planner, finite,
        starting within ``start_tolerance`` rad of the measured pose, every waypoint passing
        :meth:`check_stream`. A refusal is logged (not latched: nothing moved)."""
        status = int(plan.reason[row])
        name = PlanStatus.name_of(status)
        q, qd = waypoints
        now = self.clock()

        def refuse(reason: Reason, detail: str) -> PlanCheck:
            self._record(StopEvent(now, reason.name, f"plan refused: {detail}", False))
            return PlanCheck(False, reason, name, detail)

        if not bool(plan.feasible[row]) or status != PlanStatus.OK:
            return refuse(Reason.PLAN_INFEASIBLE, name)
        if not plan.safe:
            return refuse(Reason.PLAN_UNSAFE, "planned with PlannerConfig(safe=False)")
        if not (bool(q.isfinite().all()) and bool(qd.isfinite().all())):
            return refuse(Reason.NON_FINITE, "non-finite waypoint")
        q0 = plan.q_init[row].to(_DTYPE)
        if not bool(q0.isfinite().all()) or not bool(q_measured.isfinite().all()):
            return refuse(Reason.NON_FINITE, "non-finite start")
        gap = float((q0 - q_measured.to(_DTYPE)).abs().max())
        if gap > start_tolerance:
            return refuse(Reason.PLAN_START, f"plan starts {math.degrees(gap):.2f} deg away")
        g = self.geometry
        q_m = q_measured.to(_DTYPE)
        d0 = g.clearances(q_m.unsqueeze(0))[:, 0]
        reason, d = g.check(q, qd, q_m, d0)
        prev = torch.cat([q_m.unsqueeze(0), q[:-1].to(_DTYPE)], 0)
        for k in range(q.shape[0]):  # the stream's verdicts, for send() to find
            self._remember(
                _key(prev[k], q[k].to(_DTYPE), qd[k].to(_DTYPE)),
                (reason[k : k + 1], d[:, k : k + 1]),
            )
        bad = (reason != 0).nonzero()
        if bad.numel():
            k = int(bad[0, 0])
            r = Reason(int(reason[k]))
            return refuse(r, f"waypoint {k} of {q.shape[0]} fails {r.name}")
        return PlanCheck(True, Reason.OK, name)


def _key(q_prev: torch.Tensor, q: torch.Tensor, qd: torch.Tensor) -> bytes:
    """The exact bytes of a (previous, command, feed-forward) triple, float64."""
    return b"".join(x.to(_DTYPE).contiguous().numpy().tobytes() for x in (q_prev, q, qd))


def _inf_clear(g: CommandGeometry) -> torch.Tensor:
    """Clearances of a 'previous command' that constrains nothing (the re-arm check of a
    pose on its own)."""
    return torch.full((4, g.weights.shape[0]), math.inf, dtype=_DTYPE)
