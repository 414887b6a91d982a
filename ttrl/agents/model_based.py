"""The model-based agent (section III-B).

estimated ball state -> predicted trajectory -> hitting point (``select_hit_point``)
-> phi_bvp: outgoing ball velocity reaching the target in T_tgt (``ttrl.physics.solve_bvp``)
-> racket velocity and orientation by eq. (3) (:func:`ttrl.agents.racket.solve_racket_state`)
-> HitAction [p_h, phi_h, v_h, T_h].
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ttrl.agents.hit_point import HitPoint, select_hit_point
from ttrl.agents.racket import (
    DEFAULT_FACE_RPY,
    RacketStateBounds,
    face_matrix,
    facing_to_rpy,
    solve_racket_state,
)
from ttrl.kinematics import Arm
from ttrl.physics import BallModel, solve_bvp
from ttrl.planning import HitAction

__all__ = ["HitPoint", "ModelBasedAgent", "ModelBasedConfig", "select_hit_point"]

# The env keys the agent reads (contract of ttrl.envs.TableTennisEnv).
IN_KEYS = ("pred_hit_pos", "pred_hit_time", "pred_ball_vel", "pred_valid", "target", "q_init")


def _triple(name: str, value: Any) -> tuple[float, float, float]:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected 3 numbers, got {value!r}") from err
    if len(out) != 3 or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name}: expected 3 finite numbers, got {value!r}")
    return out  # type: ignore[return-value]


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
    """

    target_flight_time: float = 0.5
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

    def __post_init__(self) -> None:
        if not (math.isfinite(self.target_flight_time) and self.target_flight_time > 0):
            raise ValueError(f"target_flight_time must be > 0 s, got {self.target_flight_time}")
        if not (isinstance(self.max_iter, int) and self.max_iter >= 1):
            raise ValueError(f"max_iter must be an int >= 1, got {self.max_iter!r}")

    @classmethod
    def from_mapping(
        cls, cfg: Mapping[str, Any], home_rpy: tuple[float, float, float] | None = None
    ) -> ModelBasedConfig:
        """From ``conf/agent/model_based.yaml`` (degrees where a key ends in ``_deg``);
        ``racket.face_rpy_deg: home`` takes ``home_rpy`` [rad], the arm's home racket frame."""
        known = {
            "name",
            "kind",
            "target_flight_time",
            "racket",
            "ball_model",
            "env_overrides",
            "description",
            "spin_candidates_deg",
        }
        unknown = set(cfg) - known
        if unknown:
            raise ValueError(f"model-based agent config: unknown keys {sorted(unknown)}")
        r = dict(cfg.get("racket", {}))
        rkeys = {
            "face_rpy_deg",
            "vel_low",
            "vel_high",
            "angle_low_deg",
            "angle_high_deg",
            "vel_reg",
            "spin_reg",
            "max_iter",
        }
        if set(r) - rkeys:
            raise ValueError(f"agent.racket: unknown keys {sorted(set(r) - rkeys)}")
        d = cls()
        rad = lambda name: tuple(math.radians(v) for v in _triple(name, r[name]))  # noqa: E731
        bounds = RacketStateBounds(
            vel_low=_triple("vel_low", r["vel_low"]) if "vel_low" in r else d.bounds.vel_low,
            vel_high=_triple("vel_high", r["vel_high"]) if "vel_high" in r else d.bounds.vel_high,
            angle_low=rad("angle_low_deg") if "angle_low_deg" in r else d.bounds.angle_low,
            angle_high=rad("angle_high_deg") if "angle_high_deg" in r else d.bounds.angle_high,
            vel_reg=float(r.get("vel_reg", d.bounds.vel_reg)),
            spin_reg=float(r.get("spin_reg", d.bounds.spin_reg)),
        )
        ball = cfg.get("ball_model")
        face = r.get("face_rpy_deg")
        if face == "home":
            if home_rpy is None:
                raise ValueError("racket.face_rpy_deg: 'home' needs the arm's home orientation")
            face_rpy = tuple(float(v) for v in home_rpy)
        else:
            face_rpy = rad("face_rpy_deg") if face is not None else d.face_rpy
        spins = cfg.get("spin_candidates_deg")
        return cls(
            spin_candidates=d.spin_candidates
            if spins is None
            else tuple(math.radians(float(v)) for v in spins),
            target_flight_time=float(cfg.get("target_flight_time", d.target_flight_time)),
            bounds=bounds,
            face_rpy=face_rpy,  # type: ignore[arg-type]
            max_iter=int(r.get("max_iter", d.max_iter)),
            ball_model=dict(ball) if ball else None,
        )


class ModelBasedAgent(TensorDictModuleBase):
    """Model-based agent of section III-B as a TorchRL policy module.

    Reads the env keys ``pred_hit_pos [N, 3]``, ``pred_hit_time [N, 1]``,
    ``pred_ball_vel [N, 3]``, ``pred_valid [N, 1]``, ``target [N, 2]`` and ``q_init [N, 6]``
    (``TableTennisEnv``) and writes ``action [N, 10]`` (HitAction layout, world frame, SI)
    plus diagnostics ``mb_residual [N, 1]`` (eq. 3 residual, m/s) and ``mb_converged [N, 1]``
    (phi_bvp converged). Rows without a valid hitting point get the env's placeholder hit
    (racket at rest position, 0.3 s) with zero racket velocity.

    Args:
        config: agent settings.
        model: the ball model of phi_bvp and K_r (``config.ball_model`` overrides it).
        arm: the robot, for the spin choice (``config.spin_candidates``); None skips it.
    """

    in_keys = list(IN_KEYS)
    out_keys = ["action", "mb_residual", "mb_converged"]

    def __init__(
        self,
        config: ModelBasedConfig | None = None,
        model: BallModel | None = None,
        arm: Arm | None = None,
    ):
        super().__init__()
        self.arm = arm
        self.config = config if config is not None else ModelBasedConfig()
        base = model if model is not None else BallModel()
        if self.config.ball_model:
            base = replace(base, **self.config.ball_model)
        self.model = base

    def act(
        self, hit: HitPoint, target: torch.Tensor, q_init: torch.Tensor | None = None
    ) -> tuple[HitAction, torch.Tensor, torch.Tensor]:
        """The hitting action for predicted hits.

        Args:
            hit: the hitting points (``select_hit_point``), N rows.
            target: ``[N, 2]`` landing target (x, y), world frame [m]; the ball centre aims at
                z = table top + ball radius.
            q_init: ``[N, 6]`` arm configuration at stroke start [rad], for the spin choice
                (the arm's home when None).

        Returns:
            ``(action, residual [N] m/s, bvp_converged [N] bool)``; computed in float64,
            returned in ``hit.pos``'s dtype.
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
        b_out, converged = solve_bvp(p_h, b_tgt, t_tgt, model)
        vel, angles, residual = solve_racket_state(
            b_out, b_h, model.k_racket, cfg.bounds, cfg.face_rpy, max_iter=cfg.max_iter
        )
        k = model.k_racket
        if self.arm is not None and cfg.spin_candidates and k[0] == k[1]:
            angles = self._choose_spin(p_h, angles, q_init)
        rpy = facing_to_rpy(angles, face_matrix(cfg.face_rpy, angles))
        valid = hit.valid.to(p_h.device)
        vel = torch.where(valid.unsqueeze(-1), vel, torch.zeros_like(vel))
        action = HitAction(
            pos=p_h.to(dtype), rpy=rpy.to(dtype), vel=vel.to(dtype), time=hit.time.to(dtype)
        )
        return action, residual.to(dtype), converged & valid

    def _choose_spin(
        self, pos: torch.Tensor, angles: torch.Tensor, q_init: torch.Tensor | None
    ) -> torch.Tensor:
        """Facing angles [N, 3] with the spin of ``config.spin_candidates`` that needs the
        shortest swing from ``q_init`` (rows where no candidate's IK converges keep theirs)."""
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
        chosen = cand.view(c, n, 3)[best, torch.arange(n, device=angles.device)]
        return torch.where(found.unsqueeze(-1), chosen, angles)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        hit = HitPoint(
            pos=tensordict.get("pred_hit_pos"),
            time=tensordict.get("pred_hit_time").squeeze(-1),
            ball_vel=tensordict.get("pred_ball_vel"),
            valid=tensordict.get("pred_valid").squeeze(-1).bool(),
        )
        q_init = tensordict.get("q_init", None)
        action, residual, converged = self.act(hit, tensordict.get("target"), q_init)
        tensordict.set("action", action.to_tensor())
        tensordict.set("mb_residual", residual.unsqueeze(-1))
        tensordict.set("mb_converged", converged.unsqueeze(-1))
        return tensordict
