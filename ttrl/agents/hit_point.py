"""Hitting-point selection of the model-based pipeline (section III-B, "Trajectory prediction").

Shared by the model-based agent and the hybrid agent's observation (its ``pred_*`` inputs),
both through :class:`ttrl.agents.transforms.HitPointTransform`, once per ball at reset.

A spin-aware ball model (``lift > 0``, beyond the paper) predicts with the ball's spin:
:func:`spin_aware_state` estimates it with the state from the observed frames
(:func:`ttrl.physics.estimate_ball`), and ``spin=`` carries it through the prediction. A
spinless model takes the paper's path unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

from ttrl.kinematics import Arm
from ttrl.numerics.xp import NUMPY, TORCH
from ttrl.physics import BallModel, estimate_ball, predict
from ttrl.physics.flight import COARSE_STEP, chunk_samples
from ttrl.planning import PlannerConfig

# Placeholder hitting time of rows without a candidate [s]: finite, inside the planner's
# accepted T_h range, so downstream code never sees NaN.
_NO_HIT_TIME = 0.3
# Prediction chunk [s]: balls whose candidates are over leave the prediction after each.
_CHUNK = 0.1
# Tests set this to run the torch loop (as on an accelerator) on the CPU.
_FORCE_TORCH = False
# The spin-aware estimate's prior on each spin component [rad/s]: the scale of human spin
# (issue 15: serves ~26 rad/s, rally balls ~57 rad/s), zero mean; chosen a priori, not fitted.
SPIN_PRIOR_STD = 30.0
# Its position noise per coordinate [m]: the nominal cameras' (VisionConfig.noise_std).
OBS_NOISE = 0.002
# Frames farther than this from the origin [m] are no ball in the room: not estimated.
_FAR = 100.0


@dataclass(frozen=True)
class HitPoint:
    """The predicted hitting point of a batch of balls (section III-B).

    Attributes:
        pos: ``[N, 3]`` ball centre at the hit = racket hitting position p_h, world frame [m].
        time: ``[N]`` hitting time T_h from now (the time of ``ball_pos``) [s].
        ball_vel: ``[N, 3]`` ball velocity just before the hit, bdot_h, world frame [m/s].
        valid: ``[N]`` bool; False where no predicted sample passes the checks (then ``pos`` is
            the racket position at ``q_init``, ``time`` 0.3 s and ``ball_vel`` 0).
        spin: ``[N, 3]`` predicted ball spin at the hit [rad/s] (0 where not valid); None
            for a spinless prediction.
    """

    pos: torch.Tensor
    time: torch.Tensor
    ball_vel: torch.Tensor
    valid: torch.Tensor
    spin: torch.Tensor | None = None


def spin_aware_state(
    obs_t: torch.Tensor,
    obs_pos: torch.Tensor,
    model: BallModel,
    *,
    spin_std: float = SPIN_PRIOR_STD,
    noise: float = OBS_NOISE,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The state with spin at the latest frame from the observed frames, for a spin-aware
    prediction: :func:`ttrl.physics.estimate_ball` (the MAP fit of ``model``'s flight to
    the frames, Gaussian spin prior of zero mean and ``spin_std`` [rad/s], position noise
    ``noise`` [m]).

    Args:
        obs_t: ``[N, M]`` frame times [s], increasing per row (any origin, e.g. the env's
            ``ball_obs_t``: latest 0).
        obs_pos: ``[N, M, 3]`` observed positions, world frame [m].
        model: the spin-aware ball model of the prediction.

    Returns:
        ``(pos [N, 3], vel [N, 3], spin [N, 3], ok [N])`` float64 at the latest frame; rows
        with non-finite frames (a ball the cameras lost) are not estimated: NaN state, zero
        spin, ``ok`` False (the hitting-point search then finds no candidate for them);
        likewise frames farther than 100 m from the origin (no ball in the room).
    """
    t, p = obs_t.double(), obs_pos.double()
    n = p.shape[0]
    ok = torch.isfinite(p).all(-1).all(-1) & torch.isfinite(t).all(-1)
    ok &= p.nan_to_num(math.inf).abs().amax((-1, -2)) < _FAR  # a ball in the room
    pos = torch.full((n, 3), math.nan, dtype=torch.float64, device=p.device)
    vel, spin = pos.clone(), torch.zeros_like(pos)
    if bool(ok.any()):
        rows = ok.nonzero().squeeze(-1)
        est = estimate_ball(t[rows], p[rows], model, spin_std=spin_std, noise=noise)
        pos[rows], vel[rows], spin[rows] = est.pos, est.vel, est.spin
    return pos, vel, spin, ok


def select_hit_point(
    ball_pos: torch.Tensor,
    ball_vel: torch.Tensor,
    arm: Arm,
    q_init: torch.Tensor,
    model: BallModel,
    planner_cfg: PlannerConfig | None = None,
    horizon: float = 1.5,
    dt: float = 1.0 / 200.0,
    spin: torch.Tensor | None = None,
) -> HitPoint:
    """Pick the hitting point on the predicted trajectory (section III-B).

    The trajectory is predicted over ``horizon`` (T_pred = 1.5 s in the paper) with eq. (1)
    and the table bounce of eq. (2). Candidates are the samples after the first table bounce
    and before a second one that

    - pass the planner's hit-position checks (III-D): ``z >= table top + min_hit_height`` and
      ``|p - base origin| <= max_reach`` (skipped when ``planner_cfg.safe`` is False, the
      paper's "no safety" variant);
    - lie in front of the robot: ``x < 0`` (over the robot's half or behind its end), our
      addition so the racket never reaches over the net;
    - have a hitting time the planner accepts (``min_hit_time <= t <= max_hit_time``).

    Among them the one closest to the racket centre at ``q_init`` wins.

    Args:
        ball_pos: ``[N, 3]`` estimated ball position b_init, world frame [m].
        ball_vel: ``[N, 3]`` estimated ball velocity bdot_init, world frame [m/s].
        arm: the robot; its racket position at ``q_init`` is the reference point.
        q_init: ``[N, 6]`` (or ``[6]``) arm configuration at stroke start [rad].
        model: the ball model of the prediction.
        planner_cfg: the planner settings whose checks the hitting point must pass
            (defaults: :class:`PlannerConfig`).
        horizon: prediction horizon T_pred [s].
        dt: prediction sample period [s]; the resolution of the chosen hitting time.
        spin: ``[N, 3]`` estimated ball spin [rad/s] (e.g. :func:`spin_aware_state`) for a
            spin-aware ``model``; None: the spinless prediction (the paper's).

    Returns:
        :class:`HitPoint` with the dtype and device of ``ball_pos`` (its ``spin`` set when
        ``spin`` was given). Rows with non-finite inputs or no candidate get ``valid =
        False`` and finite placeholders; nothing raises inside a batch.

    Raises:
        ValueError: wrong shapes or types, or non-positive ``horizon``/``dt``.
    """
    p, v, finite, racket_pos, base, checks = _prepare(
        ball_pos, ball_vel, arm, q_init, planner_cfg, horizon, dt
    )
    w = _check_spin(spin, p)
    dtype, dev = p.dtype, p.device
    n_out = math.floor(float(horizon) / float(dt) + 1e-9) + 1
    t_all = torch.arange(n_out, dtype=dtype, device=dev) * float(dt)
    # The prediction runs in chunks that end on RK4 step ends (so each chunk continues the
    # same steps exactly); a ball leaves once no later sample can be a candidate: after its
    # second bounce, or (safe checks) falling below the lowest hitting height after the
    # first (its fall only ends at a second bounce). Most balls need half the horizon.
    chunk = chunk_samples(float(dt), _CHUNK, COARSE_STEP)
    if dev.type == "cpu" and not _FORCE_TORCH:
        arrays = (x.detach().numpy() for x in (p, v, finite, racket_pos, base, t_all))
        w_np = None if w is None else w.detach().numpy()
        best = _select_chunks(*arrays, chunk, float(dt), model, checks, NUMPY, w_np)
        best = tuple(None if x is None else torch.from_numpy(x) for x in best)
    else:
        best = _select_chunks(
            p, v, finite, racket_pos, base, t_all, chunk, float(dt), model, checks, TORCH, w
        )
    best_d, best_i, best_pos, best_vel, best_spin = best
    valid = torch.isfinite(best_d)
    hit_time = torch.where(valid, t_all[best_i], torch.full_like(best_d, _NO_HIT_TIME))
    return HitPoint(pos=best_pos, time=hit_time, ball_vel=best_vel, valid=valid, spin=best_spin)


@dataclass(frozen=True)
class HitCandidates:
    """Every sample of the predicted trajectory that may be hit (section III-B), batched.

    Attributes:
        time: ``[T]`` sample times from now (the time of ``ball_pos``) [s].
        pos: ``[N, T, 3]`` predicted ball centre, world frame [m].
        ball_vel: ``[N, T, 3]`` predicted ball velocity [m/s] (before any racket contact).
        ok: ``[N, T]`` bool, the samples passing :func:`select_hit_point`'s rules.
        dist: ``[N, T]`` distance to the racket centre at ``q_init`` [m]; ``inf`` where not ok.
        racket_pos: ``[N, 3]`` racket centre at ``q_init`` [m] (the placeholder hit).
        spin: ``[N, T, 3]`` predicted spin [rad/s]; None for a spinless prediction.
    """

    time: torch.Tensor
    pos: torch.Tensor
    ball_vel: torch.Tensor
    ok: torch.Tensor
    dist: torch.Tensor
    racket_pos: torch.Tensor
    spin: torch.Tensor | None = None

    @property
    def closest(self) -> torch.Tensor:
        """``[N]`` int64 index of the paper's hitting point (the closest candidate, the
        earliest of equal ones; 0 for rows without a candidate)."""
        return self.dist.argmin(-1)

    def select(self, rows: torch.Tensor) -> HitCandidates:
        """The candidates of some balls (an index tensor or a bool mask over the batch)."""
        return HitCandidates(
            time=self.time,
            pos=self.pos[rows],
            ball_vel=self.ball_vel[rows],
            ok=self.ok[rows],
            dist=self.dist[rows],
            racket_pos=self.racket_pos[rows],
            spin=None if self.spin is None else self.spin[rows],
        )

    def at(self, index: torch.Tensor) -> HitPoint:
        """The :class:`HitPoint` of sample ``index [N]`` (or ``[N, K]``, flattened row-major to
        ``N * K`` hits) of every row; a sample that is not a candidate gets ``valid = False``
        and :func:`select_hit_point`'s placeholder (racket position, 0.3 s, no velocity)."""
        n = self.pos.shape[0]
        idx = index.reshape(n, -1)
        rows = torch.arange(n, device=idx.device).unsqueeze(-1).expand_as(idx)
        valid = self.ok[rows, idx].reshape(-1)
        v3 = valid.unsqueeze(-1)
        k = idx.shape[1]
        return HitPoint(
            pos=torch.where(
                v3, self.pos[rows, idx].reshape(-1, 3), self.racket_pos.repeat_interleave(k, 0)
            ),
            time=torch.where(
                valid,
                self.time[idx].reshape(-1),
                torch.full_like(valid, _NO_HIT_TIME, dtype=self.time.dtype),
            ),
            ball_vel=torch.where(v3, self.ball_vel[rows, idx].reshape(-1, 3), 0.0),
            valid=valid,
            spin=None
            if self.spin is None
            else torch.where(v3, self.spin[rows, idx].reshape(-1, 3), 0.0),
        )


def hit_candidates(
    ball_pos: torch.Tensor,
    ball_vel: torch.Tensor,
    arm: Arm,
    q_init: torch.Tensor,
    model: BallModel,
    planner_cfg: PlannerConfig | None = None,
    horizon: float = 1.5,
    dt: float = 1.0 / 200.0,
    spin: torch.Tensor | None = None,
) -> HitCandidates:
    """All the hitting-point candidates of :func:`select_hit_point`, not only the closest.

    One prediction over ``horizon`` with the same steps as :func:`select_hit_point` (the
    second table bounce flagged, not resolved), so ``closest`` picks its hitting point; an
    agent that knows its swing will be time scaled chooses a later one (``ModelBasedAgent``).
    Arguments as :func:`select_hit_point` (``spin``: the spin-aware prediction); rows with
    non-finite inputs have no candidate.

    Returns:
        :class:`HitCandidates` with the dtype and device of ``ball_pos``.
    """
    p, v, finite, racket_pos, base, checks = _prepare(
        ball_pos, ball_vel, arm, q_init, planner_cfg, horizon, dt
    )
    w = _check_spin(spin, p)
    dtype, dev = p.dtype, p.device
    n = p.shape[0]
    resolve = torch.ones(n, dtype=torch.int64, device=dev)
    traj = predict(
        p, v, float(horizon), float(dt), model, resolve=resolve, max_step=COARSE_STEP, spin=w
    )
    t = torch.arange(traj.pos.shape[1], dtype=dtype, device=dev) * float(dt)
    n_bounce = traj.bounce.to(torch.int64).cumsum(-1)
    ok = _candidate_rule(traj.pos, n_bounce, t[None], finite[:, None], base, checks, TORCH)
    dist = torch.linalg.vector_norm(traj.pos - racket_pos[:, None], dim=-1)
    dist = torch.where(ok, dist, torch.full_like(dist, math.inf))
    return HitCandidates(
        time=t,
        pos=traj.pos,
        ball_vel=traj.vel,
        ok=ok,
        dist=dist,
        racket_pos=racket_pos,
        spin=traj.spin,
    )


def _check_spin(spin: torch.Tensor | None, p: torch.Tensor) -> torch.Tensor | None:
    """``spin`` as ``[N, 3]`` in ``p``'s dtype and device (non-finite rows: zero spin), or
    None; ValueError naming ``spin`` for a wrong shape or type."""
    if spin is None:
        return None
    if not isinstance(spin, torch.Tensor) or not spin.is_floating_point():
        raise ValueError("spin must be a floating-point torch.Tensor or None")
    if tuple(spin.shape) != tuple(p.shape):
        raise ValueError(f"spin must be [{p.shape[0]}, 3], got {list(spin.shape)}")
    spin = spin.to(dtype=p.dtype, device=p.device)
    return torch.where(torch.isfinite(spin), spin, torch.zeros_like(spin))


def _prepare(
    ball_pos: torch.Tensor,
    ball_vel: torch.Tensor,
    arm: Arm,
    q_init: torch.Tensor,
    planner_cfg: PlannerConfig | None,
    horizon: float,
    dt: float,
) -> tuple[Any, ...]:
    """The checked inputs of :func:`select_hit_point` and :func:`hit_candidates`: the state
    ``p, v [N, 3]`` to predict (non-finite rows from a harmless state, masked out by
    ``finite [N]``), the racket centre at ``q_init`` ``[N, 3]``, the base origin ``[3]`` and
    the planner's hit-position checks ``(safe, lowest z, max_reach, min_hit_time,
    max_hit_time)``."""
    cfg = planner_cfg if planner_cfg is not None else PlannerConfig()
    ball_pos, ball_vel, q_init = _check_inputs(ball_pos, ball_vel, arm, q_init)
    if not (isinstance(horizon, int | float) and horizon > 0):
        raise ValueError(f"horizon must be a number > 0, got {horizon!r}")
    if not (isinstance(dt, int | float) and 0 < dt <= horizon):
        raise ValueError(f"dt must be a number in (0, horizon], got {dt!r}")
    dtype, dev = ball_pos.dtype, ball_pos.device
    racket_pos, _ = arm.fk_world(q_init.to(dtype))  # [N, 3]
    finite = torch.isfinite(ball_pos).all(-1) & torch.isfinite(ball_vel).all(-1)
    p = torch.where(finite.unsqueeze(-1), ball_pos, racket_pos)
    v = torch.where(finite.unsqueeze(-1), ball_vel, torch.zeros_like(ball_vel))
    base = arm.base_pose[0].to(dtype=dtype, device=dev)
    z_min = cfg.table.height + cfg.min_hit_height
    checks = (cfg.safe, z_min, cfg.max_reach, cfg.min_hit_time, cfg.max_hit_time)
    return p, v, finite, racket_pos, base, checks


def _select_chunks(
    p, v, finite, racket_pos, base, t_all, chunk: int, dt: float, model, checks, xp, w=None
):
    """The chunk loop of :func:`select_hit_point` on torch tensors or numpy arrays (``xp`` =
    :data:`TORCH` or :data:`NUMPY`): ``(best distance [N], best sample index [N], position
    [N, 3], velocity [N, 3], spin [N, 3] or None)``; ``w [N, 3]``: the spin of a spin-aware
    prediction (None: spinless). The per-chunk candidate arithmetic is ~40 small array
    operations, a third of the prediction's cost in torch and a fifth in numpy, so the CPU
    runs it on numpy."""
    safe, z_min, max_reach, t_lo, t_hi = checks
    n, n_out = p.shape[0], t_all.shape[0]
    to_torch = torch.from_numpy if xp.is_numpy else (lambda x: x)
    p, v = xp.clone(p), xp.clone(v)
    best_d = xp.full((n,), math.inf, p)
    rows = xp.arange(n, p)
    best_i, count = rows * 0, rows * 0
    best_pos = xp.clone(racket_pos)
    best_vel = v * 0.0
    best_spin = None
    if w is not None:
        w = xp.clone(w)
        best_spin = v * 0.0
    done = 0
    while xp.numel(rows) and done < n_out - 1:
        k = min(chunk, n_out - 1 - done)
        # The second bounce ends a ball's candidates: flagged, not resolved.
        left = xp.clamp_min(1 - count[rows], 0)
        traj = predict(
            to_torch(p[rows]),
            to_torch(v[rows]),
            k * dt,
            dt,
            model,
            resolve=to_torch(left),
            max_step=COARSE_STEP,
            spin=None if w is None else to_torch(w[rows]),
        )
        tp, tv, tb, tw = traj.pos, traj.vel, traj.bounce, traj.spin
        if xp.is_numpy:
            tp, tv, tb = tp.numpy(), tv.numpy(), tb.numpy()
            tw = None if tw is None else tw.numpy()
        j0 = 0 if done == 0 else 1  # a chunk's first sample is the previous one's last
        pos, vel = tp[:, j0:], tv[:, j0:]
        n_bounce = count[rows][:, None] + tb[:, j0:].cumsum(-1)
        # Before any ball's first bounce (the first chunks) there is nothing to compare.
        if xp.any(n_bounce == 1):
            t = t_all[done + j0 : done + k + 1][None]
            cand = _candidate_rule(pos, n_bounce, t, finite[rows][:, None], base, checks, xp)
            dist = xp.where(cand, xp.norm_last(pos - racket_pos[rows][:, None]), math.inf)
            j = xp.argmin(dist, -1)
            dj = dist[xp.arange(xp.numel(rows), p), j]
            better = dj < best_d[rows]  # strict: the earliest of equal distances wins
            br = rows[better]
            best_d[br] = dj[better]
            best_i[br] = done + j0 + j[better]
            best_pos[br] = pos[better, j[better]]
            best_vel[br] = vel[better, j[better]]
            if best_spin is not None and tw is not None:
                best_spin[br] = tw[:, j0:][better, j[better]]
        nb_end = n_bounce[:, -1]
        count[rows] = nb_end
        end_p, end_v = tp[:, -1], tv[:, -1]
        stop = nb_end >= 2
        if safe:
            stop |= (nb_end >= 1) & (end_v[:, 2] < 0.0) & (end_p[:, 2] < z_min)
        p[rows], v[rows] = end_p, end_v
        if w is not None and tw is not None:
            w[rows] = tw[:, -1]
        rows = rows[~stop]
        done += k
    return best_d, best_i, best_pos, best_vel, best_spin


def _candidate_rule(pos, n_bounce, t, finite, base, checks, xp):
    """``[N, T]`` bool: the samples ``pos [N, T, 3]`` at times ``t [1, T]`` (from now) with
    ``n_bounce [N, T]`` table bounces so far that may be hit (:func:`select_hit_point`'s
    rules; ``finite [N, 1]`` masks rows with a non-finite estimate)."""
    safe, z_min, max_reach, t_lo, t_hi = checks
    cand = n_bounce == 1
    if safe:
        cand &= pos[..., 2] >= z_min
        cand &= xp.norm_last(pos - base) <= max_reach
    cand &= pos[..., 0] < 0.0
    cand &= (t >= t_lo) & (t <= t_hi)
    return cand & finite


def _check_inputs(
    ball_pos: object, ball_vel: object, arm: object, q_init: object
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    if not isinstance(arm, Arm):
        raise ValueError(f"arm must be a ttrl.kinematics.Arm, got {type(arm).__name__}")
    for name, x in (("ball_pos", ball_pos), ("ball_vel", ball_vel), ("q_init", q_init)):
        if not isinstance(x, torch.Tensor) or not x.is_floating_point():
            raise ValueError(f"{name} must be a floating-point torch.Tensor")
    assert isinstance(ball_pos, torch.Tensor)
    assert isinstance(ball_vel, torch.Tensor) and isinstance(q_init, torch.Tensor)
    if ball_pos.ndim != 2 or ball_pos.shape[-1] != 3:
        raise ValueError(f"ball_pos must be [N, 3], got {list(ball_pos.shape)}")
    n = ball_pos.shape[0]
    if tuple(ball_vel.shape) != (n, 3):
        raise ValueError(f"ball_vel must be [{n}, 3], got {list(ball_vel.shape)}")
    if ball_vel.dtype != ball_pos.dtype or ball_vel.device != ball_pos.device:
        raise ValueError("ball_vel must have the dtype and device of ball_pos")
    nj = arm.n_joints
    if tuple(q_init.shape) == (nj,):
        q_init = q_init.expand(n, nj)
    if tuple(q_init.shape) != (n, nj):
        raise ValueError(f"q_init must be [{n}, {nj}] or [{nj}], got {list(q_init.shape)}")
    if not bool(torch.isfinite(q_init).all()):
        raise ValueError("q_init contains NaN or inf")
    return ball_pos, ball_vel, q_init.to(device=ball_pos.device)
