"""The agents' internal world model identified from observed simulated balls (II-B-3).

An agent must not copy the simulator's constants: like the real system, it fits them to what
it observes. This module joins the environment (launches, simulator, vision noise) with the
physics fits:

- :func:`observe_flights`: whole incoming flights (launch to some time after the bounce on
  the robot's half) seen by the env's vision model: positions at ``vision.rate`` with its
  Gaussian noise and dropout, from the simulator of ``env.backend``;
- :func:`identify_ball`: ``ttrl.physics.fit_parameters`` on them: C_d (eq. 1) by nonlinear
  least squares on the free flights, K_table (eq. 2) from the velocities before and after
  the bounces (finite differences of smoothed positions);
- :func:`observe_hits` and :func:`fit_racket`: K_r (eq. 2 at the racket) by least squares
  per racket axis from simulated hits: the ball's velocity just before and after the contact
  as the simulator reports it, each with the noise of a velocity estimated from ``n_obs``
  vision frames (a line fit: ``noise_std sqrt(12 / (M (M^2 - 1))) rate``), and the racket's
  executed pose and velocity at the contact (joint encoders and FK on the robot).

``experiments/identify.py`` runs them and writes ``conf/world_model/<name>.yaml``, which the
model-based agent's ``world_model`` key selects.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch

from ttrl.envs import TableTennisEnv
from ttrl.envs.contact_fit import MAX_STEPS, step_seed
from ttrl.envs.launch import sample_launch
from ttrl.physics import BallModel, fit_parameters
from ttrl.physics.fitting import ObservedTrajectory


def observe_flights(
    env: TableTennisEnv, n: int, after_bounce: float = 0.3, seed: int = 0
) -> list[ObservedTrajectory]:
    """``n`` incoming flights as the env's cameras see them (see the module docstring).

    Each ball is observed from the camera's first frame after the launch until
    ``after_bounce`` [s] after its aimed bounce time (before any racket could touch it: the
    hitting points are later), at ``vision.rate`` with ``vision.noise_std`` and
    ``vision.dropout``. float64, CPU.
    """
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"n: expected an int >= 1, got {n!r}")
    if not (math.isfinite(after_bounce) and after_bounce > 0):
        raise ValueError(f"after_bounce: expected a number > 0 s, got {after_bounce!r}")
    cfg = env.config
    gen = torch.Generator().manual_seed(int(seed))
    launch = sample_launch(n, cfg.launch, env.ball_model, gen)
    period = 1.0 / cfg.vision.rate
    lo, hi = cfg.vision.first_frame
    last = float(launch.bounce_time.max()) + after_bounce
    m = math.ceil(last / period) + 1
    first = lo + (hi - lo) * torch.rand(n, 1, generator=gen, dtype=torch.float64)
    times = first + period * torch.arange(m, dtype=torch.float64)
    true = env.simulator.observe(launch, times.to(env.device)).cpu()
    noisy = true + cfg.vision.noise_std * torch.randn(true.shape, generator=gen, dtype=true.dtype)
    kept = torch.rand(n, m, generator=gen, dtype=torch.float64) >= cfg.vision.dropout
    kept &= times <= launch.bounce_time.unsqueeze(-1) + after_bounce
    return [ObservedTrajectory(times[i][kept[i]], noisy[i][kept[i]]) for i in range(n)]


def identify_ball(flights: list[ObservedTrajectory], prior: BallModel) -> BallModel:
    """C_d and K_table of ``prior`` fitted to ``flights`` (``ttrl.physics.fit_parameters``;
    gravity, radius, table and K_r are kept from ``prior``)."""
    return fit_parameters(flights, prior).model


@dataclass(frozen=True)
class ObservedHits:
    """Racket contacts as the robot would measure them (module docstring), M rows.

    Attributes:
        ball_in: ``[M, 3]`` ball velocity just before the contact [m/s] (with noise).
        ball_out: ``[M, 3]`` ball velocity just after the contact [m/s] (with noise).
        racket_vel: ``[M, 3]`` velocity of the racket point under the ball at the contact
            [m/s] (``Outcome.racket_vel``: the centre's plus the racket's spin about it).
        racket_rot: ``[M, 3, 3]`` racket orientation at the contact (z: the normal).
    """

    ball_in: torch.Tensor
    ball_out: torch.Tensor
    racket_vel: torch.Tensor
    racket_rot: torch.Tensor


def observe_hits(env: TableTennisEnv, policy: Any, batches: int = 1, seed: int = 0) -> ObservedHits:
    """The racket contacts of ``batches`` env steps played by ``policy`` (a TensorDict
    module, e.g. the model-based agent) on the env's balls, seeded ``seed``."""
    if not (isinstance(batches, int) and 1 <= batches <= MAX_STEPS):  # see step_seed
        raise ValueError(f"batches: expected an int in [1, {MAX_STEPS}], got {batches!r}")
    cfg = env.config
    m = cfg.vision.n_obs
    # The velocity noise of a line fit to m frames at the vision rate.
    vel_std = cfg.vision.noise_std * math.sqrt(12.0 / (m * (m * m - 1))) * cfg.vision.rate
    gen = torch.Generator().manual_seed(int(seed) + 1)
    parts: list[tuple[torch.Tensor, ...]] = []
    for b in range(batches):
        env.set_seed(step_seed(seed, b))
        env.step(policy(env.reset()))
        rec = env.last_step
        assert rec is not None
        out = rec.outcome
        rows = out.hit.nonzero().squeeze(-1)
        if rows.numel() == 0:
            continue
        motion = rec.motion.index(rows)
        q, _ = motion.state(out.hit_time[rows].unsqueeze(-1))
        _, rot = env.arm.fk_world(q[:, 0].to(torch.float64))
        noise = lambda x: x + vel_std * torch.randn(x.shape, generator=gen, dtype=x.dtype)  # noqa: E731
        parts.append(
            (
                noise(out.ball_vel_in[rows].cpu().double()),
                noise(out.ball_vel_out[rows].cpu().double()),
                out.racket_vel[rows].cpu().double(),
                rot.cpu(),
            )
        )
    if not parts:
        raise ValueError("observe_hits: the policy hit no ball")
    cat = [torch.cat(x) for x in zip(*parts, strict=True)]
    return ObservedHits(*cat)


def fit_racket(hits: ObservedHits) -> tuple[tuple[float, float, float], np.ndarray]:
    """diag(K_r) of eq. (2) by least squares through the origin: in the racket frame the
    relative velocity after the contact is ``K`` times the one before,
    ``R^T (b_out - v) = K R^T (b_in - v)``; one tangential coefficient for both face axes (a
    round racket's rubber has no direction), one normal. Returns ``(k, residual std per
    axis [m/s])``."""
    rot_t = hits.racket_rot.transpose(-1, -2)
    rel_in = (rot_t @ (hits.ball_in - hits.racket_vel).unsqueeze(-1)).squeeze(-1).numpy()
    rel_out = (rot_t @ (hits.ball_out - hits.racket_vel).unsqueeze(-1)).squeeze(-1).numpy()
    k_t = (rel_in[:, :2] * rel_out[:, :2]).sum() / (rel_in[:, :2] ** 2).sum()
    k_n = (rel_in[:, 2] * rel_out[:, 2]).sum() / (rel_in[:, 2] ** 2).sum()
    k = np.array([k_t, k_t, k_n])
    resid = (rel_out - k * rel_in).std(0)
    return (float(k_t), float(k_t), float(k_n)), resid


def world_model_overrides(model: BallModel, fields: Mapping[str, Any] | None = None) -> dict:
    """The BallModel fields an agent's ``ball_model`` overrides take from ``model``."""
    keys = ("gravity", "drag", "k_table", "k_racket") if fields is None else tuple(fields)
    out: dict[str, Any] = {}
    for k in keys:
        v = getattr(model, k)
        out[k] = [float(x) for x in v] if isinstance(v, tuple) else float(v)
    return out


def with_racket(model: BallModel, k_racket: tuple[float, float, float]) -> BallModel:
    """``model`` with ``k_racket``."""
    return replace(model, k_racket=tuple(float(x) for x in k_racket))


def run_identification(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """``experiments/identify.py``: observe, fit, write ``conf/world_model/<name>.yaml``.

    ``cfg``: ``agent`` (the model-based agent that plays the hits), ``env``, ``robot`` (the
    world observed), ``balls``, ``after_bounce``,
    ``hit_batches``, ``hit_batch``, ``seed``, ``prior`` (BallModel fields: the starting
    point of the fit and the values it keeps), ``name``, ``out`` (a path, or None for
    ``conf/world_model/<name>.yaml``). Returns the fitted values and the report.
    """
    from omegaconf import OmegaConf

    from ttrl.config import conf_dir
    from ttrl.training.problem import TableTennisProblem, plain

    cfg = plain(cfg)
    prior_fields = dict(cfg.get("prior") or {})
    prior = BallModel(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in prior_fields.items()}
    )
    problem = TableTennisProblem(cfg["agent"], cfg["env"], cfg.get("robot"))
    env = problem.make_env(int(cfg["hit_batch"]), int(cfg["seed"]), evaluation=False)
    base = env.base_env if hasattr(env, "base_env") else env
    flights = observe_flights(base, int(cfg["balls"]), float(cfg["after_bounce"]), int(cfg["seed"]))
    ball = identify_ball(flights, prior)
    agent = problem.make_model_based(env)
    agent.model = ball  # the agent plays with what it has identified so far
    hits = observe_hits(base, agent, int(cfg["hit_batches"]), int(cfg["seed"]))
    k_racket, resid = fit_racket(hits)
    fitted = with_racket(ball, k_racket)
    truth = base.ball_model
    report = {
        "command": "python experiments/identify.py " + " ".join(cfg.get("argv", [])),
        "observed_world": {
            "backend": base.config.backend,
            "contact": base.config.contact,
            "vision_noise_std_m": base.config.vision.noise_std,
            "vision_rate_hz": base.config.vision.rate,
        },
        "balls": len(flights),
        "samples": int(sum(len(f.t) for f in flights)),
        "hits": int(hits.ball_in.shape[0]),
        "seed": int(cfg["seed"]),
        "prior": prior_fields,
        "racket_residual_std_m_s": [float(x) for x in resid],
        "simulator_values_for_comparison": world_model_overrides(truth),
    }
    values = world_model_overrides(fitted)
    out = cfg.get("out") or str(conf_dir() / "world_model" / f"{cfg['name']}.yaml")
    header = (
        "# The model-based agent's internal ball model, identified from observed simulated\n"
        "# balls by experiments/identify.py (ttrl/training/identification.py): C_d and K_table\n"
        "# with ttrl.physics.fit_parameters on noisy vision samples of whole incoming flights,\n"
        "# K_r by least squares on simulated racket contacts (velocities with the vision\n"
        "# estimate's noise, the executed racket pose). Gravity is the prior's (standard g).\n"
        "# Selected by `world_model:` in conf/agent/model_based*.yaml. Regenerate, don't edit.\n"
    )
    text = OmegaConf.to_yaml(OmegaConf.create({"ball": values, "identification": report}))
    from pathlib import Path

    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(header + text)
    return {"ball": values, "identification": report, "path": out}
