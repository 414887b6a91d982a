"""The model-based agent (section III-B).

estimated ball state -> predicted trajectory -> hitting point (``select_hit_point``)
-> phi_bvp: outgoing ball velocity reaching the target in T_tgt (``ttrl.physics.solve_bvp``)
-> racket velocity and orientation by eq. (3) (:func:`ttrl.agents.racket.solve_racket_state`)
-> HitAction [p_h, phi_h, v_h, T_h].

Timing (beyond the paper, :class:`TimingConfig`): the safe planner stretches a swing whose
joints would exceed their speed limits by sigma (III-D-2), so the racket reaches p_h at
sigma * T_h, after the ball has passed (the paper's Fig. 6: the model-based return rate
falls below 10 % at sigma 1.1). The timing-aware agent (the default) plans the pipeline
above for several hitting points along the predicted trajectory, at and after the paper's
one, runs the planner on all of them (batched) and takes the closest one whose swing needs
no time scaling, so the executed swing meets the ball when and where it was planned.
``timing.aware: false`` is the paper's agent (``conf/agent/model_based_paper.yaml``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ttrl.agents.hit_point import (
    HitCandidates,
    HitPoint,
    hit_candidates,
    select_hit_point,
    spin_aware_state,
)
from ttrl.agents.racket import (
    DEFAULT_FACE_RPY,
    RacketStateBounds,
    face_matrix,
    facing_to_rpy,
    solve_racket_state,
)
from ttrl.config import structured
from ttrl.frames import rpy_to_matrix
from ttrl.kinematics import Arm
from ttrl.physics import BallModel, solve_bvp
from ttrl.physics.bvp import solve_bvp_spinning
from ttrl.planning import HitAction, PlannerConfig, plan_swing
from ttrl.planning.quintic import accel_limited_time, rest_start_extrema

__all__ = [
    "OUTCOMES",
    "Acted",
    "Decision",
    "HitPoint",
    "ModelBasedAgent",
    "ModelBasedConfig",
    "TimingConfig",
    "select_hit_point",
]

# Decision.outcome codes: the timing-aware agent's swing arrives on time at full racket speed
# (0), on time at a speed-limited fraction of it (1), on time with eq. (3)'s velocity
# shortened (2: the planner refused the added tangential velocity), late (3: no on-time swing
# found, the planner stretches it); -1: the paper's agent, which does not check.
OUTCOMES = {-1: "unchecked", 0: "full_speed", 1: "slowed", 2: "slowed_eq3", 3: "late"}

# A racket whose tangential restitutions are within this of 1 is taken as frictionless: a
# velocity dv along its face changes the ball's outgoing velocity by (1 - k_t) dv, at most
# 1 % of it (an identified K_r is 1 only up to its fit's noise).
_FRICTIONLESS_TOL = 0.01

# The env keys the agent reads (contract of ttrl.envs.TableTennisEnv): the state estimate
# b_init, bdot_init at the latest frame, the landing target and the arm's start configuration.
IN_KEYS = ("ball_pos", "ball_vel", "target", "q_init")


def _triple(name: str, value: Any) -> tuple[float, float, float]:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected 3 numbers, got {value!r}") from err
    if len(out) != 3 or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name}: expected 3 finite numbers, got {value!r}")
    return out  # type: ignore[return-value]


@dataclass(frozen=True)
class TimingConfig:
    """How the agent chooses the hitting time (beyond the paper; module docstring).

    Attributes:
        aware: True: choose among ``candidates`` hitting points the closest one (to the racket
            at ``q_init``) whose planned swing needs no time scaling (sigma <= ``max_sigma``);
            False: the paper's agent, the closest candidate whatever its sigma.
        candidates: hitting points tried per ball, in even steps of time over ``window``.
        window: (earliest, latest) candidate time as a fraction of the paper's hitting time
            relative to it (e.g. (-0.2, 0.4): from 0.8 to 1.4 times its T_h).
        bisect_steps: bisection steps of the shortened T_h (resolution ``T_h / 2^steps``).
        tangential_speed: largest racket velocity along the face added to eq. (3)'s [m/s]
            (per face axis; a frictionless racket does not pass it to the ball).
        tangential_levels: refinement levels of its 5 x 5 grid search (the step halves each).
        flight_times: T_tgt of phi_bvp tried per hitting point [s], the preferred first (a
            shorter or longer flight needs another racket velocity and orientation, whose
            swing may fit the speed limits when the configured one's does not).
        aim_offsets: landing points tried relative to the target, (dx, dy) [m], the target
            itself (0, 0) first: used only when no swing aimed at the target arrives on time
            at full speed (a ball returned off the target beats one not returned).
    """

    # The defaults are conf/agent/model_based.yaml's (tests/agents/test_model_based.py).
    aware: bool = True
    candidates: int = 1
    window: tuple[float, float] = (0.0, 0.0)
    bisect_steps: int = 14
    tangential_speed: float = 2.0
    tangential_levels: int = 4
    flight_times: tuple[float, ...] = (0.6, 0.5, 0.4)
    aim_offsets: tuple[tuple[float, float], ...] = ((0.0, 0.0), (0.0, 0.3), (0.0, -0.3))

    def __post_init__(self) -> None:
        if not (isinstance(self.candidates, int) and self.candidates >= 1):
            raise ValueError(f"timing.candidates must be an int >= 1, got {self.candidates!r}")
        lo, hi = (float(x) for x in self.window)
        if not (math.isfinite(lo) and math.isfinite(hi) and -1 < lo <= 0 <= hi):
            raise ValueError(
                f"timing.window must be (lo, hi) with -1 < lo <= 0 <= hi, got {self.window}"
            )
        object.__setattr__(self, "window", (lo, hi))
        if not (math.isfinite(self.tangential_speed) and self.tangential_speed >= 0):
            raise ValueError(f"timing.tangential_speed must be >= 0, got {self.tangential_speed}")
        if not (isinstance(self.tangential_levels, int) and self.tangential_levels >= 0):
            raise ValueError(
                f"timing.tangential_levels must be an int >= 0, got {self.tangential_levels!r}"
            )
        ft = tuple(float(x) for x in self.flight_times)
        if not ft or not all(math.isfinite(x) and x > 0 for x in ft):
            raise ValueError(f"timing.flight_times must be numbers > 0 s, got {self.flight_times}")
        object.__setattr__(self, "flight_times", ft)
        try:
            aims = tuple((float(a), float(b)) for a, b in self.aim_offsets)
        except (TypeError, ValueError) as err:
            raise ValueError(
                f"timing.aim_offsets must be (dx, dy) pairs, got {self.aim_offsets!r}"
            ) from err
        if not aims or aims[0] != (0.0, 0.0) or not all(math.isfinite(a + b) for a, b in aims):
            raise ValueError(
                "timing.aim_offsets must be finite (dx, dy) pairs starting with (0, 0), "
                f"got {self.aim_offsets!r}"
            )
        object.__setattr__(self, "aim_offsets", aims)
        if not (isinstance(self.bisect_steps, int) and self.bisect_steps >= 1):
            raise ValueError(f"timing.bisect_steps must be an int >= 1, got {self.bisect_steps!r}")


@dataclass(frozen=True)
class ModelBasedConfig:
    """Settings of the model-based agent (``conf/agent/model_based.yaml``); SI units, radians.

    Attributes:
        target_flight_time: T_tgt of phi_bvp, flight time from the hit to the landing target [s].
        bounds: box bounds and regularisation of eq. (3).
        face_rpy: world rpy of the facing frame R_face [rad] (:mod:`ttrl.agents.racket`).
        max_iter: Levenberg-Marquardt iterations of eq. (3).
        ball_model: BallModel overrides for phi_bvp and K_r; None uses the model that
            predicted the hitting point (the env's predictor), so one model serves the
            whole pipeline.
        spin_candidates: blade spins s about the normal [rad] tried after eq. (3) (beyond
            the paper). With equal tangential restitutions eq. (3) does not see the spin;
            the agent then takes the candidate whose IK solution needs the shortest swing
            (smallest ``max_j |q_j - q_init_j| / qd_max_j``). Empty: keep eq. (3)'s spin.
        horizon: T_pred, the prediction horizon of the hitting-point search [s] (III-B).
        dt: sample period of the predicted trajectory [s]: the resolution of T_h.
        timing: how the hitting time is chosen (:class:`TimingConfig`).
    """

    target_flight_time: float = 0.6
    bounds: RacketStateBounds = RacketStateBounds(
        vel_low=(-1.0, -1.5, -1.0),
        vel_high=(3.0, 1.5, 2.0),
        angle_low=(math.radians(-30.0), math.radians(-60.0), math.radians(-30.0)),
        angle_high=(math.radians(60.0), math.radians(60.0), math.radians(30.0)),
    )
    face_rpy: tuple[float, float, float] = DEFAULT_FACE_RPY
    max_iter: int = 30
    ball_model: Mapping[str, Any] | None = None
    spin_candidates: tuple[float, ...] = tuple(math.radians(v) for v in range(-90, 91, 15))
    horizon: float = 1.5
    dt: float = 0.005
    timing: TimingConfig = TimingConfig()

    def __post_init__(self) -> None:
        if not (math.isfinite(self.target_flight_time) and self.target_flight_time > 0):
            raise ValueError(f"target_flight_time must be > 0 s, got {self.target_flight_time}")
        if not (math.isfinite(self.horizon) and self.horizon > 0):
            raise ValueError(f"prediction.horizon must be > 0 s, got {self.horizon}")
        if not (math.isfinite(self.dt) and 0 < self.dt <= self.horizon):
            raise ValueError(f"prediction.dt must be in (0, horizon], got {self.dt}")
        if not (isinstance(self.max_iter, int) and self.max_iter >= 1):
            raise ValueError(f"max_iter must be an int >= 1, got {self.max_iter!r}")

    @classmethod
    def from_mapping(
        cls, cfg: Mapping[str, Any], home_rpy: tuple[float, float, float] | None = None
    ) -> ModelBasedConfig:
        """From the agent config (:class:`ttrl.agents.config.ModelBasedSettings`, or a partial
        mapping of its keys on top of its defaults; degrees where a key ends in ``_deg``);
        ``racket.face_rpy_deg: home`` takes ``home_rpy`` [rad], the arm's home racket frame."""
        from ttrl.agents.config import ModelBasedSettings

        cfg = dataclasses.asdict(structured(ModelBasedSettings, cfg, "agent"))
        r, pred, tim = cfg["racket"], cfg["prediction"], cfg["timing"]
        rad = lambda name: tuple(math.radians(v) for v in _triple(name, r[name]))  # noqa: E731
        bounds = RacketStateBounds(
            vel_low=_triple("vel_low", r["vel_low"]),
            vel_high=_triple("vel_high", r["vel_high"]),
            angle_low=rad("angle_low_deg"),
            angle_high=rad("angle_high_deg"),
            vel_reg=float(r["vel_reg"]),
            spin_reg=float(r["spin_reg"]),
        )
        face = r["face_rpy_deg"]
        if face == "home":
            if home_rpy is None:
                raise ValueError("racket.face_rpy_deg: 'home' needs the arm's home orientation")
            face_rpy = tuple(float(v) for v in home_rpy)
        else:
            face_rpy = rad("face_rpy_deg") if face is not None else DEFAULT_FACE_RPY
        try:
            aims = tuple(tuple(a) for a in tim["aim_offsets"])
        except TypeError as err:
            raise ValueError(f"timing.aim_offsets: expected (dx, dy) pairs, got {tim}") from err
        timing = TimingConfig(
            aware=tim["aware"],
            candidates=tim["candidates"],
            window=tuple(tim["window"]),  # type: ignore[arg-type]
            bisect_steps=tim["bisect_steps"],
            tangential_speed=tim["tangential_speed"],
            tangential_levels=tim["tangential_levels"],
            flight_times=tuple(tim["flight_times"]),
            aim_offsets=aims,  # type: ignore[arg-type]
        )
        ball = cfg["ball_model"]
        return cls(
            horizon=pred["horizon"],
            dt=pred["dt"],
            timing=timing,
            spin_candidates=tuple(math.radians(v) for v in cfg["spin_candidates_deg"]),
            target_flight_time=cfg["target_flight_time"],
            bounds=bounds,
            face_rpy=face_rpy,  # type: ignore[arg-type]
            max_iter=r["max_iter"],
            ball_model=dict(ball) if ball else None,
        )


@dataclass(frozen=True)
class _Options:
    """The options the timing-aware agent plans per ball: ``idx [N, K]`` trajectory sample of
    the hitting point, ``flight [K]`` T_tgt [s], ``aim [K, 2]`` landing offset [m] and
    ``rank [K]`` its preference (0: the target itself)."""

    idx: torch.Tensor
    flight: torch.Tensor
    aim: torch.Tensor
    rank: torch.Tensor

    def take(self, k: int) -> _Options:
        """The first ``k`` options."""
        return _Options(self.idx[:, :k], self.flight[:k], self.aim[:k], self.rank[:k])

    def rows(self, balls: torch.Tensor) -> _Options:
        """The options of the balls ``balls [M]``."""
        return replace(self, idx=self.idx[balls])


class Acted(NamedTuple):
    """:meth:`ModelBasedAgent.act` for N hitting points: ``action`` (HitAction of N rows),
    ``residual [N]`` eq. (3) residual [m/s], ``converged [N]`` phi_bvp converged and
    ``q_hit [N, 6]`` the IK solution of the hit pose that the spin choice found [rad] (NaN
    where it has none): :func:`ttrl.planning.plan_swing`'s ``q_hit``, so the swing's
    planning does not solve eq. (4) again."""

    action: HitAction
    residual: torch.Tensor
    converged: torch.Tensor
    q_hit: torch.Tensor


class Decision(NamedTuple):
    """The agent's answer for N balls: ``action`` (HitAction of N rows, float64),
    ``residual [N]`` eq. (3) residual [m/s], ``converged [N]`` phi_bvp converged,
    ``outcome [N]`` int64 (:data:`OUTCOMES`): how the swing meets the ball, and ``q_hit
    [N, 6]`` the hit pose's IK solution found on the way [rad] (NaN where none; pass it to
    :func:`ttrl.planning.plan_swing`)."""

    action: HitAction
    residual: torch.Tensor
    converged: torch.Tensor
    outcome: torch.Tensor
    q_hit: torch.Tensor


class ModelBasedAgent(TensorDictModuleBase):
    """Model-based agent of section III-B as a TorchRL policy module.

    Reads the env keys ``ball_state [N, 6]`` (the state estimate at the latest frame; else
    ``ball_pos [N, 3]`` and ``ball_vel [N, 3]``), ``target [N, 2]`` and ``q_init [N, 6]``
    (``TableTennisEnv``), predicts the
    ball with its own model, chooses the hitting point (:meth:`decide`) and writes
    ``action [N, 10]`` (HitAction layout, world frame, SI) plus diagnostics
    ``mb_residual [N, 1]`` (eq. 3 residual, m/s), ``mb_converged [N, 1]`` (phi_bvp
    converged) and ``mb_outcome [N, 1]`` int64 (:data:`OUTCOMES`). Rows without a valid
    hitting point get the placeholder hit (racket at rest
    position, 0.3 s) with zero racket velocity.

    Args:
        config: agent settings.
        model: the agent's ball model: prediction, phi_bvp and K_r (``config.ball_model``
            overrides it).
        arm: the robot (hitting-point reference, spin choice, planning); None only for
            :meth:`act` on given hitting points, without the spin choice.
        planner: the settings of the planner that will execute the swing (its hit-position
            checks select the candidates; the timing-aware agent runs it); default
            :class:`PlannerConfig`.
        start_delay: time from the latest frame to the start of the planned swing [s] (the
            stroke's latency); subtracted from the ball's arrival time to give T_h.
    """

    in_keys = list(IN_KEYS)
    out_keys = ["action", "mb_residual", "mb_converged", "mb_outcome"]

    def __init__(
        self,
        config: ModelBasedConfig | None = None,
        model: BallModel | None = None,
        arm: Arm | None = None,
        planner: PlannerConfig | None = None,
        start_delay: float = 0.0,
    ):
        super().__init__()
        self.arm = arm
        self.config = config if config is not None else ModelBasedConfig()
        base = model if model is not None else BallModel()
        if self.config.ball_model:
            base = replace(base, **self.config.ball_model)
        self.model = base
        self.planner = planner if planner is not None else PlannerConfig()
        if not (math.isfinite(start_delay) and start_delay >= 0):
            raise ValueError(f"start_delay must be a finite number >= 0 s, got {start_delay!r}")
        self.start_delay = float(start_delay)

    def candidates(
        self,
        ball_pos: torch.Tensor,
        ball_vel: torch.Tensor,
        q_init: torch.Tensor,
        spin: torch.Tensor | None = None,
    ) -> HitCandidates:
        """The hitting-point candidates of a batch of state estimates (times from now);
        ``spin [N, 3]``: a spin-aware model's prediction with the estimated spin."""
        if self.arm is None:
            raise ValueError("ModelBasedAgent needs an arm to choose hitting points")
        cfg = self.config
        return hit_candidates(
            ball_pos,
            ball_vel,
            self.arm,
            q_init,
            self.model,
            self.planner,
            cfg.horizon,
            cfg.dt,
            spin=spin,
        )

    def decide(
        self,
        ball_pos: torch.Tensor,
        ball_vel: torch.Tensor,
        target: torch.Tensor,
        q_init: torch.Tensor,
        spin: torch.Tensor | None = None,
    ) -> Decision:
        """The hitting action for state estimates: hitting point, then :meth:`act`.

        Args:
            ball_pos: ``[N, 3]`` estimated ball position at the latest frame, world [m].
            ball_vel: ``[N, 3]`` estimated ball velocity [m/s].
            target: ``[N, 2]`` landing target (x, y) [m].
            q_init: ``[N, 6]`` arm configuration at stroke start [rad].
            spin: ``[N, 3]`` estimated spin [rad/s] for a spin-aware model (None: spinless).

        Returns:
            :class:`Decision` (float64); ``action.time`` is T_h from the swing's start
            (``start_delay`` after the latest frame).
        """
        pos, vel = ball_pos.double(), ball_vel.double()
        q0 = q_init.double()
        cand = self.candidates(pos, vel, q0, None if spin is None else spin.double())
        first = cand.closest
        timing = self.config.timing
        # The unsafe planner never stretches a swing: nothing to be aware of, the paper's option.
        if not timing.aware or not self.planner.safe:
            action, residual, converged, q_hit = self.act(self._delayed(cand.at(first)), target, q0)
            return Decision(action, residual, converged, torch.full_like(first, -1), q_hit)
        arm = self.arm
        assert arm is not None
        flights = torch.tensor(timing.flight_times, dtype=pos.dtype, device=pos.device)
        aims = torch.tensor(timing.aim_offsets, dtype=pos.dtype, device=pos.device)
        n, kt, ka, kf = pos.shape[0], timing.candidates, aims.shape[0], flights.shape[0]
        # Candidates per ball: hitting times x landing offsets x flight times (fastest); the
        # first is the paper's (its hitting point, the target, the first flight time).
        opts = _Options(
            idx=self._candidate_indices(cand, first).repeat_interleave(ka * kf, 1),  # [N, K]
            flight=flights.repeat(kt * ka),  # [K]
            aim=aims.repeat_interleave(kf, 0).repeat(kt, 1),  # [K, 2]
            rank=torch.arange(ka, device=pos.device).repeat_interleave(kf).repeat(kt),  # [K]
        )
        target = target.double()
        return self._search(cand, torch.arange(n, device=pos.device), opts, target, q0)

    def _search(
        self,
        cand: HitCandidates,
        balls: torch.Tensor,
        opts: _Options,
        target: torch.Tensor,
        q0: torch.Tensor,
    ) -> Decision:
        """The best swing of ``opts`` for the balls ``balls [M]`` (rows of ``cand``)."""
        arm, timing = self.arm, self.config.timing
        assert arm is not None
        m, k = balls.shape[0], opts.idx.shape[1]
        idx = opts.idx
        hits = self._delayed(cand.select(balls).at(idx))
        rep = lambda x: x[balls].repeat_interleave(k, 0)  # noqa: E731
        q_rep = rep(q0)
        aim = opts.aim.repeat(m, 1)
        action, residual, converged, q_act = self.act(
            hits, rep(target) + aim, q_rep, opts.flight.repeat(m)
        )
        plan = plan_swing(arm, q_rep, action, self.planner, q_hit=q_act)
        t_ball = action.time
        vlim = arm.velocity_limits.to(t_ball)
        alim = arm.acceleration_limits
        alim = None if alim is None else alim.to(t_ball)
        travel = plan.q_hit - plan.q_init
        # A frictionless racket (equal tangential restitutions of 1) returns the ball the same
        # whatever its velocity along the face: the agent adds the tangential velocity that
        # lets the swing arrive soonest at the speed limits.
        if _frictionless(self.model.k_racket):
            dv, qd = _tangential_search(
                arm, plan.q_hit, plan.qd_hit, travel, action, vlim, alim, timing
            )
        else:
            dv, qd = torch.zeros_like(action.vel), plan.qd_hit
        # The planner stretches the swing to sigma(T) T: plan it with the T_h' <= T_h at which
        # the stretched swing reaches p_h at the ball's time T_h (at the speed-limited
        # fraction alpha = T_h' / T_h of the racket velocity); alpha = 1 needs no scaling.
        t_new, reachable = _on_time(travel, qd, t_ball, vlim, alim, timing)
        usable = (hits.valid & plan.feasible & reachable).view(m, k)
        alpha = (t_new / t_ball).view(m, k)
        dist = cand.dist[balls].gather(1, idx)
        # The paper's rule (closest to the racket) among the swings at full racket speed,
        # aimed at the target before any offset; ties (one hitting point, several flight
        # times) go to the first flight time listed. With none, the swing keeping the largest
        # fraction of its speed; with none usable, the paper's option (the first).
        full = usable & (alpha >= 1.0)
        score = torch.where(full, dist + 1e3 * opts.rank, torch.full_like(dist, math.inf))
        slow = torch.where(usable, alpha, torch.full_like(alpha, -1.0)).argmax(-1)
        best = torch.where(full.any(-1), score.argmin(-1), slow)
        found = usable.any(-1)
        best = torch.where(found, best, torch.zeros_like(best))
        rows = torch.arange(m, device=balls.device) * k + best
        t_row = t_ball[rows]
        chosen = HitAction(
            pos=action.pos[rows],
            rpy=action.rpy[rows],
            vel=action.vel[rows] + dv[rows],
            time=torch.where(found, t_new[rows], t_row),
        )
        # The planner has the last word (eq. 5's box, the swept checks of the new path): a
        # chosen swing it refuses or stretches past the ball falls back to eq. (3)'s velocity
        # shortened as above, then to the option as planned first (late by its sigma).
        # The chosen rows' hit poses are the options' (plan.q_hit solves them where feasible).
        q_rows = plan.q_hit[rows]
        check = plan_swing(arm, q0[balls], chosen, self.planner, q_hit=q_rows)
        on_time = check.feasible & (check.t_hit <= t_row + 1e-6)
        outcome = torch.where(chosen.time >= t_row, 0, 1)
        outcome = torch.where(found & on_time, outcome, 3)
        bad = found & ~on_time
        if bool(bad.any()):
            b = bad.nonzero().squeeze(-1)
            rb = rows[b]
            t_old, fits = _on_time(travel[rb], plan.qd_hit[rb], t_ball[rb], vlim, alim, timing)
            retry = HitAction(action.pos[rb], action.rpy[rb], action.vel[rb], t_old)
            again = plan_swing(arm, q0[balls[b]], retry, self.planner, q_hit=q_rows[b])
            ok = fits & again.feasible & (again.t_hit <= t_ball[rb] + 1e-6)
            chosen.vel[b] = action.vel[rb]
            chosen.time[b] = torch.where(ok, t_old, t_ball[rb])
            outcome[b] = torch.where(ok, 2, 3)
        return Decision(chosen, residual[rows], converged[rows], outcome, check.q_hit)

    def _candidate_indices(self, cand: HitCandidates, first: torch.Tensor) -> torch.Tensor:
        """``[N, Kt]`` sample indices of the candidate hitting times: even steps in time over
        ``window`` around the paper's hitting point, which comes first."""
        timing, dt = self.config.timing, self.config.dt
        k = timing.candidates
        lo, hi = timing.window
        frac = torch.linspace(lo, hi, k, dtype=cand.time.dtype, device=first.device)
        frac = frac[torch.argsort(frac.abs(), stable=True)]  # the one nearest 0 first
        off = torch.round(cand.time[first].unsqueeze(-1) * frac / dt).long()
        off[:, 0] = 0  # the paper's point itself
        return (first.unsqueeze(-1) + off).clamp(0, cand.time.shape[0] - 1)

    def _delayed(self, hit: HitPoint) -> HitPoint:
        """``hit`` with its time from the swing's start (``start_delay`` later than now)."""
        if self.start_delay == 0.0:
            return hit
        return replace(hit, time=hit.time - self.start_delay)

    def act(
        self,
        hit: HitPoint,
        target: torch.Tensor,
        q_init: torch.Tensor | None = None,
        flight_time: torch.Tensor | None = None,
    ) -> Acted:
        """The hitting action for predicted hits.

        Args:
            hit: the hitting points (``select_hit_point``), N rows.
            target: ``[N, 2]`` landing target (x, y), world frame [m]; the ball centre aims at
                z = table top + ball radius.
            q_init: ``[N, 6]`` arm configuration at stroke start [rad], for the spin choice
                (the arm's home when None).
            flight_time: ``[N]`` T_tgt per row [s]; None: ``config.target_flight_time``.

        Returns:
            :class:`Acted` ``(action, residual [N] m/s, bvp_converged [N] bool, q_hit [N, 6])``;
            computed in float64, returned in ``hit.pos``'s dtype (``q_hit`` float64).
        """
        cfg, model = self.config, self.model
        dtype = hit.pos.dtype
        p_h = hit.pos.double()
        b_h = hit.ball_vel.double()
        n = p_h.shape[0]
        if tuple(target.shape) != (n, 2):
            raise ValueError(f"target must be [{n}, 2], got {list(target.shape)}")
        z = torch.full((n, 1), model.contact_height, dtype=torch.float64, device=p_h.device)
        b_tgt = torch.cat([target.double(), z], -1)
        t_tgt = torch.full((n,), cfg.target_flight_time, dtype=torch.float64, device=p_h.device)
        if flight_time is not None:
            t_tgt = flight_time.to(t_tgt).expand(n)
        if hit.spin is not None and model.spinning and _frictionless(model.k_racket):
            # A frictionless racket returns the spin unchanged: aim the spinning return flight.
            b_out, converged = solve_bvp_spinning(p_h, b_tgt, t_tgt, model, hit.spin.double())
        else:
            b_out, converged = solve_bvp(p_h, b_tgt, t_tgt, model)
        vel, angles, residual = solve_racket_state(
            b_out, b_h, model.k_racket, cfg.bounds, cfg.face_rpy, max_iter=cfg.max_iter
        )
        k = model.k_racket
        joints = self.arm.n_joints if self.arm is not None else 6
        q_hit = torch.full((n, joints), math.nan, dtype=torch.float64, device=p_h.device)
        if self.arm is not None and cfg.spin_candidates and abs(k[0] - k[1]) <= _FRICTIONLESS_TOL:
            angles, q_hit = self._choose_spin(p_h, angles, q_init)
        rpy = facing_to_rpy(angles, face_matrix(cfg.face_rpy, angles))
        valid = hit.valid.to(p_h.device)
        vel = torch.where(valid.unsqueeze(-1), vel, torch.zeros_like(vel))
        action = HitAction(
            pos=p_h.to(dtype), rpy=rpy.to(dtype), vel=vel.to(dtype), time=hit.time.to(dtype)
        )
        return Acted(action, residual.to(dtype), converged & valid, q_hit)

    def _choose_spin(
        self, pos: torch.Tensor, angles: torch.Tensor, q_init: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Facing angles [N, 3] with the spin of ``config.spin_candidates`` that needs the
        shortest swing from ``q_init`` (rows where no candidate's IK converges keep theirs),
        and that candidate's IK solution ``[N, n]`` (NaN for those rows)."""
        arm, cfg = self.arm, self.config
        assert arm is not None
        n, c = pos.shape[0], len(cfg.spin_candidates)
        spins = torch.tensor(cfg.spin_candidates, dtype=angles.dtype, device=angles.device)
        cand = angles.unsqueeze(0).repeat(c, 1, 1)
        cand[..., 2] = spins[:, None]
        cand = cand.reshape(c * n, 3)
        q0 = arm.home.to(angles) if q_init is None else q_init.to(angles)
        q0 = q0.expand(n, arm.n_joints).repeat(c, 1)
        rpy = facing_to_rpy(cand, face_matrix(cfg.face_rpy, cand))
        q, ok = arm.ik_world(pos.repeat(c, 1), rpy, q0)
        vlim = arm.velocity_limits.to(angles)
        cost = ((q - q0).abs() / vlim).amax(-1).masked_fill(~ok, float("inf")).view(c, n)
        best = cost.argmin(0)
        found = torch.isfinite(cost.min(0).values)
        rows = torch.arange(n, device=angles.device)
        chosen = cand.view(c, n, 3)[best, rows]
        q_best = q.view(c, n, -1)[best, rows].to(torch.float64)
        q_best = torch.where(found.unsqueeze(-1), q_best, torch.full_like(q_best, math.nan))
        return torch.where(found.unsqueeze(-1), chosen, angles), q_best

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        q_init = tensordict.get("q_init")
        dtype = tensordict.get("ball_pos").dtype
        state = tensordict.get("ball_state", None)  # the unrounded float64 estimate
        if state is None:
            state = torch.cat([tensordict.get("ball_pos"), tensordict.get("ball_vel")], -1)
        spin = None
        if self.model.spinning and "ball_obs" in tensordict.keys():
            # A spin-aware model: the state and spin estimated from the frames (hit_point.py).
            p, v, spin, _ = spin_aware_state(
                tensordict.get("ball_obs_t"), tensordict.get("ball_obs"), self.model
            )
            state = torch.cat([p, v], -1)
        out = self.decide(state[:, :3], state[:, 3:], tensordict.get("target"), q_init, spin)
        tensordict.set("action", out.action.to_tensor().to(dtype))
        tensordict.set("mb_residual", out.residual.to(dtype).unsqueeze(-1))
        tensordict.set("mb_converged", out.converged.unsqueeze(-1))
        tensordict.set("mb_outcome", out.outcome.unsqueeze(-1))
        return tensordict


def _frictionless(k_r: tuple[float, float, float]) -> bool:
    """Whether a racket of restitutions ``k_r`` has equal tangential entries of 1 (within
    ``_FRICTIONLESS_TOL``): no tangential impulse, so the ball keeps its spin too."""
    return max(abs(k_r[0] - 1.0), abs(k_r[1] - 1.0)) <= _FRICTIONLESS_TOL


def _scaled_arrival(
    travel: torch.Tensor,
    qd_hit: torch.Tensor,
    t_h: torch.Tensor,
    vlim: torch.Tensor,
    alim: torch.Tensor | None = None,
) -> torch.Tensor:
    """``[B]`` time at which the safe planner's stretched swing reaches the hit, sigma * T_h
    (III-D-2: sigma from the exact largest joint speed of both quintic phases, Table I, and
    with known acceleration limits ``alim [n]`` [rad/s^2] their largest accelerations).

    ``travel [B, n]`` = q_hit - q_init [rad], ``qd_hit [B, n]`` eq. (5)'s hit velocity [rad/s],
    ``t_h [B]`` the planned T_h [s], ``vlim [n]`` [rad/s]. sigma * T_h = max(T_h, max_j
    max|F_j'| / qd_M_j, sqrt(max_j max|F_j''| / A_j)) with F in phase time, so it needs no
    division by T_h (:func:`~ttrl.planning.quintic.accel_limited_time`).
    """
    v = qd_hit * t_h.unsqueeze(-1)
    ext = rest_start_extrema(travel.unsqueeze(1), torch.stack([v, -v], 1))  # each [B, 2, n]
    arrival = torch.maximum(t_h, (ext[0].amax(1) / vlim).amax(-1))
    if alim is not None:
        arrival = torch.maximum(arrival, accel_limited_time(ext[3].amax(1), alim))
    return arrival


def _on_time(
    travel: torch.Tensor,
    qd_hit: torch.Tensor,
    t_ball: torch.Tensor,
    vlim: torch.Tensor,
    alim: torch.Tensor | None,
    timing: TimingConfig,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The largest T_h' <= ``t_ball [B]`` whose stretched swing arrives by ``t_ball``
    (:func:`_scaled_arrival` <= ``t_ball``), and ``[B]`` bool whether one exists (the travel
    alone must fit: the arrival time at T_h' -> 0 is the rest-to-rest time at the speed limits).

    The arrival time is ``max(T, g(T), sqrt(h(T)))`` with ``g`` and ``h`` maxima of |affine
    functions of T| (convex; ``h`` only with acceleration limits ``alim``), so ``{T:
    arrival(T) <= t_ball}`` is an interval containing 0 when the travel fits (each of the
    three is at most t_ball on an interval); bisection finds its upper end to
    ``t_ball / 2^bisect_steps``.
    """
    zero = torch.zeros_like(t_ball)
    fits = _scaled_arrival(travel, qd_hit, zero, vlim, alim) <= t_ball
    on_time = _scaled_arrival(travel, qd_hit, t_ball, vlim, alim) <= t_ball
    lo = zero.clone()
    rows = (fits & ~on_time).nonzero().squeeze(-1)  # only these need the bisection
    if rows.numel():
        trav, qd, t = travel[rows], qd_hit[rows], t_ball[rows]
        a, b = zero[rows], t.clone()
        for _ in range(timing.bisect_steps):
            mid = 0.5 * (a + b)
            ok = _scaled_arrival(trav, qd, mid, vlim, alim) <= t
            a = torch.where(ok, mid, a)
            b = torch.where(ok, b, mid)
        lo[rows] = a
    return torch.where(on_time, t_ball, lo), fits


def _tangential_search(
    arm: Arm,
    q_hit: torch.Tensor,
    qd_hit: torch.Tensor,
    travel: torch.Tensor,
    action: HitAction,
    vlim: torch.Tensor,
    alim: torch.Tensor | None,
    timing: TimingConfig,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The racket velocity along the face ``dv [B, 3]`` (world) that makes the swing arrive
    soonest (:func:`_scaled_arrival` at the planned T_h), and the joint hit velocity
    ``[B, n]`` it gives.

    Eq. (5) reaches ``[v_h, 0]`` exactly when the Jacobian is regular and the box inactive,
    so adding ``t_a a + t_b b`` (face axes a, b) adds ``t_a J^-1 [a; 0] + t_b J^-1 [b; 0]``
    to the joint velocity. The arrival time is convex in (t_a, t_b) (a maximum of |affine|
    functions; with acceleration limits ``alim`` also the square root of one: quasi-convex,
    its sublevel sets still convex); a 5 x 5 grid over +-``tangential_speed``, recentred and halved
    ``tangential_levels`` times, finds its minimum among the joint velocities inside the box.
    """
    b = q_hit.shape[0]
    if timing.tangential_levels == 0 or timing.tangential_speed == 0 or b == 0:
        return torch.zeros_like(action.vel), qd_hit
    _, _, jac = arm.fk_jacobian(q_hit)
    face = rpy_to_matrix(action.rpy)[..., :, :2]  # [B, 3, 2] face axes (world)
    base_rot = arm.base_pose[1].to(face)
    dirs = base_rot.transpose(-1, -2) @ face  # face axes in the base frame
    rhs = torch.cat([dirs, torch.zeros_like(dirs)], -2)  # [B, 6, 2]
    q_dirs = torch.linalg.solve_ex(jac, rhs)[0]  # [B, n, 2]
    q_dirs = torch.where(torch.isfinite(q_dirs), q_dirs, torch.zeros_like(q_dirs))
    steps = torch.arange(-2, 3, dtype=face.dtype, device=face.device)
    offs = torch.stack(torch.meshgrid(steps, steps, indexing="ij"), -1).reshape(-1, 2)  # [G, 2]
    g = offs.shape[0]
    centre = face.new_zeros(b, 2)
    step = 0.5 * timing.tangential_speed
    t_h = action.time.repeat_interleave(g)
    trav = travel.repeat_interleave(g, 0)
    for _ in range(timing.tangential_levels):
        coef = (centre.unsqueeze(1) + step * offs).clamp(
            -timing.tangential_speed, timing.tangential_speed
        )  # [B, G, 2]
        qd = qd_hit.unsqueeze(1) + (q_dirs.unsqueeze(1) @ coef.unsqueeze(-1)).squeeze(-1)
        arrival = _scaled_arrival(trav, qd.reshape(b * g, -1), t_h, vlim, alim).view(b, g)
        arrival = torch.where((qd.abs() <= vlim).all(-1), arrival, math.inf)
        centre = coef[torch.arange(b, device=face.device), arrival.argmin(-1)]
        step *= 0.5
    dv = (face @ centre.unsqueeze(-1)).squeeze(-1)
    qd = qd_hit + (q_dirs @ centre.unsqueeze(-1)).squeeze(-1)
    return dv, qd
