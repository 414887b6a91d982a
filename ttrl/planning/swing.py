"""Safe swing planning (section III-D): a 10-number HitAction -> a SwingPlan.

Pipeline per row, all rows at once:
  checks on p_h -> IK (eq. 4) -> joint velocity at hit (eq. 5, box LSQ)
  -> forward and backward quintics (eq. 6, Table I) -> time scaling sigma
  -> checks on the whole swept trajectory (beyond the paper).
A row that fails anywhere is infeasible, carries a :class:`PlanStatus` and
holds ``q_init`` (the arm does not move; NaN where the given ``q_init`` was not finite).
Nothing raises inside a batch.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, fields
from enum import IntEnum
from typing import NamedTuple

import torch

from ttrl.frames import matrix_to_rpy
from ttrl.kinematics import Arm
from ttrl.planning.box_lsq import solve_box_lsq
from ttrl.planning.config import PlannerConfig
from ttrl.planning.quintic import (
    accel_limited_time,
    rest_shape,
    rest_start_extrema,
    table1_coefficients,
)

_DTYPE = torch.float64  # planning runs in float64: limits are checked to 1e-9


class PlanStatus(IntEnum):
    """Why a plan is (in)feasible; the first failed check wins."""

    OK = 0
    NON_FINITE_INPUT = 1  # NaN or inf in the action or in q_init
    BAD_HIT_TIME = 2  # T_h outside [min_hit_time, max_hit_time]
    INVALID_Q_INIT = 3  # q_init outside the joint position limits
    TOO_LOW = 4  # p_h less than min_hit_height above the table top
    OUT_OF_REACH = 5  # p_h farther than max_reach from the base origin
    IK_FAILED = 6  # no joint configuration reaches the hit pose (eq. 4)
    VELOCITY_SOLVE_FAILED = 7  # eq. (5) did not converge
    JOINT_LIMIT = 8  # the trajectory leaves the joint position limits
    SIGMA_TOO_LARGE = 9  # time scaling beyond config.max_sigma
    TABLE_COLLISION = 10  # racket or wrist too close to the table
    BASE_COLLISION = 11  # racket or wrist inside the base keep-out cylinder

    @classmethod
    def name_of(cls, code: int) -> str:
        return cls(int(code)).name


@dataclass
class HitAction:
    """The paper's 10-number swing action (section III-A), batched.

    Attributes:
        pos: ``[B, 3]`` hitting position p_h of the racket centre, world frame [m].
        rpy: ``[B, 3]`` hitting orientation phi_h of the racket frame, roll-pitch-yaw
            in the world frame [rad] (R = Rz(yaw) Ry(pitch) Rx(roll)).
        vel: ``[B, 3]`` racket velocity v_h at the hit, world frame [m/s].
        time: ``[B]`` hitting time T_h, seconds from now [s].
    """

    pos: torch.Tensor
    rpy: torch.Tensor
    vel: torch.Tensor
    time: torch.Tensor

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, torch.Tensor):
                raise ValueError(
                    f"HitAction.{f.name} must be a torch.Tensor, got {type(v).__name__}"
                )
            if not v.is_floating_point():
                raise ValueError(f"HitAction.{f.name} must be floating point, got {v.dtype}")
        B = self.time.shape[0] if self.time.ndim == 1 else None
        if B is None:
            raise ValueError(f"HitAction.time must be [B], got {tuple(self.time.shape)}")
        for name in ("pos", "rpy", "vel"):
            shape = tuple(getattr(self, name).shape)
            if shape != (B, 3):
                raise ValueError(f"HitAction.{name} must be [{B}, 3], got {shape}")

    @property
    def batch_size(self) -> int:
        return self.time.shape[0]

    @classmethod
    def from_tensor(cls, a: torch.Tensor) -> HitAction:
        """``a [B, 10]`` = [p_h, phi_h, v_h, T_h] -> HitAction."""
        if a.ndim != 2 or a.shape[-1] != 10:
            raise ValueError(f"action must be [B, 10], got {tuple(a.shape)}")
        return cls(a[:, 0:3], a[:, 3:6], a[:, 6:9], a[:, 9])

    def to_tensor(self) -> torch.Tensor:
        """``[B, 10]`` = [p_h, phi_h, v_h, T_h]."""
        return torch.cat([self.pos, self.rpy, self.vel, self.time.unsqueeze(-1)], -1)


@dataclass
class SwingPlan:
    """A planned swing for a batch of arms; times are seconds since plan start.

    Attributes:
        q_init: ``[B, 6]`` start (and end) configuration [rad], the one given. A row whose
            given q_init was not finite (NON_FINITE_INPUT) keeps it: its ``q_init``,
            ``q_hit``, ``coeffs`` and samples are NaN, so no consumer can mistake some other
            pose for the arm's (unknown) position and hold it; a controller refuses the row.
        q_hit: ``[B, 6]`` configuration at the hit, eq. (4) [rad] (q_init if infeasible).
        qd_hit: ``[B, 6]`` joint velocity at the hit from eq. (5), before time
            scaling [rad/s]; the executed velocity at the hit is ``qd_hit / sigma``.
        coeffs: ``[B, 2, 6, 6]`` quintic coefficients (phase, joint, power) in
            normalised phase time eta in [0, 1]; phase 0 forward, 1 backward.
        phase_time: ``[B]`` duration of one scaled phase, sigma * T_h [s].
        sigma: ``[B]`` time-scaling factor (>= 1; 1 for rows rejected before it is known).
        feasible: ``[B]`` bool.
        reason: ``[B]`` int64 :class:`PlanStatus` codes.
        safe: False if planned with ``PlannerConfig(safe=False)``: not for hardware.
        time_requested: ``[B]`` the action's hitting time T_h [s]; the swing reaches the
            hit at :attr:`t_hit` = sigma * T_h instead.
        vel_requested: ``[B, 3]`` the action's racket velocity v_h, world frame [m/s].
        hit_vel: ``[B, 3]`` racket-centre velocity the plan executes at the hit, world frame
            [m/s]: J(q_hit) qd_hit / sigma (eq. 5's least-squares fit of v_h inside the
            joint speed box, slowed by sigma); zeros if infeasible.

    A plan is "feasible" also when sigma is large: the paper's planner slows the whole swing
    down rather than refuse it, so the racket arrives late and slow (compare :attr:`t_hit`
    with :attr:`time_requested`, :attr:`hit_vel` with :attr:`vel_requested`);
    ``PlannerConfig.max_sigma`` refuses such plans (``PlanStatus.SIGMA_TOO_LARGE``).
    """

    q_init: torch.Tensor
    q_hit: torch.Tensor
    qd_hit: torch.Tensor
    coeffs: torch.Tensor
    phase_time: torch.Tensor
    sigma: torch.Tensor
    feasible: torch.Tensor
    reason: torch.Tensor
    safe: bool = True
    time_requested: torch.Tensor | None = None
    vel_requested: torch.Tensor | None = None
    hit_vel: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        return self.q_init.shape[0]

    @property
    def t_hit(self) -> torch.Tensor:
        """``[B]`` time of the hit after scaling, sigma * T_h [s] (0 if infeasible)."""
        return torch.where(self.feasible, self.phase_time, torch.zeros_like(self.phase_time))

    @property
    def duration(self) -> torch.Tensor:
        """``[B]`` duration of the whole swing, forward plus backward [s] (0 if infeasible)."""
        return 2.0 * self.t_hit

    def select(self, rows: slice | torch.Tensor) -> SwingPlan:
        """The plan of some rows (a slice, an index tensor or a bool mask over the batch)."""
        fields_ = ("q_init", "q_hit", "qd_hit", "coeffs", "phase_time", "sigma", "feasible")
        extra = ("time_requested", "vel_requested", "hit_vel")
        return SwingPlan(
            *(getattr(self, f)[rows] for f in fields_),
            reason=self.reason[rows],
            safe=self.safe,
            **{f: None if getattr(self, f) is None else getattr(self, f)[rows] for f in extra},
        )

    def reason_names(self) -> list[str]:
        """Readable :class:`PlanStatus` name of every row."""
        return [PlanStatus.name_of(c) for c in self.reason.tolist()]

    def sample(self, t: torch.Tensor, derivatives: int = 2) -> tuple[torch.Tensor, ...]:
        """Joint states at absolute times ``t [N]`` (or ``[B, N]``) since plan start.

        Returns ``(q, qd, qdd)``, each ``[B, N, 6]`` (rad, rad/s, rad/s^2); with
        ``derivatives`` 1 only ``(q, qd)``, with 0 only ``(q,)`` (cheaper).
        Before 0 and after the end the arm holds ``q_init`` at rest.
        """
        if derivatives not in (0, 1, 2):
            raise ValueError(f"derivatives must be 0, 1 or 2, got {derivatives!r}")
        t = torch.as_tensor(t, dtype=self.coeffs.dtype, device=self.coeffs.device)
        if t.ndim == 1:
            t = t.expand(self.batch_size, -1)
        if t.ndim != 2 or t.shape[0] != self.batch_size:
            raise ValueError(f"t must be [N] or [{self.batch_size}, N], got {tuple(t.shape)}")
        Tp = torch.where(self.feasible, self.phase_time, torch.ones_like(self.phase_time))
        s = t / Tp.unsqueeze(-1)  # in units of one phase
        backward = (s >= 1.0).unsqueeze(-1)  # [B, N, 1]
        eta = torch.where(s >= 1.0, s - 1.0, s).clamp(0.0, 1.0)
        moving = ((s >= 0.0) & (s <= 2.0) & self.feasible.unsqueeze(-1)).unsqueeze(-1)
        # The polynomials as (power basis [B, N, 6]) @ (coefficients [B, 6, 6]) per phase,
        # one batched product each, and one phase kept per sample: several times cheaper
        # than Horner on per-sample coefficients at a few hundred samples.
        powers = [torch.ones_like(eta), eta]
        for _ in range(4):
            powers.append(powers[-1] * eta)
        fwd, bwd = self.coeffs[:, 0].transpose(1, 2), self.coeffs[:, 1].transpose(1, 2)
        zero = torch.zeros_like(eta)
        out = []
        for d in range(derivatives + 1):
            # d-th derivative of eta^k: k (k-1) ... (k-d+1) eta^(k-d), per phase time^d.
            basis = torch.stack(
                [zero] * d + [math.perm(k, d) * powers[k - d] for k in range(d, 6)], -1
            )
            if d:
                basis = basis / Tp.view(-1, 1, 1) ** d
            val = torch.where(backward, torch.bmm(basis, bwd), torch.bmm(basis, fwd))
            rest = self.q_init.unsqueeze(1) if d == 0 else val.new_zeros(())
            out.append(torch.where(moving, val, rest))
        return tuple(out)

    def waypoints(self, rate: float = 200.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The plan as waypoints for the hardware controller (200 Hz interpolation mode).

        Returns ``(t [N], q [B, N, 6], qd [B, N, 6])`` from 0 to the longest
        duration in the batch (inclusive); rows that end earlier hold ``q_init``.
        """
        if not rate > 0:
            raise ValueError(f"rate must be > 0, got {rate}")
        end = float(self.duration.max()) if self.batch_size else 0.0
        n = int(math.ceil(end * rate - 1e-9)) + 1
        t = torch.arange(n, dtype=self.coeffs.dtype, device=self.coeffs.device) / rate
        q, qd = self.sample(t, derivatives=1)
        return t, q, qd


def _check_inputs(arm: Arm, q_init: torch.Tensor, action: HitAction) -> None:
    if not isinstance(arm, Arm):
        raise ValueError(f"arm must be a ttrl.kinematics.Arm, got {type(arm).__name__}")
    if not isinstance(action, HitAction):
        raise ValueError(f"action must be a HitAction, got {type(action).__name__}")
    if not isinstance(q_init, torch.Tensor) or not q_init.is_floating_point():
        raise ValueError("q_init must be a floating-point torch.Tensor")
    B = action.batch_size
    if tuple(q_init.shape) != (B, arm.n_joints):
        raise ValueError(f"q_init must be [{B}, {arm.n_joints}], got {tuple(q_init.shape)}")


class _ArmTensors(NamedTuple):
    """Per-arm constants of :func:`plan_swing` on one device, float64 (cached)."""

    lo: torch.Tensor  # [n] lower joint limits [rad]
    hi: torch.Tensor  # [n] upper joint limits [rad]
    vlim: torch.Tensor  # [n] joint speed limits [rad/s]
    home: torch.Tensor  # [n] rest configuration [rad]
    base_pos: torch.Tensor  # [3] base origin in the world frame [m]
    base_rot: torch.Tensor  # [3, 3] base orientation in the world frame
    rotated: bool  # base_rot is not the identity
    neg_vlim: torch.Tensor  # [n] -vlim
    alim: torch.Tensor | None  # [n] the motors' acceleration limits [rad/s^2]; None: unknown


_WEIGHTS: dict[tuple, torch.Tensor] = {}


def _weights(weights: tuple[float, ...], dev: torch.device) -> torch.Tensor:
    """Eq. (5)'s diagonal W as a cached ``[6, 1]`` float64 column (built outside inference
    mode)."""
    key = (tuple(weights), str(dev))
    if key not in _WEIGHTS:
        with torch.inference_mode(False):
            _WEIGHTS[key] = torch.tensor(weights, dtype=_DTYPE, device=dev).unsqueeze(-1)
    return _WEIGHTS[key]


_ARM_TENSORS: weakref.WeakKeyDictionary[Arm, dict[str, _ArmTensors]] = weakref.WeakKeyDictionary()


def _arm_tensors(arm: Arm, dev: torch.device) -> _ArmTensors:
    """Cached :class:`_ArmTensors` of ``arm`` on ``dev`` (built outside inference mode)."""
    per_dev = _ARM_TENSORS.setdefault(arm, {})
    key = str(dev)
    if key not in per_dev:
        with torch.inference_mode(False):
            qlim = arm.position_limits.to(dev, _DTYPE)
            base_pos, base_rot = (x.to(dev, _DTYPE) for x in arm.base_pose)
            eye = torch.eye(3, dtype=_DTYPE, device=dev)
            acc = arm.acceleration_limits
            per_dev[key] = _ArmTensors(
                qlim[:, 0].clone(),
                qlim[:, 1].clone(),
                arm.velocity_limits.to(dev, _DTYPE),
                arm.home.to(dev, _DTYPE),
                base_pos,
                base_rot,
                not bool((base_rot == eye).all()),
                -arm.velocity_limits.to(dev, _DTYPE),
                None if acc is None else acc.to(dev, _DTYPE),
            )
    return per_dev[key]


class _Reasons:
    """The failed checks of a batch in the order they ran; the first failed one is a row's
    reason. Stacked once when asked (each check costs no torch call here: at B = 1 the
    planner's time is its number of torch calls)."""

    def __init__(self) -> None:
        self.masks: list[torch.Tensor] = []
        self.codes: list[int] = []

    def fail(self, mask: torch.Tensor, code: PlanStatus) -> None:
        """Rows of ``mask [B]`` fail with ``code`` (unless an earlier check failed them)."""
        self.masks.append(mask)
        self.codes.append(int(code))

    def ok(self, B: int, dev: torch.device) -> torch.Tensor:
        """``[B]`` bool: no check failed."""
        if not self.masks:
            return torch.ones(B, dtype=torch.bool, device=dev)
        return ~torch.stack(self.masks).any(0)

    def reason(self, B: int, dev: torch.device) -> torch.Tensor:
        """``[B]`` int64 :class:`PlanStatus` codes (the first failed check; 0 if none)."""
        if not self.masks:
            return torch.zeros(B, dtype=torch.long, device=dev)
        failed = torch.stack(self.masks)  # [K, B]
        first = failed.to(torch.uint8).argmax(0)  # argmax returns the first maximum
        codes = torch.tensor(self.codes, device=dev)[first]
        return torch.where(failed.any(0), codes, 0)


def plan_swing(
    arm: Arm,
    q_init: torch.Tensor,
    action: HitAction,
    config: PlannerConfig | None = None,
    q_hit: torch.Tensor | None = None,
) -> SwingPlan:
    """Plan a safe swing for every row of ``action`` (section III-D).

    Args:
        arm: the robot (:class:`ttrl.kinematics.Arm`).
        q_init: ``[B, 6]`` current joint configuration [rad]; the swing starts
            and ends there at rest.
        action: the hitting action, world frame (:class:`HitAction`).
        config: planner settings; the paper's values when None.
        q_hit: ``[B, 6]`` joint solutions of the hit poses (eq. 4) the caller has already
            solved (the model-based agent's spin choice solves them), NaN where it has none.
            A row whose ``q_hit`` passes the IK's own convergence test for its pose (the IK
            run for zero updates from it) skips eq. (4)'s IK; the others are solved from
            ``q_init`` as without it. A solution from the IK the planner would run returns
            the same plan.

    Returns:
        A :class:`SwingPlan` in float64 on ``q_init``'s device. Rows that fail
        a check are infeasible with a reason and do not move.

    Raises:
        ValueError: on wrong types or shapes (never for bad values inside a batch).
    """
    cfg = config if config is not None else PlannerConfig()
    _check_inputs(arm, q_init, action)
    if q_hit is not None and (
        not isinstance(q_hit, torch.Tensor) or tuple(q_hit.shape) != tuple(q_init.shape)
    ):
        got = tuple(q_hit.shape) if isinstance(q_hit, torch.Tensor) else type(q_hit).__name__
        raise ValueError(f"q_hit must be a tensor of shape {tuple(q_init.shape)}, got {got}")
    # Inference mode: at B = 1 the planner is bound by per-call overhead, ~10 % lower there.
    # Every cache filled on the way is built outside it (Arm, the FK kernel constants, _arm_tensors,
    # _check_geometry, _swept_constants), and the plan's tensors are copied out of it, so
    # callers get normal tensors.
    with torch.inference_mode():
        plan = _plan_swing(arm, q_init, action, cfg, q_hit)
    return SwingPlan(
        q_init=plan.q_init.clone(),
        q_hit=plan.q_hit.clone(),
        qd_hit=plan.qd_hit.clone(),
        coeffs=plan.coeffs.clone(),
        phase_time=plan.phase_time.clone(),
        sigma=plan.sigma.clone(),
        feasible=plan.feasible.clone(),
        reason=plan.reason.clone(),
        safe=plan.safe,
        time_requested=action.time.to(plan.sigma).clone(),
        vel_requested=action.vel.to(plan.sigma).clone(),
        hit_vel=None if plan.hit_vel is None else plan.hit_vel.clone(),
    )


def _plan_swing(
    arm: Arm,
    q_init: torch.Tensor,
    action: HitAction,
    cfg: PlannerConfig,
    q_given: torch.Tensor | None = None,
) -> SwingPlan:
    """:func:`plan_swing` after the input checks (run in inference mode)."""
    dev = q_init.device
    B, n = action.batch_size, arm.n_joints
    k = _arm_tensors(arm, dev)
    q0 = q_init.to(_DTYPE)
    pos, rpy = action.pos.to(dev, _DTYPE), action.rpy.to(dev, _DTYPE)
    vel, T = action.vel.to(dev, _DTYPE), action.time.to(dev, _DTYPE)
    checks = _Reasons()
    fail = checks.fail

    finite = torch.cat([pos, rpy, vel, T.unsqueeze(-1), q0], -1).isfinite().all(-1)
    t_ok = (T >= cfg.min_hit_time) & (T <= cfg.max_hit_time)
    q_ok = ((q0 >= k.lo) & (q0 <= k.hi)).all(-1)
    good = finite & t_ok & q_ok
    if not bool(good.all()):
        fail(~finite, PlanStatus.NON_FINITE_INPUT)
        fail(~t_ok, PlanStatus.BAD_HIT_TIME)
        fail(~q_ok, PlanStatus.INVALID_Q_INIT)
        # Rows already rejected get a harmless placeholder so no NaN spreads.
        bad = ~good
        home = k.home.expand(B, n)
        q0 = torch.where(bad.unsqueeze(-1) & ~q_ok.unsqueeze(-1) | ~q0.isfinite(), home, q0)
        p_home, r_home = arm.fk_world(q0)
        pos = torch.where(bad.unsqueeze(-1), p_home, pos)
        rpy = torch.where(bad.unsqueeze(-1), matrix_to_rpy(r_home), rpy)
        vel = torch.where(bad.unsqueeze(-1), torch.zeros_like(vel), vel)
        T = torch.where(bad, torch.ones_like(T), T)

    if cfg.safe:
        fail(pos[:, 2] < cfg.table.height + cfg.min_hit_height, PlanStatus.TOO_LOW)
        dist = torch.linalg.vector_norm(pos - k.base_pos, dim=-1)
        fail(dist > cfg.max_reach, PlanStatus.OUT_OF_REACH)

    # Eq. (4): hit pose (world frame) by IK, warm-started from q_init; only for rows not
    # refused yet (an out-of-reach target would otherwise pay for every IK restart).
    live = checks.ok(B, dev)
    q_hit, ik_ok = q0, live
    if q_given is not None:
        # The caller's solutions, accepted by the IK's own test (zero updates from them).
        given = q_given.to(dev, _DTYPE)
        has = live & given.isfinite().all(-1)
        if bool(has.any()):
            seed = torch.where(has.unsqueeze(-1), given, q0)
            q_chk, conv = arm.ik_world(pos, rpy, seed, max_iters=0)
            use = has & conv
            q_hit = torch.where(use.unsqueeze(-1), q_chk, q0)
            live = live & ~use
    if bool(live.any()):
        ik_opts = dict(
            max_iters=cfg.ik_max_iters,
            restarts=cfg.ik_retries,
            restart_iters=cfg.ik_restart_iters,
        )
        if bool(live.all()):
            q_hit, ik_ok = arm.ik_world(pos, rpy, q0, **ik_opts)
        else:
            rows = live.nonzero().squeeze(-1)
            q_live, ok_live = arm.ik_world(pos[rows], rpy[rows], q0[rows], **ik_opts)
            q_hit = q_hit.index_copy(0, rows, q_live)  # refused rows: q_init, in limits
            ik_ok = ik_ok & ~live | torch.zeros_like(live).index_copy(0, rows, ok_live)
    fail(~ik_ok, PlanStatus.IK_FAILED)

    # Eq. (5): min 0.5 ||W (J qd - [v_h, 0])||^2 s.t. |qd| <= qd_M.
    _, _, J = arm.fk_jacobian(q_hit)  # closed-form DH: same J as arm.jacobian, fewer ops
    v_b = vel @ k.base_rot if k.rotated else vel  # R_wb^T v, row vectors
    w = _weights(cfg.weights, dev)  # [6, 1]
    target = torch.cat([v_b * w[:3, 0], torch.zeros_like(v_b)], -1)  # W [v_h, 0]
    qd_hit, lsq_ok = solve_box_lsq(w * J, target, k.neg_vlim, k.vlim)
    fail(~lsq_ok, PlanStatus.VELOCITY_SOLVE_FAILED)

    # Eq. (6) with Table I: forward q_init -> q_hit, backward q_hit -> q_init, each T_h long.
    Tb = T.unsqueeze(-1)
    travel = q_hit - q0
    v_eta = qd_hit * Tb  # hit velocity in phase-time units
    coeffs = table1_coefficients(q0, travel, v_eta)  # [B, 2, 6, 6]

    # Section III-D-2: sigma from the exact largest |qd| of both phases (closed form: the
    # backward phase is the forward shape reflected in time with the hit velocity negated).
    v_phases = torch.stack([v_eta, -v_eta], 1)  # [B, 2, 6]
    dq_max, f_min, f_max, ddq_max = rest_start_extrema(travel.unsqueeze(1), v_phases)
    speed = dq_max.amax(1) / Tb  # [B, 6] rad/s
    sigma = (speed / k.vlim).amax(-1).clamp_min(1.0)
    if k.alim is not None:
        # Beyond the paper (an arm whose motors' acceleration limits are known): scaling
        # time by sigma divides the accelerations by sigma^2 (ddq_max: exact extrema).
        sigma = torch.maximum(sigma, accel_limited_time(ddq_max.amax(1), k.alim) / T)
    if not cfg.safe:
        sigma = torch.ones_like(sigma)
    if cfg.max_sigma < math.inf:
        fail(sigma > cfg.max_sigma, PlanStatus.SIGMA_TOO_LARGE)

    phase_time = sigma * T
    # Beyond the paper: joint position limits over the whole motion (exactly) and the
    # swept clearance checks. The "no safety" planner skips them too: its plans go to the
    # arm as they are, where a joint stops at its limit and a racket or link that reaches
    # the table crashes (the simulators' execution model), as on the paper's real arm.
    if cfg.safe:
        inside = (q0 + f_min.amin(1) >= k.lo) & (q0 + f_max.amax(1) <= k.hi)
        fail(~inside.all(-1), PlanStatus.JOINT_LIMIT)
        active = checks.ok(B, dev)
        code = _swept_checks(arm, q0, travel, v_phases, ddq_max, phase_time, cfg, active)
        fail(code == 1, PlanStatus.TABLE_COLLISION)
        fail(code == 2, PlanStatus.BASE_COLLISION)

    feasible = checks.ok(B, dev)
    sigma = torch.where(sigma.isfinite(), sigma, torch.ones_like(sigma))
    # The executed racket velocity at the hit: J qd_hit (base frame) slowed by sigma.
    lin = (J[:, :3, :] @ qd_hit.unsqueeze(-1)).squeeze(-1) / sigma.unsqueeze(-1)
    hit_vel = lin @ k.base_rot.transpose(-1, -2) if k.rotated else lin  # R_wb v, row vectors
    if bool(feasible.all()):  # the common case: no row to hold (and q_init was valid)
        reason = torch.zeros(B, dtype=torch.long, device=dev)
        args = (q0, q_hit, qd_hit, coeffs, phase_time, sigma, feasible, reason, cfg.safe)
        return SwingPlan(*args, hit_vel=hit_vel)
    reason = checks.reason(B, dev)
    # Infeasible rows: a constant polynomial at q_init (stay where you are); a row whose
    # q_init was not finite keeps it (NaN), never a made-up start such as the home pose.
    q_start = q_init.to(_DTYPE)
    q_start = torch.where(q_start.isfinite().all(-1, keepdim=True), q_start, math.nan)
    hold = torch.zeros_like(coeffs)
    hold[..., 0] = q_start.unsqueeze(1)
    f4 = feasible[:, None, None, None]
    return SwingPlan(
        q_init=q_start,
        q_hit=torch.where(feasible.unsqueeze(-1), q_hit, q_start),
        qd_hit=torch.where(feasible.unsqueeze(-1), qd_hit, torch.zeros_like(qd_hit)),
        coeffs=torch.where(f4, coeffs, hold),
        phase_time=torch.where(feasible, phase_time, torch.zeros_like(phase_time)),
        sigma=sigma,
        feasible=feasible,
        reason=reason,
        safe=cfg.safe,
        hit_vel=torch.where(feasible.unsqueeze(-1), hit_vel, torch.zeros_like(hit_vel)),
    )


def _box_excess_sq(x, y, z, centre, half_x, half_y, top) -> torch.Tensor:
    """Squared distance of points ``(x, y, z)`` (each ``[...]``) to the box
    |x - cx| <= hx, |y - cy| <= hy, z <= top, open below (the table's footprint from the
    floor up); 0 inside. Sizes are floats or tensors broadcasting against ``x``.

    Squared, so the checks compare ``excess <= margin^2`` without a square root; in-place
    ops on fresh tensors (this runs on [17, <= 8192] chunks, ~30k samples per B = 1024 call).
    """
    ex = (x - centre[0]).abs_().sub_(half_x).clamp_min_(0.0).square_()
    ey = (y - centre[1]).abs_().sub_(half_y).clamp_min_(0.0).square_()
    return ex.add_(ey).add_((z - top).clamp_min_(0.0).square_())


def _cylinder_excess_sq(x, y, z, radius, top) -> torch.Tensor:
    """Squared distance of points ``(x, y, z)`` (each ``[...]``) to the z-axis cylinder
    rho <= r, z <= top, open below (the base column); 0 inside. ``radius`` and ``top``
    are floats or tensors broadcasting against ``x``."""
    er = torch.hypot(x, y).sub_(radius).clamp_min_(0.0).square_()
    return er.add_((z - top).clamp_min_(0.0).square_())


def _any0(mask: torch.Tensor) -> torch.Tensor:
    """``mask.any(0)`` for a bool ``[P, M]`` mask, as the largest byte over dim 0: the same
    result, ~40x faster on the swept checks' ``[17, 8192]`` masks than ``any`` (a slow
    reduction over a leading dim here)."""
    if mask.shape[0] == 0:  # amax needs a non-empty dim
        return mask.any(0)
    return mask.view(torch.uint8).amax(0).view(torch.bool)


def _joint_travel_bound(dq: torch.Tensor, acc: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """Largest joint travel ``[M, n]`` within ``half`` ``[M]`` (eta) of a sample: ``|q'(eta0)| h +
    max|q''| h^2 / 2`` (Taylor with the phase's exact largest ``|q''|``, ``acc [M, n]``), a
    bound on the path length ``int |q'|`` over the interval, not only on ``|q - q(eta0)|``."""
    h = half.unsqueeze(-1)
    return torch.addcmul(dq * h, acc, 0.5 * h * h)


# Spacing of the check points along each link [m]: a point between two checks is
# at most this far from one, which the clearances (>= 5 cm) must absorb.
_LINK_SPACING = 0.10
# The swept checks' geometry (link points, distances, margins) runs in float32: it is
# memory bound, and float32 halves the traffic (~25 % faster at B = 1024). The float32
# points are within 4e-7 m of the float64 ones over 1e5 random configurations (a rounding
# bound for ~20 ops on lengths <= 3 m is ~1e-5 m; tests/planning/test_swing_clearance.py
# checks < 1e-5), so every margin is widened by _GEOMETRY_SLACK = 0.1 mm and a point
# inside a region is never taken as clear. Joint angles stay float64 until the points.
_GEOMETRY_DTYPE = torch.float32
_GEOMETRY_SLACK = 1e-4
# Samples per chunk of the swept checks' evaluation.
_CHUNK = 8192
# Intervals per phase at the coarsest level (12 was the fastest of 8..20 at B = 1024).
_K0 = 12


_GEOMETRY: weakref.WeakKeyDictionary[Arm, tuple[torch.Tensor, ...]] = weakref.WeakKeyDictionary()


def _check_geometry(arm: Arm) -> tuple[torch.Tensor, ...]:
    """Cached :func:`_make_check_geometry` (it depends on the arm only)."""
    if arm not in _GEOMETRY:
        _GEOMETRY[arm] = _make_check_geometry(arm)
    return _GEOMETRY[arm]


def _make_check_geometry(arm: Arm) -> tuple[torch.Tensor, ...]:
    """Points of the arm the swept checks watch, as convex combinations of link points.

    ``arm.link_points(q)`` gives the origins of DH frames 1..n and the racket
    centre; every segment between consecutive ones is sampled every
    ``_LINK_SPACING`` m. A fixed convex combination of two points moves with the same
    combination of their velocities (velocity is linear in the weights), so its speed
    bound is the same combination of their lever bounds.

    Returns:
        ``(weights [P, n + 1], levers [P, n], is_racket [P] bool, near_base [P] bool)``;
        ``near_base`` is False for the shoulder and the upper arm, which hang on the base
        column by construction and are not checked against it; the ``near_base`` False
        points come first, so the checked ones are one trailing slice.
    """
    q_home = arm.home.to(_DTYPE).unsqueeze(0)
    lp = arm.link_points(q_home)[0]  # [n + 1, 3]
    n_pts = lp.shape[0]
    rows, racket, near = [torch.eye(n_pts, dtype=_DTYPE)], [False] * n_pts, [True] * n_pts
    racket[-1] = True
    near[0] = False
    for k in range(n_pts - 1):
        length = float((lp[k + 1] - lp[k]).norm())
        m = int(length // _LINK_SPACING)
        for j in range(1, m + 1):
            lam = j / (m + 1)
            w = torch.zeros(n_pts, dtype=_DTYPE)
            w[k], w[k + 1] = 1.0 - lam, lam
            rows.append(w.unsqueeze(0))
            racket.append(False)
            near.append(k > 0)
    weights = torch.cat(rows, 0)
    # The points not checked against the base come first, so the others are one slice.
    order = torch.argsort(torch.tensor(near, dtype=torch.long), stable=True)
    weights = weights[order]
    levers = weights @ arm.lever_bounds().to(_DTYPE)
    return weights, levers, torch.tensor(racket)[order], torch.tensor(near)[order]


class _SweptConstants(NamedTuple):
    """What :func:`_swept_checks` derives from the arm and the config alone (cached)."""

    weights: torch.Tensor  # [P, n + 1] link-point combinations (geometry dtype)
    levers: torch.Tensor  # [P, n] their lever bounds [m]
    n_pts: int
    first_near: int  # first point checked against the base column
    half_x: torch.Tensor  # [P, 1] table half length grown per point [m]
    half_y: torch.Tensor  # [P, 1] table half width grown per point [m]
    table_top: torch.Tensor  # [P, 1] keep-out top per point, world z [m]
    table_top_b: torch.Tensor  # [P, 1] the same in the base frame [m]
    table_centre: list[float]  # table centre (x, y) in the base frame [m]
    base_r: torch.Tensor  # [P_near, 1] base keep-out radius per point [m]
    base_pos: torch.Tensor  # [3] base origin, world frame (geometry dtype)
    base_rot: torch.Tensor  # [3, 3] base orientation, world frame (geometry dtype)
    rotated: bool
    offs: torch.Tensor  # [4] children's centres in units of the parent's half-width
    phase0: torch.Tensor  # [2 k0] phase index of each first-level interval of a row
    eta0: torch.Tensor  # [2 k0] centre of each first-level interval of a row
    first_shape: tuple[torch.Tensor, ...]  # rest_shape at the first-level centres, [1,1,k0,1]


_SWEPT: weakref.WeakKeyDictionary[Arm, dict[tuple, _SweptConstants]] = weakref.WeakKeyDictionary()


def _swept_constants(arm: Arm, cfg: PlannerConfig, dev: torch.device) -> _SweptConstants:
    """Cached :class:`_SweptConstants` per arm, device and the config values they use."""
    tb = cfg.table
    key = (
        str(dev),
        tb.height,
        tb.length,
        tb.width,
        cfg.table_clearance,
        cfg.link_clearance,
        cfg.base_radius,
        cfg.base_height,
    )
    per_arm = _SWEPT.setdefault(arm, {})
    if key not in per_arm:
        with torch.inference_mode(False):  # a cache: built outside inference mode
            per_arm[key] = _make_swept_constants(arm, cfg, dev)
    return per_arm[key]


def _make_swept_constants(arm: Arm, cfg: PlannerConfig, dev: torch.device) -> _SweptConstants:
    """:func:`_swept_constants`, uncached."""
    geo = _GEOMETRY_DTYPE
    weights, levers, is_racket, near_base = _check_geometry(arm)
    weights, levers = weights.to(dev, geo), levers.to(dev, geo)
    is_racket, near_base = is_racket.to(dev), near_base.to(dev)
    first_near = int(near_base.long().argmax())
    table = cfg.table
    r_rack = arm.racket_radius
    # Per checked point, as [P, 1] columns against [P, M] coordinates.
    grow = torch.where(is_racket, r_rack, cfg.link_clearance).to(geo).unsqueeze(-1)
    clear = torch.where(is_racket, cfg.table_clearance, cfg.link_clearance).to(_DTYPE)
    table_top = table.height + clear.unsqueeze(-1)
    base_r = torch.where(is_racket, cfg.base_radius + r_rack, cfg.base_radius).to(geo)
    base_pos, base_rot = (x.to(dev, _DTYPE) for x in arm.base_pose)
    rotated = not bool((base_rot == torch.eye(3, dtype=_DTYPE, device=dev)).all())
    k0 = _K0
    centre = (torch.arange(k0, dtype=_DTYPE, device=dev) + 0.5) / k0
    return _SweptConstants(
        weights=weights,
        levers=levers,
        n_pts=weights.shape[0],
        first_near=first_near,
        half_x=table.half_length + grow,
        half_y=table.half_width + grow,
        table_top=table_top.to(geo),
        # Without a base rotation the table is checked in the base frame: its centre there.
        table_top_b=(table_top - base_pos[2]).to(geo),
        table_centre=(-base_pos).tolist(),
        base_r=base_r[first_near:].unsqueeze(-1),
        base_pos=base_pos.to(geo),
        base_rot=base_rot.to(geo),
        rotated=rotated,
        offs=torch.tensor([-0.75, -0.25, 0.25, 0.75], dtype=_DTYPE, device=dev),
        phase0=torch.arange(2, device=dev).repeat_interleave(k0),
        eta0=centre.repeat(2),
        first_shape=tuple(x.view(1, 1, k0, 1) for x in rest_shape(centre)),
    )


def _swept_checks(
    arm: Arm,
    q_rest: torch.Tensor,
    travel: torch.Tensor,
    v_eta: torch.Tensor,
    acc_max: torch.Tensor,
    phase_time: torch.Tensor,
    cfg: PlannerConfig,
    active: torch.Tensor,
) -> torch.Tensor:
    """Check the continuous swept motion against the table and the base column.

    Branch and bound over time intervals: an interval of half-width h (in phase
    time eta) around a sample eta0 is clear when every checked point is farther from
    its keep-out region than the most it can move in the interval,
    ``sum_j L_pj (|q_j'(eta0)| h + max|q_j''| h^2 / 2)`` (lever bounds ``L`` of
    :meth:`Arm.lever_bounds` times a Taylor bound on each joint's travel, with the
    exact largest |q''| of the phase); unclear intervals are split in four until
    they last <= 1 / (2 check_rate) s, and a row is refused when one is still unclear
    there or a sample lies inside a region. So a plan that passes is clear for the
    whole continuous motion, not only at samples. Points and distances are computed in
    float32 with every margin widened by ``_GEOMETRY_SLACK`` (far above float32's error).

    Regions (world frame): the table, a box open below over the footprint and
    ``table_clearance`` (racket centre, footprint grown by the racket radius) or
    ``link_clearance`` (arm points) above the top; the base column, a cylinder of
    ``base_radius`` (+ racket radius for the racket centre) around joint 1's axis up
    to ``base_height`` above the base origin.

    The phases are the Table I shapes: the forward phase is ``q_rest + h A(eta) + v B(eta)``
    and the backward one is ``q_rest + h A(s) - v B(s)`` at ``s = 1 - eta``
    (:func:`rest_shape`), so a sample costs two multiply-adds per joint instead of a
    quintic's Horner scheme. Both are checked in their own shape's time (eta for one, s
    for the other): the swept set and the travel bounds do not depend on the direction.

    Args:
        q_rest: ``[B, 6]`` rest configuration (start of the forward phase, end of the
            backward one) [rad].
        travel: ``[B, 6]`` joint travel to the hit, ``q_hit - q_rest`` [rad].
        v_eta: ``[B, 2, 6]`` hit velocity in phase-time units, ``+v`` for the forward and
            ``-v`` for the backward phase [rad].
        acc_max: ``[B, 2, 6]`` exact largest |d2q/deta2| per phase and joint.
        phase_time: ``[B]`` scaled phase duration [s].
        active: ``[B]`` rows to check.

    Returns:
        ``[B]`` int64: 0 clear, 1 table, 2 base.
    """
    B = q_rest.shape[0]
    dev = q_rest.device
    code = torch.zeros(B, dtype=torch.long, device=dev)
    c = _swept_constants(arm, cfg, dev)
    weights, levers, n_pts, first_near = c.weights, c.levers, c.n_pts, c.first_near
    half_x, half_y, base_r, rotated = c.half_x, c.half_y, c.base_r, c.rotated
    table_centre, table_top, table_top_b = c.table_centre, c.table_top, c.table_top_b
    base_pos_g, base_rot_g, offs = c.base_pos, c.base_rot, c.offs
    geo = _GEOMETRY_DTYPE

    all_rows = bool(active.all())
    rows = torch.arange(B, device=dev) if all_rows else active.nonzero().squeeze(-1)
    n_rows = rows.numel()
    if n_rows == 0:
        return code
    # The same first level for every batch size: a row's decision must not depend on the
    # rows planned with it.
    k0 = _K0
    row = rows.repeat_interleave(2 * k0)
    phase = c.phase0.repeat(n_rows)
    eta = c.eta0.repeat(n_rows)
    half = torch.full_like(eta, 0.5 / k0)
    finest = 0.5 / cfg.check_rate

    def joint_states(row, phase, eta):
        """``q``, ``|dq/deta|`` and the phase's ``max |d2q/deta2|`` of samples, ``[M, 6]`` each."""
        a, b, da, db = (x.unsqueeze(-1) for x in rest_shape(eta))
        h_r, v_r = travel[row], v_eta[row, phase]  # [M, 6]
        q = torch.addcmul(torch.addcmul(q_rest[row], h_r, a), v_r, b)
        dq = torch.addcmul(h_r * da, v_r, db).abs_()
        return q, dq, acc_max[row, phase]

    def first_level_states(rows):
        """:func:`joint_states` of the regular first level by broadcasting (no gathers):
        ``[R, 2, k0, 6]`` flattened in (row, phase, eta) order."""
        a, b, da, db = c.first_shape
        sel = (lambda x: x) if all_rows else (lambda x: x[rows])
        h_r = sel(travel).view(-1, 1, 1, 6)
        v_r = sel(v_eta).unsqueeze(2)  # [R, 2, 1, 6]
        q = torch.addcmul(torch.addcmul(sel(q_rest).view(-1, 1, 1, 6), h_r, a), v_r, b)
        dq = torch.addcmul(h_r * da, v_r, db).abs_()
        acc = sel(acc_max).unsqueeze(2).expand(-1, 2, k0, 6)
        return q.reshape(-1, 6), dq.reshape(-1, 6), acc.reshape(-1, 6)

    def classify(q, dq, acc, half):
        """(unsure_table, unsure_base, inside_table, inside_base) ``[M]`` of the samples."""
        M = q.shape[0]
        # Checked points, coordinate-major: [P, 3, M] in the base frame (one matmul).
        lp = arm.link_coords(q.to(geo))  # [n + 1, 3, M]
        pts_b = (weights @ lp.reshape(lp.shape[0], 3 * M)).view(n_pts, 3, M)
        xb, yb, zb = pts_b.unbind(1)  # [P, M] each
        if rotated:
            pts_w = base_rot_g @ pts_b.transpose(0, 1).reshape(3, n_pts * M)
            xw, yw, zw = (pts_w + base_pos_g.unsqueeze(-1)).view(3, n_pts, M).unbind(0)
            ex_table = _box_excess_sq(xw, yw, zw, (0.0, 0.0), half_x, half_y, table_top)
        else:
            ex_table = _box_excess_sq(xb, yb, zb, table_centre, half_x, half_y, table_top_b)
        # The points checked against the base column are the last ones (see _check_geometry).
        ex_base = _cylinder_excess_sq(
            xb[first_near:], yb[first_near:], zb[first_near:], base_r, cfg.base_height
        )  # [P_near, M]
        travel_j = _joint_travel_bound(dq, acc, half)
        # [P, M] farthest move in the interval, plus the geometry's round-off bound, squared.
        margin_sq = (levers @ travel_j.T.to(geo)).add_(_GEOMETRY_SLACK).square_()
        return (
            _any0(ex_table <= margin_sq),
            _any0(ex_base <= margin_sq[first_near:]),
            _any0(ex_table == 0),
            _any0(ex_base == 0),
        )

    first = True
    while row.numel():
        q, dq, acc = first_level_states(rows) if first else joint_states(row, phase, eta)
        first = False
        # In chunks that keep the [P, chunk] temporaries in cache (~25 % faster at B = 1024).
        M = row.numel()
        parts = (
            [
                classify(
                    q[i : i + _CHUNK], dq[i : i + _CHUNK], acc[i : i + _CHUNK], half[i : i + _CHUNK]
                )
                for i in range(0, M, _CHUNK)
            ]
            if M > _CHUNK
            else [classify(q, dq, acc, half)]
        )
        if len(parts) == 1:
            unsure_t, unsure_b, inside_t, inside_b = parts[0]
        else:
            unsure_t, unsure_b, inside_t, inside_b = (
                torch.cat(x) for x in zip(*parts, strict=True)
            )
        unsure = unsure_t | unsure_b
        if not bool(unsure.any()):  # every interval clear: done
            break
        at_finest = half * phase_time[row] <= finest
        # A sample inside a region, or an unresolved interval at the finest level, refuses the row.
        bad_t = unsure_t & (at_finest | inside_t)
        bad_b = unsure_b & (at_finest | inside_b) & ~bad_t
        code[row[bad_b]] = 2
        code[row[bad_t]] = 1
        split = unsure & ~(bad_t | bad_b)
        split &= code[row] == 0
        row, phase, eta, half = row[split], phase[split], eta[split], half[split]
        # Four children per unresolved interval.
        eta = (eta.unsqueeze(-1) + offs * half.unsqueeze(-1)).reshape(-1)
        half = (half / 4).repeat_interleave(4)
        row = row.repeat_interleave(4)
        phase = phase.repeat_interleave(4)
    return code
